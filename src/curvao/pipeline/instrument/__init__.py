"""The calibration summary of one's own instrument: l0 per seeing, k2, k3, the law's
gain over the best fixed defocus."""
