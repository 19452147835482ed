"""Sec. 3: the sweep of closed loops over seeing x defocus x gain, its stores, the
long-exposure images and the fits (l0, g0, k2, Eq. 4)."""
