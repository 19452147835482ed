"""FFT engines for the curvature sensor: FFTW plans with kept wisdom, or scipy.fft.

The sensor needs, per field, one forward 2-D transform of the pupil field and
one inverse transform of the two defocused spectra. Both are unnormalised here
(the sensor folds ``1 / n^2`` into its transfer function), on work arrays the
engine owns, so an iteration allocates nothing: the forward transform writes the
spectrum into the first of the two planes, and the inverse works in place. Three
grids in all (3.8 MB at 400 px) instead of six with a separate spectrum and an
out-of-place inverse (7.7 MB), which leaves more of the cache to the mirror's 12 MB
influence matrix.

Backends
--------
``fftw`` (pyFFTW, the default where it is installed)
    Plans made once per grid size. FFTW picks a plan by timing candidates
    (``FFTW_PATIENT`` by default): at 400 px that is 0.46 ms per complex64
    transform on this project's reference machine against 0.95 ms for
    scipy's pocketfft. Different plans round differently, so the chosen
    plans ("wisdom") are written to a file and every later process on the
    machine reuses them: the same configuration and seed then give the same
    numbers with any number of workers, and on every rerun. A new machine
    plans afresh, which changes results at the float32 rounding level.
``scipy``
    ``scipy.fft`` (pocketfft), deterministic, no plans.

Environment
-----------
``CURVAO_FFT``
    ``auto`` (default: ``fftw`` if pyFFTW imports, else ``scipy``), ``fftw`` or ``scipy``.
``CURVAO_FFTW_PLANNER``
    ``estimate``, ``measure``, ``patient`` (default) or ``exhaustive``.
``CURVAO_FFTW_WISDOM``
    Wisdom file; default ``$XDG_CACHE_HOME/curvao/fftw-wisdom-<machine>.json``
    (``~/.cache`` when unset). Planning holds a lock on ``<file>.lock``, so
    concurrent processes plan each size once.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import scipy.fft as sfft

BACKENDS = ("auto", "fftw", "scipy")
PLANNERS = ("estimate", "measure", "patient", "exhaustive")


def backend_name(requested: str | None = None) -> str:
    """Resolve the FFT backend (``"fftw"`` or ``"scipy"``).

    Parameters
    ----------
    requested : str, optional
        ``"auto"``, ``"fftw"`` or ``"scipy"``; default ``$CURVAO_FFT`` or ``"auto"``.
    """
    name = (requested or os.environ.get("CURVAO_FFT") or "auto").strip().lower()
    if name not in BACKENDS:
        raise ValueError(f"CURVAO_FFT={name!r}: allowed are {', '.join(BACKENDS)}")
    if name == "scipy":
        return "scipy"
    try:
        import pyfftw  # noqa: F401
    except ImportError as exc:
        if name == "fftw":
            raise ImportError("CURVAO_FFT=fftw needs pyFFTW (pip install pyfftw)") from exc
        return "scipy"
    return "fftw"


def planner() -> str:
    """FFTW planner effort from ``$CURVAO_FFTW_PLANNER`` (default ``"patient"``)."""
    name = os.environ.get("CURVAO_FFTW_PLANNER", "patient").strip().lower()
    if name not in PLANNERS:
        raise ValueError(f"CURVAO_FFTW_PLANNER={name!r}: allowed are {', '.join(PLANNERS)}")
    return name


def machine_key() -> str:
    """Short hash of what FFTW plans depend on: CPU model and features, FFTW build."""
    import pyfftw

    cpu = ""
    with contextlib.suppress(OSError):
        text = Path("/proc/cpuinfo").read_text()
        lines = [ln for ln in text.splitlines() if ln.startswith(("model name", "flags"))]
        cpu = "\n".join(sorted(set(lines)))
    ident = "|".join([platform.machine(), platform.processor(), cpu, pyfftw.__version__])
    return hashlib.sha256(ident.encode()).hexdigest()[:12]


def wisdom_file() -> Path:
    """Where FFTW wisdom is kept (see the module docstring)."""
    env = os.environ.get("CURVAO_FFTW_WISDOM")
    if env:
        return Path(env).expanduser()
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "curvao" / f"fftw-wisdom-{machine_key()}.json"


def _read_wisdom(path: Path) -> tuple[bytes, ...] | None:
    try:
        doc = json.loads(path.read_text())
        return tuple(base64.b64decode(w) for w in doc["wisdom"])
    except FileNotFoundError:
        return None
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(
            f"FFTW wisdom file {path} is malformed ({exc}); delete it to plan afresh"
        ) from exc


def _write_wisdom(path: Path, wisdom: tuple[bytes, ...]) -> None:
    import pyfftw

    doc = {
        "pyfftw": pyfftw.__version__,
        "machine": machine_key(),
        "wisdom": [base64.b64encode(w).decode() for w in wisdom],
    }
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, path)


@contextlib.contextmanager
def _locked(path: Path):
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def describe() -> str:
    """The FFT back end of this process in words, e.g. ``"pyfftw 0.15.1, patient, wisdom
    ~/.cache/curvao/fftw-wisdom-1a2b3c4d5e6f.json"`` or ``"scipy.fft"``."""
    if backend_name() != "fftw":
        return "scipy.fft"
    import pyfftw

    return f"pyfftw {pyfftw.__version__}, {planner()}, wisdom {wisdom_file()}"


