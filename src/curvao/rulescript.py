"""Common start of the Snakemake rule scripts.

Imports nothing heavy, because the thread counts must be in the environment before
NumPy (and its BLAS) or scipy.fft is first imported.
"""

from __future__ import annotations

import logging
import os
import sys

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
    return logging.getLogger("curvao")
