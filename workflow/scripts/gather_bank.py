"""Snakemake script of rule ``bank``: gather the per-defocus entries into one bank store."""

import os

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(smk.threads)  # before NumPy is imported

    import logging

    from curvao import store
    from curvao.bank import gather_bank

    logging.basicConfig(filename=smk.log[0], level=logging.INFO, format="%(asctime)s %(message)s")
    logging.captureWarnings(True)

    entries = [store.open_store(path) for path in smk.input]
    ds = gather_bank(entries)
    ds.attrs.update(store.provenance(smk.config, "bank"))
    store.write_store(ds, smk.output[0])
    logging.getLogger("curvao").info("gathered %d entries into %s", len(entries), smk.output[0])
