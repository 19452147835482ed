"""Snakemake script of rule ``system``: the optical system store from the configuration."""

import os

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(smk.threads)  # before NumPy is imported

    import logging

    from curvao import store
    from curvao.system import make_system_dataset

    logging.basicConfig(filename=smk.log[0], level=logging.INFO, format="%(asctime)s %(message)s")
    logging.captureWarnings(True)

    ds = make_system_dataset(smk.config)
    ds.attrs.update(store.provenance(smk.config, "system"))
    store.write_store(ds, smk.output[0])
    logging.getLogger("curvao").info("wrote %s", smk.output[0])
