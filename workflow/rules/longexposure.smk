# Stage: longexposure (filled by its owner).
