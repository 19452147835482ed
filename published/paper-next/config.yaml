# The paper-scale reproduction kept in the repository: config/config.yaml (the paper's
# system, Table 1, with its realisations: 4 of the sweep, 16 of theta50, 8 of k3, 8 of the
# Sec. 4 runs and of the magnitude scan) with the sweep split by (realisation, seeing), so
# that it can be run over several sittings and machines, each finished part kept here as
# it comes. It replaces published/paper when every store is made.
#   python -m curvao.release.publish published/paper-next --commit   (see docs/publishing.md)
sweep:
  split: seeing
