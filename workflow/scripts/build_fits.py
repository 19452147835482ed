"""Snakemake script of rule ``fits``: optimum, constant-defocus curves and k2 (Eq. 4)."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.workflow.rulescript import prepare, rule_settings

    log = prepare(smk)  # threads pinned before NumPy is imported

    from curvao import store
    from curvao.pipeline.defocus_law import make_fits_dataset

    settings = rule_settings(smk)
    sweep = store.open_store(smk.input.sweep).load()
    longexposure = store.open_store(smk.input.longexposure).load()
    ds = make_fits_dataset(
        sweep,
        longexposure,
        settings,
        sweep_path=smk.input.sweep,
        longexposure_path=smk.input.longexposure,
    )
    ds.attrs.update(store.provenance(settings, "fits"))
    store.write_store(ds, smk.output[0])
    log.info(
        "k2 = %.4f +- %.4f from %d points; wrote %s",
        ds.attrs["k2"],
        ds.attrs["k2_uncertainty"],
        ds.attrs["fit_points"],
        smk.output[0],
    )
