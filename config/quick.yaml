# curvao quick look: the paper's physics (pupil sampling, rings, wavelengths, photon
# budget, turbulence) with less work, for a first run in minutes.
# Merged onto config/config.yaml:  snakemake -j2 --configfile config/quick.yaml
# Only the keys below differ from the default.

loop:
  iterations: 500              # 0.5 s at 1 kHz instead of 3 s (first 50 still discarded)

bank:
  defocus_m: {start: 0.2, stop: 1.8, step: 0.2}  # 9 command matrices instead of 30 (the sweep grid)

imaging:
  exposure_iterations: 200     # frames in the pre-loop long-exposure image (default 500)

# Sweep: 5 seeing x 9 defocus x 3 gains = 135 loops of 500 iterations in realisation 0,
# and up to 3 defocus values x 3 gains per seeing around its optimum in realisation 1.
sweep:
  seeing_arcsec: {start: 0.2, stop: 1.4, num: 5}   # 0.2, 0.5, 0.8, 1.1, 1.4"
  defocus_m: {start: 0.2, stop: 1.8, step: 0.2}
  gain: {start: 0.3, stop: 0.9, step: 0.3}

# Sec. 4: 5 seeing steps of 400 iterations (10 s at 200 Hz) instead of 14 of 1000 (70 s),
# and the per-aperture photon budget at magnitude 11 only (the scan below has both).
adaptive:
  iterations_per_seeing: 400   # 2 s per seeing step instead of 5 s
  scenarios:
    rising: {steps: 5}         # 0.2, 0.5, ..., 1.4"
    random: {steps: 5}
    faint: {steps: 5}
    faint_aperture: {steps: 5, magnitudes: [11.0]}

# Two realisations (the second on a defocus window of one step each side of the first's
# optimum), so the figures show spreads; the paper-scale run uses more (config/config.yaml).
realizations:
  count: 2
  sweep_window: 1
  longexposure: 2
  k3: 2
  adaptive: 2

# Magnitude scan on 3 magnitudes (the default has 8): 6 run pairs x 2 realisations of
# 2000 iterations.
magnitude_scan:
  magnitudes: [5.0, 11.0, 17.0]
