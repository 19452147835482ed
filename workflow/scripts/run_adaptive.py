"""Snakemake script of rules ``adaptive`` (the Sec. 4 scenarios, adjusted and held) and
``magnitude_scan`` (one scenario over star magnitudes and zero-point readings)."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    # one BLAS thread per loop (dask workers inherit the environment)
    prepare(smk, threads=1, echo=True)

    import logging
    import time

    from curvao import store
    from curvao.pipeline.adaptive.magnitude_scan import run_magnitude_scan_stage
    from curvao.pipeline.adaptive.tasks import run_adaptive_stage

    log = logging.getLogger("curvao.pipeline.adaptive.loops")

    settings = rule_settings(smk)
    start = time.perf_counter()
    scan = smk.rule == "magnitude_scan"
    stage = run_magnitude_scan_stage if scan else run_adaptive_stage
    ds = stage(
        smk.input.system,
        smk.input.bank,
        smk.input.fits,
        smk.input.k3,
        settings,
        n_workers=smk.threads,
    )
    ds.attrs.update(store.provenance(settings, "magnitude_scan" if scan else "adaptive"))
    store.write_store(ds, smk.output[0])
    name, what = (
        ("strehl_gained", "average Strehl gained by adjusting (adjusted - held)")
        if scan
        else ("strehl_final", "average Strehl over each run")
    )
    log.info(
        "%s, mean over %d realisations:\n%s\nstandard deviation:\n%s",
        what,
        ds.sizes["realization"],
        ds[f"{name}_mean"].to_pandas().to_string(),
        ds[f"{name}_spread"].to_pandas().to_string(),
    )
    log.info("wrote %s in %.1f s", smk.output[0], time.perf_counter() - start)
