# Stage: fits (filled by its owner).
