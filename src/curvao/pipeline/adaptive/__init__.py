"""Sec. 4: the defocus adjusted in the loop: the k3 calibration of Eq. 5, the scenario
runs of Figs. 3-6, the magnitude scan and their stores."""
