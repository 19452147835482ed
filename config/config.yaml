# curvao default configuration: the paper's system (Kellerer, Chun & Ftaclas, Table 1).
# `snakemake -j2` with this file is the full reproduction.
# Units are in the key names; seeing is always the FWHM at 0.5 um in arcsec.

seed: 20100101                 # master random seed (screens, photon noise); any int >= 0

telescope:
  diameter_m: 7.9              # Table 1: D = 7.9 m
  obstruction_m: 1.0           # Table 1: central obstruction 1.0 m
  pupil_pixels: 220            # Table 1: D sampled by 220 pixels (dx = 3.59 cm)
  focal_ratio: 60              # Sec. 3: extra-focal distances are given in an f/60 beam (f = 60 D)

wfs:
  wavelength_m: 0.7e-6         # Table 1: sensing wavelength 0.7 um
  rings: [8, 16, 24, 32]       # Fig. 1 shows 80 sub-apertures on rings; counts not given: our choice
  outer_collection_radius: 1.6 # outer ring collects light out to 1.6 pupil radii (YAO convention)
  grid: auto                   # Fresnel grid [px]: an int, or "auto" = per defocus, the smallest grid on
                               #   which no light up to Nyquist wraps into the 1.6 R collection disc:
                               #   900 px at l = 0.1 m, 600 at 0.2, 400 at 0.6, 360 from 1.0 m
                               #   (curvao.wfs.fresnel_grid_size; checked in tests/test_wfs.py)
  field_stop_arcsec: 4.0       # sky area per sub-aperture for the sky background (not in the paper)

dm:
  influence_pixels: 237        # Table 1: influence functions stored on 237 x 237
  outer_radius: 1.6            # electrodes of the outer ring reach 1.6 pupil radii; rim held at w = 0
  min_curvature_radius_m: 13.0 # Table 1: minimal curvature radius; bounds |V| (see dm.py)
  laplacian_per_volt: 1.0e-3   # surface Laplacian per volt [1/m/V]; sets the volt scale only

source:
  magnitude: 5.0               # Table 1: target magnitude 5
  sky_magnitude: 20.0          # Table 1: sky magnitude 20 (per arcsec^2)
  zero_point: 1.0e+13          # Table 1: photons at magnitude 0 ("+" needed: YAML reads 1.0e13 as text)
  zero_point_per: m2           # "m2": photons m^-2 s^-1 (Table 1); "aperture": per full pupil (YAO)
  throughput: 0.25             # Table 1: atmospheric + instrumental throughput
  photon_noise: true           # Poisson noise on both defocused images

atmosphere:
  wind_speed_m_s: 2.0          # Table 1: layer speed 2 m/s
  layer_height_m: 100.0        # Table 1: one layer at 100 m (on-axis, single layer: no effect)
  outer_scale_m: null          # Table 1: L0 = infinity (null)
  screen_pixels: [256, 2048]   # Table 1 (Sec. 3): 2048 x 256 px, as (rows, columns); wind along columns
  subharmonics: 3              # levels of subharmonics added to the FFT screen (tip-tilt power)
  screen_file: null            # optional .npy screen (radians for r0 = 1 px) replacing the generated one

loop:
  rate_hz: 1000.0              # Sec. 3: 1000 Hz
  delay_frames: 0              # Table 1: read-out latency 0 s
  discard_iterations: 50       # Table 1: first 50 iterations disregarded
  iterations: 3000             # Sec. 3: 3 s at 1 kHz
  science_wavelength_m: 1.65e-6  # Table 1: imaging wavelength 1.65 um
  gain: 0.5                    # integrator gain of a single loop, in (0, 2]; Sec. 3 scans g = 0.1 .. 1.0

calibration:
  poke_rad: 0.1                # peak sensing-wavelength phase of a calibration push (push-pull)
  svd_threshold: 1.0e-3        # singular values below this fraction of the largest are filtered

bank:
  defocus_m: {start: 0.1, stop: 3.0, step: 0.1}  # Sec. 4: 30 command matrices, 0.1 .. 3.0 m

imaging:
  exposure_iterations: 500     # frames summed for the pre-loop long-exposure image (not given)
  oversampling: 2              # image pixels per lambda/D at Nyquist = 2 (Nyquist sampling)

sweep:                         # Sec. 3: every (seeing, defocus, gain) is one closed loop of loop.iterations
  seeing_arcsec: {start: 0.2, stop: 1.4, num: 22}  # Sec. 3: 22 seeing values between 0.2" and 1.4" (at 0.5 um)
  defocus_m: {start: 0.1, stop: 1.8, step: 0.1}    # Sec. 3: l = 0.1 .. 1.8 m (each must be a bank value)
  gain: {start: 0.1, stop: 1.0, step: 0.1}         # Sec. 3 / Table 1: g = 0.1 .. 1.0
  scheduler_address: null      # null: a LocalCluster with the rule's threads; or "tcp://host:8786"
  divergence_ratio: 1.0        # flag a loop as diverged when its final residual rms exceeds the
                               #   open-loop rms times this (our criterion; the paper gives none)
  abort_ratio: 10.0            # stop a loop whose residual rms stays above 10x the open-loop rms for
                               #   10 iterations (diverged, Strehl ~0 from then on); null: never
