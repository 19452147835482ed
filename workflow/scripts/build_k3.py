"""Snakemake script of rule ``k3``: loops at the Sec. 3 optimum, k3 of Eq. 5, k3.zarr."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    # one BLAS thread per loop (dask workers inherit the environment)
    prepare(smk, threads=1, echo=True)

    import logging
    import time

    from curvao import store
    from curvao.pipeline.adaptive.tasks import run_k3_stage

    log = logging.getLogger("curvao.pipeline.adaptive.loops")

    settings = rule_settings(smk)
    start = time.perf_counter()
    ds = run_k3_stage(
        smk.input.system, smk.input.bank, smk.input.fits, settings, n_workers=smk.threads
    )
    ds.attrs.update(store.provenance(settings, "k3"))
    store.write_store(ds, smk.output[0])
    log.info(
        "k3 = %.4f +- %.4f from %d points (all %d realisations), sd over realisations %.4f; "
        "wrote %s in %.1f s",
        ds.attrs["k3"],
        ds.attrs["k3_uncertainty"],
        ds.attrs["fit_points"],
        ds.attrs["realizations"],
        ds.attrs["k3_spread"],
        smk.output[0],
        time.perf_counter() - start,
    )
