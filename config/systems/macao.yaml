# MACAO-like system: ESO's 60-element curvature AO on an 8.2 m VLT Unit Telescope
# (60-electrode bimorph, 60 sub-apertures; Arsenault et al. 2003, Proc. SPIE 4839, 174).
# Merged onto config/config.yaml:
#   snakemake -j2 calibration --configfile config/systems/macao.yaml
# Where a value is not the paper's (config/config.yaml) or from the reference above, the
# comment says "assumed". Defocus distances stay in an f/60 beam, as in the paper.

telescope:
  diameter_m: 8.2              # VLT UT primary
  obstruction_m: 1.116         # the UT secondary (M2) diameter
  pupil_pixels: 160            # 5.1 cm pixels: sub-aperture pixel areas within 3.1 % of equal
                               #   (the validation refuses more than 5 %)

dm:
  influence_pixels: 172        # 237 / 220 of the pupil, as the paper's system

wfs:
  rings: [6, 12, 18, 24]       # assumed: curvao.optics.pupil.near_square_rings(60, ...)

atmosphere:
  screen_pixels: [192, 2048]   # rows >= dm.influence_pixels

loop:
  rate_hz: 1000.0              # assumed (the paper's rate)
  iterations: 1000             # calibration study: 1 s per loop (first 50 discarded)

# The optimum defocus scales as f^2 sqrt(N) / D (Eq. 3): D sqrt(N) = 63.5 m against the
# paper's 70.7 m, about 0.76 m per arcsec of seeing.
sweep:                         # calibration study: 6 x 12 x 5 loops per realisation
  seeing_arcsec: {start: 0.3, stop: 1.3, num: 6}
  defocus_m: {start: 0.1, stop: 1.2, step: 0.1}
  gain: {start: 0.2, stop: 1.0, step: 0.2}

imaging:
  exposure_iterations: 200

realizations:
  count: 3
  sweep_window: 12             # the whole defocus grid in every realisation (best fixed defocus)
  longexposure: 6
  k3: 4
  adaptive: 1

adaptive:
  screen_pixels: [192, 3072]   # a 70 s scenario moves 140 m = 2732 px; 12 x 256 columns
