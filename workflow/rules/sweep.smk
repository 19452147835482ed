# Stage: sweep (filled by its owner).
