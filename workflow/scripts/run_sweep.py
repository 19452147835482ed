"""Snakemake script of rule ``sweep``: run or resume the Sec. 3 sweep, then store it."""

import os

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"  # one thread per dask worker (workers inherit this)

    import logging
    import sys

    from curvao import sweep

    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(message)s",
        handlers=[logging.FileHandler(smk.log[0]), logging.StreamHandler(sys.stderr)],
    )
    logging.captureWarnings(True)
    logging.getLogger("distributed").setLevel(logging.WARNING)

    sweep.run_sweep(
        smk.input.system, smk.input.bank, smk.config, smk.params.work, n_workers=smk.threads
    )
    sweep.finalize(smk.params.work, smk.output[0], smk.config)
    logging.getLogger("curvao.sweep").info("wrote %s", smk.output[0])
