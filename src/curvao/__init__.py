"""curvao: a curvature-wavefront-sensor adaptive-optics simulator.

Reproduces Kellerer, Chun & Ftaclas, "Automatic sensitivity-adjustment for a
curvature sensor". SI units are used inside the library (m, rad, s); arcseconds
and micrometres appear only at the configuration and plotting edges.

The calls a notebook needs are here (from :mod:`curvao.simulation` and
:mod:`curvao.config`)::

    import curvao
    system = curvao.build_system()            # the defaults: the paper's system
    loop = curvao.closed_loop(system, seeing_arcsec=0.8, defocus_m=0.6, gain=0.5)

They are imported on first use, so that ``import curvao`` stays light (the command line
pins the BLAS threads before NumPy is loaded).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "build_system": "curvao.simulation",
    "closed_loop": "curvao.simulation",
    "command_matrices": "curvao.simulation",
    "command_matrix": "curvao.simulation",
    "influence_function": "curvao.simulation",
    "LoopOutcome": "curvao.simulation",
    "pupil_image": "curvao.simulation",
    "subaperture_image": "curvao.simulation",
    "sweep": "curvao.simulation",
    "System": "curvao.system",
    "ConfigError": "curvao.config",
    "DEFAULT_CONFIG": "curvao.config",
    "load_settings": "curvao.config",
    "open_store": "curvao.store",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'curvao' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
