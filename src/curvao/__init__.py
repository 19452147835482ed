"""curvao: a curvature-wavefront-sensor adaptive-optics simulator.

Reproduces Kellerer, Chun & Ftaclas, "Automatic sensitivity-adjustment for a
curvature sensor". SI units are used inside the library (m, rad, s); arcseconds
and micrometres appear only at the configuration and plotting edges.
"""

__version__ = "0.1.0"
