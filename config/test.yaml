# curvao TEST system: a tiny, fast configuration for the rule-level tests.
# It is NOT the paper's physics (coarse pupil, 12 sub-apertures, short loops); do not
# read its numbers as results. Merged onto config/config.yaml:
#   snakemake -j2 --configfile config/test.yaml

telescope:
  pupil_pixels: 48             # 16 cm pixels across 7.9 m

dm:
  influence_pixels: 52         # >= pupil_pixels

wfs:
  rings: [4, 8]                # 12 sub-apertures
  grid: 128                    # Fresnel grid; >= 1.6 * 48 px for the outer ring

atmosphere:
  screen_pixels: [64, 256]     # rows >= influence_pixels

loop:
  iterations: 200
  discard_iterations: 20

imaging:
  exposure_iterations: 20

bank:
  defocus_m: {start: 0.5, stop: 1.0, step: 0.5}  # two command matrices

sweep:
  seeing_arcsec: {start: 0.4, stop: 1.0, num: 2}
  defocus_m: {start: 0.5, stop: 1.0, step: 0.5}
  gain: {start: 0.3, stop: 0.6, step: 0.3}

adaptive:
  screen_pixels: [64, 256]     # rows >= influence_pixels; columns for 120 frames of 0.06 px
  iterations_per_seeing: 40
  controller: {start: 30, period: 4, window: 20, bounds_m: [0.1, 3.0]}
  k3: {iterations: 60, start: 40, window: 20}
  scenarios:
    rising: {steps: 3, start_arcsec: 0.4, stop_arcsec: 1.0, initial_seeing_arcsec: 0.4}
    random: {steps: 3}
    faint: {steps: 3, magnitudes: [5.0, 11.0]}
    faint_aperture: {steps: 3, magnitudes: [11.0]}

realizations:
  count: 2                     # the second realisation runs a window of one step each side
  sweep_window: 1
  longexposure: 2
  k3: 2
  adaptive: 2

magnitude_scan:
  scenario: faint
  magnitudes: [5.0, 15.0]
  zero_points: [m2, aperture]
