# AO-188-like system: the 188-element curvature AO of the 8.2 m Subaru Telescope
# (188-electrode bimorph, 188 sub-apertures; Hayano et al. 2008, Proc. SPIE 7015, 701510).
# Merged onto config/config.yaml:
#   snakemake -j2 calibration --configfile config/systems/ao188.yaml
# Where a value is not the paper's (config/config.yaml) or from the reference above, the
# comment says "assumed". Defocus distances stay in an f/60 beam, as in the paper.

telescope:
  diameter_m: 8.2              # Subaru primary
  obstruction_m: 1.3           # assumed: about 0.16 D
  pupil_pixels: 256            # 3.2 cm pixels: sub-aperture pixel areas within 4.8 % of equal
                               #   (the validation refuses more than 5 %)

dm:
  influence_pixels: 276        # 237 / 220 of the pupil, as the paper's system

wfs:
  rings: [10, 16, 21, 27, 32, 38, 44]  # assumed: curvao.optics.pupil.near_square_rings(188, ...)

atmosphere:
  screen_pixels: [288, 2048]   # rows >= dm.influence_pixels

loop:
  rate_hz: 1000.0              # assumed (the paper's rate)
  iterations: 1000             # calibration study: 1 s per loop (first 50 discarded)

# The optimum defocus scales as f^2 sqrt(N) / D (Eq. 3): D sqrt(N) = 112 m against the
# paper's 70.7 m, about 1.35 m per arcsec of seeing.
bank:
  defocus_m: {start: 0.2, stop: 3.0, step: 0.2}  # 15 command matrices (188 actuators each)

sweep:                         # calibration study: 6 x 12 x 4 loops per realisation; 4 gains,
                               #   not 5, to keep the study within 1 h on 2 cores (its loops
                               #   cost about 3x those of MACAO)
  seeing_arcsec: {start: 0.3, stop: 1.3, num: 6}
  defocus_m: {start: 0.2, stop: 2.4, step: 0.2}
  gain: {start: 0.4, stop: 1.0, step: 0.2}

imaging:
  exposure_iterations: 200

realizations:
  count: 3
  sweep_window: 12             # the whole defocus grid in every realisation (best fixed defocus)
  longexposure: 6
  k3: 4
  adaptive: 1

adaptive:
  screen_pixels: [288, 4896]   # a 70 s scenario moves 140 m = 4371 px (and the window); 17 x 288
  controller: {bounds_m: [0.2, 3.0]}
