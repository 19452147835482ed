# Stage 1b: FFTW plans for every Fresnel grid of the bank, made in a job that runs alone.
#
# FFTW times candidate plans, so plans made beside another job can be slow ones, and they
# are kept for every later run (curvao.compute.fft). Threads = workflow.cores keeps Snakemake
# from starting any other job meanwhile; with the plans already kept this takes seconds.


rule fft_plans:
    input:
        system="results/system.zarr",
    output:
        update("results/fft_plans.json"),
    benchmark:
        "logs/benchmarks/fft_plans.tsv"
    params:
        grids=FRESNEL_GRIDS,
    log:
        "logs/fft_plans.log",
    threads: lambda wildcards: workflow.cores
    script:
        "../scripts/plan_ffts.py"
