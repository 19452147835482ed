"""Snakemake script of rule ``longexposure``: long-exposure images and theta50 per seeing."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    log = prepare(smk)  # threads pinned before NumPy is imported

    import time

    from curvao import store
    from curvao.pipeline.runner.tasks import eta_text
    from curvao.pipeline.sweep.longexposure import describe_cost, make_longexposure_dataset
    from curvao.store.schema import load_system

    start = time.perf_counter()
    settings = rule_settings(smk)
    system = load_system(smk.input.system, settings)
    log.info(describe_cost(settings, system.pupil))

    def progress(i: int, count: int, seeing: float) -> None:
        elapsed = time.perf_counter() - start
        log.info(
            "seeing %.3f arcsec done (%d/%d), elapsed %.0f s%s",
            seeing, i + 1, count, elapsed, eta_text(i + 1, count, elapsed),
        )  # fmt: skip

    ds = make_longexposure_dataset(system, settings, progress=progress)
    ds.attrs.update(store.provenance(settings, "longexposure"))
    store.write_store(ds, smk.output[0])
    log.info("wrote %s in %.1f s", smk.output[0], time.perf_counter() - start)
