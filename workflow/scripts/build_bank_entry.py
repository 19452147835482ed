"""Snakemake script of rule ``bank_entry``: interaction and command matrix for one defocus."""

import os

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(smk.threads)  # before NumPy is imported

    import logging

    from curvao import store
    from curvao.bank import make_bank_entry
    from curvao.config import parse_defocus_label

    logging.basicConfig(filename=smk.log[0], level=logging.INFO, format="%(asctime)s %(message)s")
    logging.captureWarnings(True)

    defocus_m = parse_defocus_label(smk.wildcards.defocus)
    system = store.open_store(smk.input.system).load()
    ds = make_bank_entry(system, smk.config, defocus_m)
    ds.attrs.update(store.provenance(smk.config, "calibration"))
    store.write_store(ds, smk.output[0])
    logging.getLogger("curvao").info("defocus %.3f m: wrote %s", defocus_m, smk.output[0])
