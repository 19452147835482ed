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
                               #   which no light up to Nyquist wraps into the 1.6 R collection disc,
                               #   a multiple of 16 with factors 2, 3, 5; light bound outside the disc
                               #   is rolled off first (curvao.wfs.fresnel.escape_taper): 640 px at l = 0.1 m
                               #   and 0.2, 400 at 0.6, 384 from 0.7 m
                               #   (curvao.wfs.fresnel.fresnel_grid_size; checked in tests/test_wfs.py)
  field_stop_arcsec: 4.0       # sky area per sub-aperture for the sky background (not in the paper)

dm:
  influence_pixels: 237        # Table 1: influence functions stored on 237 x 237
  outer_radius: 1.6            # electrodes of the outer ring reach 1.6 pupil radii; rim held at w = 0
  min_curvature_radius_m: 13.0 # Table 1: minimal curvature radius; bounds |V| (curvao.optics.bimorph)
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
  max_condition: 15.0          # condition-number cap of every command matrix: singular modes weaker than
                               #   1/15 of the strongest are left out (YAO's mat.condition in its curvature
                               #   examples; measured in docs/reproduction.md, "The reconstructor")

bank:
  defocus_m: {start: 0.1, stop: 3.0, step: 0.1}  # Sec. 4: 30 command matrices, 0.1 .. 3.0 m

imaging:
  exposure_iterations: 500     # frames summed for the pre-loop long-exposure image (not given)
  oversampling: 2              # image pixels per lambda/D at Nyquist = 2 (Nyquist sampling)

realizations:                  # independent realisations: each its own phase screens and noise streams,
                               #   derived from the master seed (curvao.pipeline.realizations); realisation 0 is
                               #   the single-screen run. Results carry a `realization` dimension.
  count: 4                     # R of the Sec. 3 sweep and its fits (l0, g0, k2): mean +- spread over R
  sweep_window: 2              # realisations > 0 run, per seeing, only the defocus values within 2 steps
                               #   of realisation 0's optimum (widened while their optimum is on the edge)
  longexposure: 16             # theta50 realisations (cheap; >= count, the fits use the first `count`)
  k3: 8                        # k3 loops (Sec. 4 screens; cheap)
  adaptive: 8                  # Sec. 4 scenario runs (Figs. 3-6) and the magnitude scan

sweep:                         # Sec. 3: every (seeing, defocus, gain) is one closed loop of loop.iterations
  seeing_arcsec: {start: 0.2, stop: 1.4, num: 22}  # Sec. 3: 22 seeing values between 0.2" and 1.4" (at 0.5 um)
  defocus_m: {start: 0.1, stop: 1.8, step: 0.1}    # Sec. 3: l = 0.1 .. 1.8 m (each must be a bank value)
  gain: {start: 0.1, stop: 1.0, step: 0.1}         # Sec. 3 / Table 1: g = 0.1 .. 1.0
  scheduler_address: null      # null: a LocalCluster on 127.0.0.1 with the rule's threads; or a running
                               #   scheduler, "tls://host:8786" (README: Running on a cluster)
  security: null               # TLS for a tls:// scheduler: {ca_file, cert_file, key_file} (PEM files);
                               #   null: dask's own settings (DASK_DISTRIBUTED__COMM__TLS__*), if any
  split: none                  # Snakemake jobs of the sweep: none = one job; seeing = one job per
                               #   seeing value plus a merge job (batch clusters); same store either way
  divergence_ratio: 1.0        # flag a loop as diverged when its final residual rms exceeds the
                               #   open-loop rms times this (our criterion; the paper gives none)
  abort_ratio: 10.0            # stop a loop whose residual rms stays above 10x the open-loop rms for
                               #   10 iterations (diverged, Strehl ~0 from then on); null: never

