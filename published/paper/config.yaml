# The paper-scale reproduction kept in the repository: config/config.yaml (the paper's
# system, Table 1, with its realisations: 4 of the sweep, 16 of theta50, 8 of k3, 4 of the
# Sec. 4 runs) with the sweep split by (realisation, seeing), so that it can be run over
# several sittings and machines, each finished part kept here as it comes.
#   python -m curvao.publish published/paper --commit      (see docs/publishing.md)
sweep:
  split: seeing
