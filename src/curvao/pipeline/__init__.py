"""The pipeline's stages: the sweep, long exposures, the fits, k3, the Sec. 4 runs."""
