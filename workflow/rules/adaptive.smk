# Stage: adaptive (Sec. 4), filled by its owner.
