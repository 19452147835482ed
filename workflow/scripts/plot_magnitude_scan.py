"""Snakemake script of rule ``magnitude_scan_figure``: the scan's figure from its store."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare

    log = prepare(smk)

    import matplotlib

    matplotlib.use("Agg")

    from curvao import store
    from curvao.plots.adaptive_figures import description, plot_magnitude_scan
    from curvao.plots.sweep_figures import save_figure

    ds = store.open_store(smk.input.scan)
    text = description(ds, "magnitude_scan.zarr")
    save_figure(
        plot_magnitude_scan(ds),
        smk.output.png,
        smk.output.pdf,
        metadata={"Title": "curvao: magnitude scan of the Fig. 6 scenario", "Description": text},
    )
    log.info("wrote %s and %s (%s)", smk.output.png, smk.output.pdf, text)
