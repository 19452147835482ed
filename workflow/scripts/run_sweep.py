"""Snakemake script of rules ``sweep`` and ``sweep_seeing``: run or resume the Sec. 3 sweep
(the whole grid, or the part of one seeing value), then store it."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.rulescript import prepare

    # one BLAS thread per dask worker (LocalCluster workers inherit the environment)
    log = prepare(smk, threads=1, echo=True)

    from curvao import sweep

    index = smk.params.seeing_index
    sweep.run_sweep(
        smk.input.system,
        smk.input.bank,
        smk.config,
        smk.params.work,
        n_workers=smk.threads,
        seeing_indices=None if index is None else [int(index)],
    )
    sweep.finalize(smk.params.work, smk.output[0], smk.config)
    log.info("wrote %s", smk.output[0])
