"""Numerical engines: the array back end, FFT plans, compiled kernels, the lap clock."""
