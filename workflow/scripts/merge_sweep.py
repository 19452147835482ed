"""Snakemake script of rule ``sweep_merge``: combine the per-seeing part stores of a split
sweep into results/sweep.zarr (bit for bit the store of an unsplit run)."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    log = prepare(smk)  # threads pinned before NumPy is imported

    from curvao.pipeline.sweep import store as sweep_store

    sweep_store.merge_parts(list(smk.input), smk.output[0], rule_settings(smk))
    log.info("merged %d part stores into %s", len(smk.input), smk.output[0])
