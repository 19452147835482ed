"""Array back end: NumPy by default, CuPy only on request, with clear errors."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from curvao.compute.backend import array_module, module_of, to_host

HAS_CUPY = importlib.util.find_spec("cupy") is not None


def test_cpu_is_numpy_and_unknown_devices_are_refused():
    assert array_module("cpu") is np
    with pytest.raises(ValueError, match="device 'tpu': allowed are cpu, gpu"):
        array_module("tpu")
    a = np.arange(3.0)
    assert to_host(a) is a and module_of(a) is np


@pytest.mark.skipif(HAS_CUPY, reason="CuPy is installed here")
def test_gpu_without_cupy_says_how_to_install():
    from curvao.system import System

    with pytest.raises(ImportError, match=r"pip install -e \"\.\[gpu\]\""):
        array_module("gpu")
    with pytest.raises(ImportError, match="needs CuPy"):
        System.from_dataset(None, None, device="gpu")
