# Stage 3: the Sec. 3 sweep, one closed loop per (seeing, defocus, gain), as dask tasks.
# Progress is kept in results/work/sweep.zarr (not a Snakemake output, so it survives an
# interrupted run); rerunning resumes from it. The finished store is copied atomically.


rule sweep:
    input:
        system="results/system.zarr",
        bank="results/bank.zarr",
    output:
        directory("results/sweep.zarr"),
    params:
        config_hash=HASH["sweep"],
        work="results/work/sweep.zarr",
    log:
        "logs/sweep.log",
    threads: workflow.cores
    script:
        "../scripts/run_sweep.py"