class FresnelFFT:
    """Work arrays and transforms of one ``n x n`` sensor grid.

    Attributes
    ----------
    field : ndarray, complex64 (n, n)
        Pupil field; the caller writes the pupil pixels, the rest stays zero.
    planes : ndarray, complex64 (2, n, n)
        :meth:`forward` leaves the spectrum in ``planes[0]``; the caller writes the two
        defocused spectra, and :meth:`inverse` turns them into the two fields.
    backend : str
        ``"fftw"``, ``"scipy"`` or ``"cupy"`` (when ``xp`` is CuPy).
    """

    def __init__(self, n: int, backend: str | None = None, xp=np) -> None:
        self.n = int(n)
        self.xp = xp
        if xp is not np:  # CuPy: cuFFT, with cupy's own plan cache
            self.backend = "cupy"
            self.field = xp.zeros((n, n), dtype=np.complex64)
            self.planes = xp.empty((2, n, n), dtype=np.complex64)
            return
        self.backend = backend_name(backend)
        if self.backend == "fftw":
            self._plan_fftw()
        else:
            self.field = np.zeros((n, n), dtype=np.complex64)
            self.planes = np.empty((2, n, n), dtype=np.complex64)

    def _plan_fftw(self) -> None:
        import pyfftw

        n = self.n
        empty = pyfftw.empty_aligned
        self.field = empty((n, n), dtype=np.complex64)
        self.planes = empty((2, n, n), dtype=np.complex64)
        effort = f"FFTW_{planner().upper()}"
        path = wisdom_file()
        with _locked(path):
            stored = _read_wisdom(path)
            if stored is not None:
                pyfftw.import_wisdom(stored)
            before = pyfftw.export_wisdom()
            # planning overwrites the arrays, so it comes before any data
            self._forward = pyfftw.FFTW(
                self.field, self.planes[0], axes=(0, 1), flags=(effort,), threads=1
            )
            self._inverse = pyfftw.FFTW(
                self.planes,
                self.planes,
                axes=(1, 2),
                direction="FFTW_BACKWARD",
                flags=(effort,),
                threads=1,
                normalise_idft=False,
            )
            after = pyfftw.export_wisdom()
            if after != before or stored is None:
                _write_wisdom(path, after)
        self.field[...] = 0

    def forward(self) -> np.ndarray:
        """Unnormalised forward transform of :attr:`field` into ``planes[0]``, returned."""
        if self.backend == "fftw":
            self._forward.execute()
        elif self.backend == "cupy":
            self.planes[0] = self.xp.fft.fft2(self.field)
        else:
            self.planes[0] = sfft.fft2(self.field, workers=1)
        return self.planes[0]

    def inverse(self) -> np.ndarray:
        """Unnormalised inverse transform of both :attr:`planes`, in place; returned."""
        if self.backend == "fftw":
            self._inverse.execute()
        elif self.backend == "cupy":
            self.planes[...] = self.xp.fft.ifft2(self.planes, norm="forward")
        else:
            self.planes[...] = sfft.ifft2(self.planes, norm="forward", workers=1)
        return self.planes

    def time_iteration(self, repeats: int = 20, warmup: int = 2) -> float:
        """Median seconds [s] of one iteration's transforms (:meth:`forward`, then
        :meth:`inverse`), timed now on these work arrays.

        The field is filled with ones for the timing and left zero afterwards, as a new
        engine's; the planes are left overwritten. It may therefore run between two of a
        sensor's measurements, which write the pupil pixels and both planes afresh.

        Parameters
        ----------
        repeats : int
            Iterations timed.
        warmup : int
            Untimed iterations before them.
        """
        if repeats < 1 or warmup < 0:
            raise ValueError(f"repeats ({repeats}) must be >= 1 and warmup ({warmup}) >= 0")
        gpu = self.backend == "cupy"
        self.field[...] = 1
        times = []
        for k in range(warmup + repeats):
            t = time.perf_counter()
            self.forward()
            self.inverse()
            if gpu:
                self.xp.cuda.Device().synchronize()
            if k >= warmup:
                times.append(time.perf_counter() - t)
        self.field[...] = 0
        return float(np.median(times))


