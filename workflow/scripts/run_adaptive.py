"""Snakemake script of rule ``adaptive``: the Sec. 4 scenarios, adjusted and held."""

import os

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"  # one BLAS thread per loop (dask workers inherit this)

    import logging
    import sys
    import time

    from curvao import store
    from curvao.scenarios import run_adaptive_stage

    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(message)s",
        handlers=[logging.FileHandler(smk.log[0]), logging.StreamHandler(sys.stderr)],
    )
    logging.captureWarnings(True)
    logging.getLogger("distributed").setLevel(logging.WARNING)
    log = logging.getLogger("curvao.scenarios")

    start = time.perf_counter()
    ds = run_adaptive_stage(
        smk.input.system,
        smk.input.bank,
        smk.input.fits,
        smk.input.k3,
        smk.config,
        n_workers=smk.threads,
    )
    ds.attrs.update(store.provenance(smk.config, "adaptive"))
    store.write_store(ds, smk.output[0])
    final = ds["strehl_final"].to_pandas()
    log.info("average Strehl over each run:\n%s", final.to_string())
    log.info("wrote %s in %.1f s", smk.output[0], time.perf_counter() - start)
