"""Snakemake script of rule ``fft_plans``: plan the FFTs of every Fresnel grid, alone."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.rulescript import prepare

    log = prepare(smk, threads=1)  # the transforms run on one thread, as in the loops

    import json

    import curvao
    from curvao import fft

    grids = sorted(set(smk.params.grids))
    records = fft.plan_grids(grids)
    for r in records:
        log.info(
            "%d px: planned in %.1f s, %.2f ms per iteration",
            r["grid"],
            r["planning_s"],
            r["transform_ms"],
        )
    doc = {
        "curvao_version": curvao.__version__,
        "fft_backend": fft.describe(),
        "grids": records,
    }
    with open(smk.output[0], "w") as fh:
        json.dump(doc, fh, indent=2)
        fh.write("\n")