class FFTProbe:
    """A loop's ``progress`` callback that times its sensor's transforms now and then.

    After every ``every``-th iteration it times ``repeats`` iterations' transforms on the
    engine (:meth:`FresnelFFT.time_iteration`); the seconds it spends doing so are summed
    in :attr:`spent`, for the caller to take off the loop's time. The loop's numbers are
    unchanged: each of its iterations writes the work arrays afresh. On a machine whose
    speed drifts, the mean burst is the FFT time of the same minutes as the loop.

    Parameters
    ----------
    engine : FresnelFFT
        The loop's sensor's engine (``sensor.fft_engine``).
    every : int
        Loop iterations between two bursts.
    repeats : int
        Iterations' transforms timed per burst (after two untimed ones); a burst gives
        their median.
    """

    def __init__(self, engine: FresnelFFT, every: int = 100, repeats: int = 15) -> None:
        if every < 1 or repeats < 1:
            raise ValueError(f"every ({every}) and repeats ({repeats}) must be >= 1")
        self.engine = engine
        self.every = every
        self.repeats = repeats
        self.samples: list[float] = []
        self.spent = 0.0

    def burst(self) -> None:
        """Time one burst now."""
        t0 = time.perf_counter()
        self.samples.append(self.engine.time_iteration(self.repeats, warmup=2))
        self.spent += time.perf_counter() - t0

    def __call__(self, t: int, iterations: int) -> None:
        if t % self.every == 0:
            self.burst()

    def seconds(self) -> float:
        """Mean over the bursts of one iteration's transforms [s]."""
        if not self.samples:
            raise RuntimeError("no burst was timed")
        return float(np.mean(self.samples))

    def spread(self) -> list[float]:
        """``[fastest, slowest]`` burst [s]."""
        return [float(min(self.samples)), float(max(self.samples))]


def plan_grids(sizes, repeats: int = 20) -> list[dict]:
    """Plan (or load the kept plans of) every grid size and time its transforms.

    FFTW picks a plan by timing candidates, so a plan made while other jobs load the
    cores can be a slow one, and it is then kept for every later run: measured on a
    2-core machine (Xeon, 2.0 GHz), one iteration's 640 px transforms were slower with
    plans made beside another job (the bank's second job) than with plans made on the
    idle machine in each of seven alternating pairs of runs, by 1.1x to 1.7x (14.5 against
    9.6 ms in the quietest pair).
    The workflow therefore plans all its grids first, in a job that runs alone
    (rule ``fft_plans``).

    Parameters
    ----------
    sizes : iterable of int
        Grid sizes [pixels].
    repeats : int
        Iterations timed per size (forward and inverse transform).

    Returns
    -------
    list of dict
        Per size, in increasing size: ``grid`` [pixels], ``planning_s`` [s] (under a
        second when the plans were kept from an earlier run, up to minutes for a new
        size with FFTW_PATIENT) and
        ``transform_ms`` [ms], the median time of one iteration's transforms.
    """
    out = []
    for n in sorted({int(s) for s in sizes}):
        t0 = time.perf_counter()
        engine = FresnelFFT(n)
        planning = time.perf_counter() - t0
        seconds = engine.time_iteration(repeats)
        out.append(
            {
                "grid": n,
                "planning_s": round(planning, 3),
                "transform_ms": round(1e3 * seconds, 3),
            }
        )
    return out
