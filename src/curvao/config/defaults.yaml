# curvao default configuration: the paper's system (Kellerer, Chun & Ftaclas, Table 1).
# `snakemake -j2` with it is the full reproduction. Units are in the key names; seeing is
# always the FWHM at 0.5 um in arcsec. A configuration file names only what differs; each
# comment says what a key sets and where its default comes from.
# Generated from the model (curvao.config.sections) by `python -m curvao.config.reference`.
seed: 20100101                 # master random seed of the phase screens and the photon noise

telescope:                     # the primary mirror and its sampling
  diameter_m: 7.9              # Table 1: pupil diameter D [m]
  obstruction_m: 1.0           # Table 1: central obstruction diameter [m], < diameter_m
  pupil_pixels: 220            # Table 1: pixels across D (dx = 3.59 cm for the paper's system)
  focal_ratio: 60              # Sec. 3 (an f/60 beam): focal ratio N of the beam the defocus
                               #   distances are given in; f = N D

wfs:                           # the curvature sensor
  wavelength_m: 7.0e-7         # Table 1: sensing wavelength [m]
  rings: [8, 16, 24, 32]       # our choice (Fig. 1 shows 80 sub-apertures on rings, the counts are
                               #   not given): sub-apertures on each ring, centre outwards;
                               #   equal-area rings
  outer_collection_radius: 1.6 # YAO's convention: outer edge of the outer ring [pupil radii]: it
                               #   collects light out to this radius
  grid: auto                   # our choice: Fresnel grid [px]: an integer, or auto = per defocus
                               #   the smallest grid on which no light up to Nyquist wraps into the
                               #   collection disc, a multiple of 16 with factors 2, 3, 5 (light
                               #   bound outside the disc is rolled off first;
                               #   curvao.wfs.fresnel.fresnel_grid_size): 640 px at l = 0.1 and 0.2
                               #   m, 400 at 0.6, 384 from 0.7 m on the paper's system
  field_stop_arcsec: 4.0       # our choice (not in the paper): side of the sky area each
                               #   sub-aperture sees, for the sky background [arcsec]

dm:                            # the bimorph mirror
  influence_pixels: 237        # Table 1: side of the grid the influence functions are stored on
                               #   [px], >= telescope.pupil_pixels
  outer_radius: 1.6            # YAO's convention: outer edge of the outer electrode ring [pupil
                               #   radii]; the rim is held at w = 0
  min_curvature_radius_m: 13.0 # Table 1: minimal curvature radius of the mirror [m]; bounds the
                               #   voltages (curvao.optics.bimorph)
  laplacian_per_volt: 0.001    # our choice: surface Laplacian per volt [1/m/V]; sets the volt scale
                               #   only

source:                        # the guide star, the sky and the photon budget
  magnitude: 5.0               # Table 1: guide-star magnitude
  sky_magnitude: 20.0          # Table 1: sky surface brightness [mag per arcsec^2]
  zero_point: 1.0e+13          # Table 1: photon rate of a magnitude-0 source [photons s^-1 per m^2,
                               #   or per aperture]; write 1.0e+13 (YAML reads 1.0e13 as text)
  zero_point_per: m2           # Table 1: m2: the zero point is per m^2 of pupil (Table 1);
                               #   aperture: per telescope aperture (YAO)
  throughput: 0.25             # Table 1: atmospheric and instrumental throughput
  photon_noise: true           # Poisson noise on both defocused images

atmosphere:                    # the turbulent layer and the Sec. 3 phase screen
  wind_speed_m_s: 2.0          # Table 1: layer speed [m/s]
  layer_height_m: 100.0        # Table 1: layer altitude [m] (one on-axis layer: no effect on the
                               #   loop)
  outer_scale_m: null          # Table 1: outer scale L0 [m]; null: infinite
  screen_pixels: [256, 2048]   # Table 1 (Sec. 3): 2048 x 256: the Sec. 3 phase screen as [rows,
                               #   columns] [px]; the wind blows along the columns
  subharmonics: 3              # our choice: levels of subharmonics added to the FFT screen (its
                               #   tip-tilt power)
  screen_file: null            # a .npy phase screen [rad for r0 = 1 px] replacing the generated
                               #   one; null: none

loop:                          # the closed loop of the Sec. 3 sweep
  rate_hz: 1000.0              # Sec. 3: loop rate [Hz]
  delay_frames: 0              # Table 1: latency 0 s: read-out latency [frames]
  discard_iterations: 50       # Table 1: first iterations left out of the averages, < iterations
  iterations: 3000             # Sec. 3: 3 s at 1 kHz: iterations of a loop
  science_wavelength_m: 1.65e-6
                               #   Table 1: imaging wavelength of the Strehl ratio [m]
  gain: 0.5                    # our choice: integrator gain of a single loop (curvao loop,
                               #   curvao.closed_loop); Sec. 3 scans g = 0.1 .. 1.0 (sweep.gain)

