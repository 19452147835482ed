"""Array back end: NumPy on the CPU (always), CuPy on a GPU (optional).

The sensor and the loop take the array module of their arrays from here; the
calibration, fits and stores stay on NumPy. Nothing in curvao needs a GPU: the
``gpu`` extra (``pip install -e ".[gpu]"``) adds CuPy where one exists.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

DEVICES = ("cpu", "gpu")


def array_module(device: str = "cpu") -> ModuleType:
    """NumPy for ``"cpu"``, CuPy for ``"gpu"``.

    Raises
    ------
    ValueError
        For another device name.
    ImportError
        For ``"gpu"`` without a working CuPy, saying how to install it.
    """
    if device == "cpu":
        return np
    if device != "gpu":
        raise ValueError(f"device {device!r}: allowed are {', '.join(DEVICES)}")
    try:
        import cupy
    except ImportError as exc:
        raise ImportError(
            "device 'gpu' needs CuPy: pip install -e \".[gpu]\" (and a CUDA GPU)"
        ) from exc
    return cupy


def to_host(a) -> np.ndarray:
    """A NumPy array from a NumPy or CuPy array (a copy only for CuPy)."""
    get = getattr(a, "get", None)
    return get() if callable(get) else np.asarray(a)


def module_of(a) -> ModuleType:
    """The array module (NumPy or CuPy) an array belongs to."""
    if type(a).__module__.startswith("cupy"):
        import cupy

        return cupy
    return np