adaptive:                      # Sec. 4: the defocus adjusted during the loop (k3, Figs. 3-6)
  rate_hz: 200.0               # Table 1 (Sec. 4): 200 Hz; the wind moves 2 m/s / 200 Hz = 0.28 px per frame
  screen_pixels: [256, 4352]   # Table 1 (Sec. 4) gives 4096 x 256; a 70 s run moves the 237 px window by
                               #   3898 px, so it needs 4136 columns, and the subharmonic screen is not
                               #   periodic (curvao.atmosphere.phase_screens): 4352 = 17 x 256 (square FFT cells), our
                               #   choice. Generated in this stage with rng([seed, 1]), separate from the
                               #   Sec. 3 screen (rng([seed, 0])); the loops start at column 0
  iterations_per_seeing: 1000  # Sec. 4: the screen is rescaled to the next seeing every 5 s = 1000 iterations
  phase_variance: grid         # sigma_phi^2 of Eq. 5 (k3 and the controller): grid = the paper's, sum of phi^2
                               #   over the 237 x 237 influence-function grid / 237^2, piston kept; pupil =
                               #   variance over the pupil pixels, piston removed; higher_order = the same
                               #   with tip and tilt removed too (not the paper's) (curvao.control.defocus_control)
  controller:                  # Sec. 4: the in-loop defocus adjustment (curvao.control.defocus_control.DefocusController)
    start: 300                 # Sec. 4: first adjustment before iteration 300
    period: 4                  # Sec. 4: then every 4th iteration
    window: 100                # Sec. 4: mirror-phase variance averaged over the last 100 iterations (0.5 s)
    bounds_m: [0.1, 3.0]       # Sec. 4: the defocus is snapped to the bank within 0.1 .. 3.0 m
  k3:                          # Sec. 4: calibration of Eq. 5, one loop per seeing of the sweep at (l0, g0)
    iterations: 500            # Sec. 4: 500 iterations per seeing
    start: 300                 # Sec. 4: estimates from iteration 300 on (200 realisations per seeing)
    window: 100                # Sec. 4: each over the last 100 iterations
  scenarios:                   # Sec. 4 runs; each is run with the defocus adjusted and held at its initial
                               #   value. Keys: sequence (rising | random | file) with its parameters,
                               #   steps (seeing values, one per iterations_per_seeing), initial_seeing_arcsec
                               #   (seeing of the long-exposure image that sets the initial defocus by Eq. 4;
                               #   it replaces the first step; null: the first step's seeing), magnitudes
                               #   (one run pair per star magnitude), figure (paper figure drawn from it, or null)
    rising:                    # Fig. 4: seeing rising from 0.2" (see curvao.atmosphere.seeing_sequences for the 0.2-1.4" choice)
      sequence: rising
      start_arcsec: 0.2        # Fig. 4 / Sec. 4 text: from 0.2"
      stop_arcsec: 1.4         # Sec. 4 text and Table 1: to 1.4" (the caption's 0.05" steps reach 0.85")
      steps: 14                # 70 s / 5 s
      initial_seeing_arcsec: 0.2  # Fig. 4: long-exposure image at 0.2"
      magnitudes: [5.0]        # Table 1
      figure: 4
    random:                    # Fig. 5: seeing drawn at random in 0.1 .. 1.8" every 5 s
      sequence: random
      low_arcsec: 0.1          # Table 1 (Sec. 4): [0.1", 1.8"]
      high_arcsec: 1.8
      steps: 14                # 70 s / 5 s
      seed_offset: 0           # draws from rng([seed, 2, seed_offset]) (our choice)
      initial_seeing_arcsec: 0.15  # Fig. 5: long-exposure image at 0.15"
      magnitudes: [5.0]        # Table 1
      figure: 5
    faint:                     # Fig. 6: random seeing, initial defocus set at 1.6", magnitudes 5, 9, 11
      sequence: random
      low_arcsec: 0.1          # Fig. 6 caption: between 0.1" and 1.8"
      high_arcsec: 1.8
      steps: 14                # 70 s / 5 s
      seed_offset: 0           # the same draws as Fig. 5 (our choice): only the first step differs
      initial_seeing_arcsec: 1.6  # Fig. 6: defocus determined when the seeing is 1.6"
      magnitudes: [5.0, 9.0, 11.0]  # Fig. 6: black, magenta, blue
      figure: 6
    faint_aperture:            # Fig. 6 again with YAO's photon budget: the zero point per telescope
      sequence: random         #   aperture (2.5e7 photons/frame at mag 5 and 1 kHz) instead of per m^2
      low_arcsec: 0.1          #   (Table 1), which leaves photon noise negligible even at mag 11;
      high_arcsec: 1.8         #   our addition, to show what each convention gives
      steps: 14
      seed_offset: 0
      initial_seeing_arcsec: 1.6
      magnitudes: [5.0, 9.0, 11.0]
      figure: null
      zero_point_per: aperture # optional per-scenario override of source.zero_point_per
    # recorded:                # a recorded seeing file (no recording ships with curvao), e.g.:
    #   sequence: file
    #   path: data/dimm.dat    # relative to the directory Snakemake runs in, or absolute
    #   format: auto           # auto | mkwc | csv (curvao.atmosphere.seeing_files.read_seeing_file)
    #   mode: index            # index: sample k -> step k; time: 1:1 replay (curvao.atmosphere.seeing_sequences.resample_to_steps)
    #   steps: 14
    #   initial_seeing_arcsec: null
    #   magnitudes: [5.0]
    #   figure: null

magnitude_scan:                # Fig. 6 over more magnitudes (curvao.pipeline.magnitude_scan): the average Strehl
                               #   gained by adjusting the defocus against holding it, as a function of the
                               #   photons per sub-aperture, results/magnitude_scan.zarr; null: no scan
  scenario: faint              # the Fig. 6 scenario: random seeing 0.1-1.8", initial defocus set at 1.6"
  magnitudes: [5.0, 9.0, 11.0, 13.0, 15.0, 16.0, 17.0, 18.0]  # our choice: the paper's 5 / 9 / 11 and on
                               #   to 10 star photons per sub-aperture and frame (per aperture, mag 18)
  zero_points: [m2, aperture]  # both readings of source.zero_point (Table 1 per m^2, YAO per aperture)
                               #   16 run pairs x realizations.adaptive: 256 runs of 14000 iterations
