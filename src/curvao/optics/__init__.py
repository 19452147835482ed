"""Telescope optics: the pupil and its sub-apertures, the bimorph mirror, images."""
