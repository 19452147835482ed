"""Snakemake script of rule ``fig2``: the paper's Figure 2 from the sweep and fits stores."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare

    log = prepare(smk)

    import matplotlib

    matplotlib.use("Agg")

    from curvao import store
    from curvao.plots.sweep_figures import plot_fig2, save_figure

    sweep = store.open_store(smk.input.sweep)
    fits = store.open_store(smk.input.fits)
    fig = plot_fig2(sweep, fits)
    description = "; ".join(
        f"{name}: curvao {ds.attrs['curvao_version']}, config_hash {ds.attrs['config_hash']}, "
        f"stage_hash {ds.attrs['stage_hash']}, seed {ds.attrs['seed']}, "
        f"created {ds.attrs['created_utc']}"
        for name, ds in (("sweep.zarr", sweep), ("fits.zarr", fits))
    )
    save_figure(
        fig,
        smk.output.png,
        smk.output.pdf,
        metadata={"Title": "curvao: paper Fig. 2", "Description": description},
    )
    log.info("wrote %s and %s (%s)", smk.output.png, smk.output.pdf, description)
