# curvao quick look: the paper's physics (pupil sampling, rings, wavelengths, photon
# budget, turbulence) with less work, for a first run in minutes.
# Merged onto config/config.yaml:  snakemake -j2 --configfile config/quick.yaml
# Only the keys below differ from the default.

loop:
  iterations: 1000             # 1 s at 1 kHz instead of 3 s (first 50 still discarded)

bank:
  defocus_m: {start: 0.2, stop: 1.8, step: 0.2}  # 9 command matrices instead of 30 (the sweep grid)

imaging:
  exposure_iterations: 200     # frames in the pre-loop long-exposure image (default 500)

# Sweep: 7 seeing x 9 defocus x 3 gains = 189 loops of 1000 iterations, about 6.5 minutes
# on 2 cores (about 4 s per loop at the paper's size).
sweep:
  seeing_arcsec: {start: 0.2, stop: 1.4, num: 7}   # 0.2, 0.4, ..., 1.4"
  defocus_m: {start: 0.2, stop: 1.8, step: 0.2}
  gain: {start: 0.3, stop: 0.9, step: 0.3}

# Sec. 4: 6 seeing steps of 500 iterations (15 s at 200 Hz) instead of 14 of 1000 (70 s):
# 5 run pairs x 3000 iterations plus 7 k3 loops: about 5 minutes on 2 cores.
adaptive:
  iterations_per_seeing: 500   # 2.5 s per seeing step instead of 5 s
  scenarios:
    rising: {steps: 6}         # 0.2, 0.44, ..., 1.4"
    random: {steps: 6}
    faint: {steps: 6}
    faint_aperture: {steps: 6}

# Two realisations (the second on a defocus window around the first's optimum), so the
# figures show spreads; the paper-scale run uses more (config/config.yaml).
realizations:
  count: 2
  longexposure: 4
  k3: 2
  adaptive: 2

# Magnitude scan on 3 magnitudes (the default has 8): 6 run pairs x 2 realisations of
# 3000 iterations, 3/4 of the Sec. 4 scenario runs' iterations.
magnitude_scan:
  magnitudes: [5.0, 11.0, 17.0]
