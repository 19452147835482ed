"""Snakemake script of rule ``fits``: optimum, constant-defocus curves and k2 (Eq. 4)."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    log = prepare(smk)  # threads pinned before NumPy is imported

    from curvao import store
    from curvao.pipeline.sweep.fits import make_fits_dataset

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
    edge = ds["at_grid_edge"]
    if edge.values.any():
        where = [
            f'{float(edge["seeing"][i]):.3g}" (realisation {int(edge["realization"][r])}, '
            f"l0 = {float(ds['l0'][r, i]):.3g} m)"
            for r, i in zip(*edge.values.nonzero(), strict=True)
        ]
        log.warning(
            "the optimum defocus lies on the edge of the defocus values run at %s: bounds, "
            "not optima; %s. Widen sweep.defocus_m (and bank.defocus_m) to hold them",
            ", ".join(where),
            "fitted all the same (fewer than 2 other points)"
            if ds.attrs["edge_points_fitted"]
            else "left out of the k2 fit",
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
