"""Snakemake script of rule ``section4_figure`` (``fig3`` .. ``fig6``): the paper's Sec. 4 figures
from adaptive.zarr."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare

    log = prepare(smk)

    import matplotlib

    matplotlib.use("Agg")

    from curvao import store
    from curvao.plots.adaptive_figures import description, plot_fig3, plot_scenario_figure
    from curvao.plots.sweep_figures import save_figure

    number = int(smk.wildcards.number)
    ds = store.open_store(smk.input.adaptive)
    fig = plot_fig3(ds) if number == 3 else plot_scenario_figure(ds, number)
    text = description(ds)
    save_figure(
        fig,
        smk.output.png,
        smk.output.pdf,
        metadata={"Title": f"curvao: paper Fig. {number}", "Description": text},
    )
    log.info("wrote %s and %s (%s)", smk.output.png, smk.output.pdf, text)
