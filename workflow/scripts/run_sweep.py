"""Snakemake script of rules ``sweep`` and ``sweep_part``: run or resume the Sec. 3 sweep
(the whole of it, or the part of one realisation and seeing value), then store it."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare, rule_settings

    # one BLAS thread per dask worker (LocalCluster workers inherit the environment)
    log = prepare(smk, threads=1, echo=True)

    import numpy as np

    from curvao.pipeline.sweep import store as sweep_store
    from curvao.pipeline.sweep import tasks as sweep
    from curvao.pipeline.sweep.store import reference_from_part

    settings = rule_settings(smk)
    index = smk.params.seeing_index
    realization = smk.params.realization
    part = index is not None
    reference = None
    if part and int(realization) > 0:
        best = reference_from_part(smk.input.reference, settings, int(index))
        reference = np.array([best])
        log.info("realisation 0's best defocus at this seeing: index %d", best)
    sweep.run_sweep(
        smk.input.system,
        smk.input.bank,
        settings,
        smk.params.work,
        n_workers=smk.threads,
        seeing_indices=[int(index)] if part else None,
        realizations=[int(realization)] if part else None,
        reference=reference,
    )
    sweep_store.finalize(smk.params.work, smk.output[0], settings, reference=reference, part=part)
    log.info("wrote %s", smk.output[0])