calibration:                   # the interaction matrix and its inversion
  poke_rad: 0.1                # our choice: peak sensing-wavelength phase of a push-pull
                               #   calibration poke [rad]
  max_condition: 15.0          # YAO's mat.condition in its curvature examples: condition-number cap
                               #   of every command matrix: singular modes weaker than 1 /
                               #   max_condition of the strongest are left out (measured in
                               #   docs/reproduction.md, 'The reconstructor')

bank:                          # the command-matrix bank
  defocus_m: {start: 0.1, stop: 3.0, step: 0.1}
                               #   Sec. 4: 30 command matrices: defocus distances of the
                               #   command-matrix bank [m], start .. stop; each a whole number of
                               #   millimetres, stop below the focal length

imaging:                       # the long-exposure image taken before a loop
  exposure_iterations: 500     # our choice (not given): frames summed for the long-exposure image
                               #   taken before a loop
  oversampling: 2              # our choice: image pixels per lambda/D (2 = Nyquist sampling)

realizations:                  # independent realisations, each its own phase screens and noise
                               #   streams derived from the master seed (curvao.seeds); realisation
                               #   0 is the single-screen run, and results carry a realization
                               #   dimension
  count: 4                     # our choice: realisations R of the Sec. 3 sweep and its fits (l0,
                               #   g0, k2: mean +- spread over R); realisation 0 runs the whole grid
  sweep_window: 2              # our choice: realisations > 0 run, per seeing, the defocus values
                               #   within this many grid steps of realisation 0's optimum, widened
                               #   while their own optimum is on the window's edge
  longexposure: 16             # our choice: realisations of the long-exposure theta50, >= count
                               #   (the fits use one per sweep realisation)
  k3: 8                        # our choice: realisations of the k3 loops (Sec. 4 screens)
  adaptive: 8                  # our choice: realisations of the Sec. 4 scenario runs (Figs. 3-6)
                               #   and of the magnitude scan

sweep:                         # Sec. 3: every (seeing, defocus, gain) is one closed loop of
                               #   loop.iterations
  seeing_arcsec: {start: 0.2, stop: 1.4, num: 22}
                               #   Sec. 3: 22 values between 0.2 and 1.4 arcsec: seeing FWHM at 0.5
                               #   um [arcsec]: num values from start to stop
  defocus_m: {start: 0.1, stop: 1.8, step: 0.1}
                               #   Sec. 3: defocus distances of the sweep [m], start .. stop; each
                               #   must be a bank defocus
  gain: {start: 0.1, stop: 1.0, step: 0.1}
                               #   Sec. 3, Table 1: integrator gains, start .. stop, each in (0, 2]
  scheduler_address: null      # null: a LocalCluster on 127.0.0.1 with the rule's threads; or the
                               #   address of a running dask scheduler, e.g. tls://host:8786 (the
                               #   DASK_SCHEDULER_ADDRESS environment variable also works;
                               #   docs/cluster.md)
  security: null               # TLS for a tls:// scheduler: {ca_file, cert_file, key_file}, PEM
                               #   files; null: dask's own settings
                               #   (DASK_DISTRIBUTED__COMM__TLS__*), if any
  split: none                  # Snakemake jobs of the sweep: none = one job; seeing = one job per
                               #   realisation and seeing value writing a part store, then a merge
                               #   job (batch clusters); the merged store is the same bit for bit
  divergence_ratio: 1.0        # our criterion (the paper gives none): a loop is flagged diverged
                               #   when its residual rms over the last 10 % of iterations exceeds
                               #   the open-loop rms times this
  abort_ratio: 10.0            # our choice: a loop whose residual rms stays above this times the
                               #   open-loop rms for 10 iterations is stopped (diverged, Strehl ~0
                               #   from then on); null: never

