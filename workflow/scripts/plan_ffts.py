"""Snakemake script of rule ``fft_plans``: plan the FFTs of every Fresnel grid, alone."""

if __name__ == "__main__":
    smk = snakemake  # noqa: F821 (injected by Snakemake)
    from curvao.snakemake.rulescript import prepare

    log = prepare(smk, threads=1)  # the transforms run on one thread, as in the loops

    import json
    import os

    import curvao
    from curvao.compute import fft

    records = fft.plan_grids(smk.params.grids)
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
    # written beside the output and renamed into place: a reader sees all of it or nothing
    tmp = f"{smk.output[0]}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        json.dump(doc, fh, indent=2)
        fh.write("\n")
    os.replace(tmp, smk.output[0])
