"""Common start of the Snakemake rule scripts.

Imports nothing heavy at first, because the thread counts must be in the environment
before NumPy (and its BLAS) or scipy.fft is first imported.

:func:`prepare` also makes SIGTERM and SIGINT end the script as an exception would, so
``finally`` blocks run (a sweep closes its dask workers, a half-written store's temporary
directory is removed), ends the job when the ``snakemake`` running it is gone
(:func:`stop_with_snakemake`), and checks every input store against its checksums before
any computation.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
from pathlib import Path

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def prepare(smk, threads: int | None = None, echo: bool = False) -> logging.Logger:
    """Pin the BLAS/OpenMP threads and send log records to the rule's log file.

    Parameters
    ----------
    smk : snakemake.script.Snakemake
        The ``snakemake`` object of the script.
    threads : int, optional
        Threads per process (default: the rule's ``threads``). Rules that start
        worker processes pass 1: workers inherit the environment.
    echo : bool
        Also write the records to stderr (progress of long rules).

    Returns
    -------
    logging.Logger
        The ``curvao`` logger.
    """
    n = str(smk.threads if threads is None else threads)
    for var in THREAD_VARIABLES:
        os.environ[var] = n
    handlers: list[logging.Handler] = [logging.FileHandler(smk.log[0])]
    if echo:
        handlers.append(logging.StreamHandler(sys.stderr))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", handlers=handlers)
    logging.captureWarnings(True)
    # dask's scheduler and nanny chatter would bury the progress lines of the stages
    logging.getLogger("distributed").setLevel(logging.WARNING)
    log = logging.getLogger("curvao")
    stop_on_signals()
    stop_with_snakemake()
    report_user_errors(log)
    check_input_stores([str(p) for p in smk.input], log)
    return log


def report_user_errors(log: logging.Logger) -> None:
    """End the script on an error of the user's making (a configuration that fails only
    here, a damaged store: :class:`curvao.config.ConfigError`,
    :class:`curvao.store.integrity.StoreIntegrityError`) with its message in the rule's log
    and on stderr, exit status 1, and no traceback; any other error keeps its traceback."""
    previous = sys.excepthook

    def hook(kind, error, trace) -> None:
        from curvao.config.messages import ConfigError
        from curvao.store.integrity import StoreIntegrityError

        if issubclass(kind, ConfigError | StoreIntegrityError):
            log.error("%s", error)
            print(f"curvao: error: {error}", file=sys.stderr)
            return  # the interpreter then exits with status 1
        previous(kind, error, trace)

    sys.excepthook = hook


def _snakemake_process():
    """The ``snakemake`` process this job descends from (psutil), or None."""
    import psutil

    try:
        for parent in psutil.Process().parents():
            # "python -m snakemake ..." or ".../bin/snakemake ...", not the shell that
            # runs this script from .snakemake/scripts/
            if any(Path(part).name == "snakemake" for part in parent.cmdline()[:3]):
                return parent
    except (psutil.Error, OSError):
        return None
    return None


def stop_with_snakemake(poll_s: float = 2.0) -> None:
    """End this job, and the processes it started (dask workers), when the ``snakemake``
    that runs it is gone.

    A ``snakemake`` killed outright (SIGKILL, an out-of-memory kill) cannot pass a signal
    on, and its jobs would run on without anyone to collect them. A daemon thread looks
    every ``poll_s`` seconds; once the process is gone it sends SIGTERM to this job's
    descendants (SIGKILL to those left after a grace period) and to the job itself, which
    then unwinds (:func:`stop_on_signals`).
    """
    import threading

    parent = _snakemake_process()
    if parent is None:
        return

    def watch() -> None:
        import time

        from curvao.snakemake.snakehooks import terminate_descendants

        while parent.is_running() and parent.status() != "zombie":
            time.sleep(poll_s)
        logging.getLogger("curvao").error(
            "snakemake (pid %d) is gone: stopping this job and its workers", parent.pid
        )
        terminate_descendants()
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="curvao-watch-snakemake", daemon=True).start()


def _stop(signum: int, frame) -> None:
    # a second signal while cleaning up must not cut the cleanup short
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, signal.SIG_IGN)
    raise SystemExit(128 + signum)


def stop_on_signals() -> None:
    """Turn SIGTERM and SIGINT into ``SystemExit(128 + signal)`` in this process.

    Python ends on SIGTERM without running ``finally`` blocks or context-manager exits;
    with this it unwinds as from an exception. Signals that were ignored when the process
    started (``nohup``, background jobs of a non-interactive shell) stay ignored.
    """
    for sig in (signal.SIGTERM, signal.SIGINT):
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, _stop)


def check_input_stores(paths: list[str], log: logging.Logger) -> None:
    """Check every input store (a ``.zarr`` directory) against its checksums.

    Ends the script with the message of :class:`curvao.store.integrity.StoreIntegrityError` (the
    store, what differs, the command that rebuilds it) if one is damaged or has none.
    """
    from curvao.store.integrity import StoreIntegrityError, check_store

    for path in paths:
        if path.endswith(".zarr") and Path(path).is_dir():
            try:
                check_store(path)
            except StoreIntegrityError as err:
                log.error("input store %s", err)
                raise SystemExit(f"input store {err}") from None
            except (OSError, ValueError) as err:  # not readable as a store at all
                log.error("input store %s", err)
                raise SystemExit(f"input store {err}") from None


def rule_settings(smk):
    """The typed settings (:class:`curvao.config.settings.Settings`) of the rule's
    configuration. The Snakefile validated it before any job started."""
    from curvao.config.settings import parse_settings

    return parse_settings(smk.config, validate=False)
