"""Snakemake script of rule ``adaptive``: the Sec. 4 scenarios, adjusted and held."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.rulescript import prepare

    # one BLAS thread per loop (dask workers inherit the environment)
    prepare(smk, threads=1, echo=True)

    import logging
    import time

    from curvao import store
    from curvao.scenarios import run_adaptive_stage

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
    final = ds["strehl_final_mean"].to_pandas()
    spread = ds["strehl_final_spread"].to_pandas()
    log.info(
        "average Strehl over each run, mean over %d realisations:\n%s\nstandard deviation:\n%s",
        ds.sizes["realization"],
        final.to_string(),
        spread.to_string(),
    )
    log.info("wrote %s in %.1f s", smk.output[0], time.perf_counter() - start)
