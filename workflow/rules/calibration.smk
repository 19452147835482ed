# Stage: calibration of the configured instrument (curvao.pipeline.instrument.summary):
# k2 and k3 with their errors over realisations, the defocus law l0(seeing) as a store, a
# CSV table for a real-time controller and a one-page summary. Target:
#   snakemake -j2 calibration --configfile config/systems/macao.yaml


rule calibration:
    input:
        sweep="results/sweep.zarr",
        fits="results/fits.zarr",
        k3="results/k3.zarr",
    output:
        store=update(directory("results/calibration.zarr")),
        table="results/calibration/l0_table.csv",
        summary="results/calibration/summary.md",
    benchmark:
        "logs/benchmarks/calibration.tsv"
    params:
        config_hash=HASH["instrument_calibration"],
    log:
        "logs/calibration.log",
    threads: 1
    script:
        "../scripts/build_calibration.py"
