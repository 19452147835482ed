# PUEO-like system: the curvature AO bonnette of the 3.6 m Canada-France-Hawaii Telescope
# (19-electrode bimorph, 19-sub-aperture curvature sensor; Rigaut et al. 1998, PASP 110,
# 152). Merged onto config/config.yaml:
#   snakemake -j2 calibration --configfile config/systems/pueo.yaml
# Where a value is not the paper's (config/config.yaml) or from the reference above, the
# comment says "assumed". Defocus distances stay in an f/60 beam, as in the paper.

telescope:
  diameter_m: 3.6              # CFHT primary
  obstruction_m: 1.1           # assumed: about 0.3 D (CFHT's f/8 secondary and its baffle)
  pupil_pixels: 128            # 2.8 cm pixels: sub-aperture pixel areas within 2.3 % of equal
                               #   (the validation refuses more than 5 %)

dm:
  influence_pixels: 138        # 237 / 220 of the pupil, as the paper's system

wfs:
  rings: [1, 6, 12]            # a centre, 6 and 12: the classic 19-zone layout (assumed as
                               #   drawn for PUEO; curvao.optics.pupil.near_square_rings gives [7, 12])

atmosphere:
  screen_pixels: [160, 2048]   # rows >= dm.influence_pixels

loop:
  rate_hz: 1000.0              # the sensor's 1 kHz sampling (reference above)
  iterations: 1000             # calibration study: 1 s per loop (first 50 discarded)

# The optimum defocus scales as f^2 sqrt(N) / D (Eq. 3): with D sqrt(N) = 15.7 m against
# the paper's 70.7 m it is 4.5 times shorter, about 0.19 m per arcsec of seeing.
bank:
  defocus_m: {start: 0.03, stop: 0.9, step: 0.03}  # 30 command matrices

imaging:
  exposure_iterations: 200

sweep:                         # calibration study: 6 x 12 x 5 loops per realisation
  seeing_arcsec: {start: 0.3, stop: 1.3, num: 6}
  defocus_m: {start: 0.03, stop: 0.36, step: 0.03}
  gain: {start: 0.2, stop: 1.0, step: 0.2}

realizations:
  count: 3
  sweep_window: 12             # the whole defocus grid in every realisation (best fixed defocus)
  longexposure: 6
  k3: 4
  adaptive: 1

adaptive:
  screen_pixels: [160, 5376]   # a 70 s scenario moves 140 m = 4978 px; 21 x 256 columns
  controller: {bounds_m: [0.03, 0.9]}
