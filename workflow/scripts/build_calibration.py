"""Snakemake script of rule ``calibration``: k2, k3 and the defocus law of the instrument."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    log = prepare(smk)  # threads pinned before NumPy is imported

    from pathlib import Path

    from curvao import store
    from curvao.pipeline.instrument.summary import (
        l0_table_csv,
        make_calibration_dataset,
        summary_markdown,
    )

    settings = rule_settings(smk)
    ds = make_calibration_dataset(
        store.open_store(smk.input.sweep).load(),
        store.open_store(smk.input.fits).load(),
        store.open_store(smk.input.k3).load(),
        settings,
    )
    ds.attrs.update(store.provenance(settings, "instrument_calibration"))
    store.write_store(ds, smk.output.store)
    for path, text in (
        (smk.output.table, l0_table_csv(ds)),
        (smk.output.summary, summary_markdown(ds)),
    ):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text, encoding="utf-8")
    log.info(
        "k2 = %.4f +- %.4f, k3 = %.4f +- %.4f; wrote %s, %s, %s",
        float(ds["k2"]),
        float(ds["k2_uncertainty"]),
        float(ds["k3"]),
        float(ds["k3_uncertainty"]),
        smk.output.store,
        smk.output.table,
        smk.output.summary,
    )
