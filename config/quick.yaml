# curvao quick look: the paper's physics (pupil sampling, rings, wavelengths, photon
# budget, turbulence) with less work, for a first run in minutes.
# Merged onto config/config.yaml:  snakemake -j2 --configfile config/quick.yaml
# Only the keys below differ from the default.

loop:
  iterations: 1000             # 1 s at 1 kHz instead of 3 s (first 50 still discarded)

bank:
  defocus_m: {start: 0.3, stop: 1.8, step: 0.3}  # 6 command matrices instead of 30 (Sec. 3 range)

imaging:
  exposure_iterations: 200     # frames in the pre-loop long-exposure image (default 500)
