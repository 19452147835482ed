# The paper-scale reproduction kept in the repository: config/config.yaml (the paper's
# system, Table 1, with its realisations: 4 of the sweep, 16 of theta50, 8 of k3, 4 of the
# Sec. 4 runs) with the sweep split by (realisation, seeing), so that it can be run over
# several sittings and machines, each finished part kept here as it comes.
#   python -m curvao.publish published/paper --commit      (see docs/publishing.md)
sweep:
  split: seeing
# The defaults of the code that made this run (826b161), in today's keys: its command
# matrices left out singular values below 1e-3 of the largest (a condition-number cap of
# 1000), and its Eq. 5 read the piston-removed mirror-phase variance over the pupil pixels.
calibration:
  max_condition: 1000.0
adaptive:
  phase_variance: pupil
