# Stage: figures (filled by its owner).