adaptive:                      # Sec. 4: the defocus adjusted during the loop (k3, Figs. 3-6)
  rate_hz: 200.0               # Table 1 (Sec. 4): loop rate of the Sec. 4 runs [Hz]; the wind moves
                               #   2 m/s / 200 Hz = 0.28 px per frame
  screen_pixels: [256, 4352]   # our choice (Table 1 gives 4096 x 256 for Sec. 4): the Sec. 4 phase
                               #   screen as [rows, columns] [px], generated in this stage from
                               #   rng([seed, 1]), apart from the Sec. 3 screen; the loops start at
                               #   column 0. A 70 s run moves the 237 px window by 3898 px and needs
                               #   4136 columns, and the subharmonic screen is not periodic
                               #   (curvao.atmosphere.phase_screens): 4352 = 17 x 256, square FFT
                               #   cells
  iterations_per_seeing: 1000  # Sec. 4: every 5 s: iterations between two seeing changes (the
                               #   screen is rescaled to the next seeing)
  phase_variance: grid         # Sec. 4: the mirror-phase variance sigma_phi^2 of Eq. 5 that k3 and
                               #   the controller read: grid = the paper's, the sum of phi^2 over
                               #   the M x M influence-function grid divided by M^2, piston kept;
                               #   pupil = the variance over the pupil pixels, piston removed;
                               #   higher_order = the same with tip and tilt removed too (not the
                               #   paper's; calibrate k3 with it)
                               #   (curvao.control.defocus_control.variance_form)
  controller:                  # the in-loop defocus adjustment
                               #   (curvao.control.defocus_control.DefocusController)
    start: 300                 # Sec. 4: first adjustment before this iteration, >= window
    period: 4                  # Sec. 4: every 4th iteration: iterations between two adjustments
    window: 100                # Sec. 4: the last 100 iterations (0.5 s): iterations averaged in the
                               #   mirror-phase variance
    bounds_m: [0.1, 3.0]       # Sec. 4: the defocus is snapped to the bank within [low, high] [m]
  k3:                          # the calibration of Eq. 5: one loop per seeing of the sweep at its
                               #   (l0, g0)
    iterations: 500            # Sec. 4: iterations of each loop, > start
    start: 300                 # Sec. 4 (200 estimates per seeing): first iteration whose windowed
                               #   variance is used, >= window
    window: 100                # Sec. 4: iterations in each windowed variance
  scenarios:                   # the Sec. 4 runs by name (a letter, then letters, digits, '_' or
                               #   '-'); each runs with the defocus adjusted and held at its initial
                               #   value
    rising:                    # Fig. 4: seeing rising from 0.2 to 1.4 arcsec (Sec. 4 text and Table
                               #   1; the caption's 0.05 arcsec steps would reach 0.85), the
                               #   long-exposure image at 0.2 arcsec
      sequence: rising
      start_arcsec: 0.2
      stop_arcsec: 1.4
      steps: 14
      initial_seeing_arcsec: 0.2
      magnitudes: [5.0]
      figure: 4
    random:                    # Fig. 5: seeing drawn at random in 0.1 .. 1.8 arcsec every 5 s, from
                               #   rng([seed, 2, seed_offset]) (our choice), the long-exposure image
                               #   at 0.15 arcsec
      sequence: random
      low_arcsec: 0.1
      high_arcsec: 1.8
      seed_offset: 0
      steps: 14
      initial_seeing_arcsec: 0.15
      magnitudes: [5.0]
      figure: 5
    faint:                     # Fig. 6: the draws of Fig. 5 (our choice: only the first step
                               #   differs), the initial defocus set at 1.6 arcsec, magnitudes 5, 9,
                               #   11
      sequence: random
      low_arcsec: 0.1
      high_arcsec: 1.8
      seed_offset: 0
      steps: 14
      initial_seeing_arcsec: 1.6
      magnitudes: [5.0, 9.0, 11.0]
      figure: 6
    faint_aperture:            # Fig. 6 with YAO's photon budget, the zero point per telescope
                               #   aperture (2.5e7 photons per frame at magnitude 5 and 1 kHz),
                               #   which leaves photon noise negligible even at magnitude 11 (our
                               #   addition)
      sequence: random
      low_arcsec: 0.1
      high_arcsec: 1.8
      seed_offset: 0
      steps: 14
      initial_seeing_arcsec: 1.6
      magnitudes: [5.0, 9.0, 11.0]
      figure: null
      zero_point_per: aperture
    # recorded:                # a recorded seeing file (none ships with curvao)
    #   sequence: file
    #   path: data/dimm.dat
    #   format: auto
    #   mode: index
    #   steps: 14
    #   initial_seeing_arcsec: null
    #   magnitudes: [5.0]
    #   figure: null

magnitude_scan:                # Fig. 6 over more magnitudes
                               #   (curvao.pipeline.adaptive.magnitude_scan): the Strehl gained by
                               #   adjusting the defocus against holding it, as a function of the
                               #   photons per sub-aperture; null: no scan
  scenario: faint              # Fig. 6: the scenario of adaptive.scenarios to scan (its seeing
                               #   sequence, steps and initial seeing)
  magnitudes: [5.0, 9.0, 11.0, 13.0, 15.0, 16.0, 17.0, 18.0]
                               #   our choice: the paper's 5, 9, 11 and on to 10 star photons per
                               #   sub-aperture and frame (per aperture, magnitude 18): star
                               #   magnitudes of the scan
  zero_points: [m2, aperture]  # readings of source.zero_point to scan: m2 (per m^2, Table 1),
                               #   aperture (per telescope aperture, YAO); 16 run pairs x
                               #   realizations.adaptive: 256 runs of 14000 iterations by default
