# Stage: Sec. 3 fits: optimum (l0, g0) per seeing, constant-defocus curves, k2 of Eq. 4
# and the defocus it prescribes, from the sweep and the long-exposure theta50.


rule fits:
    input:
        sweep="results/sweep.zarr",
        longexposure="results/longexposure.zarr",
    output:
        update(directory("results/fits.zarr")),
    benchmark:
        "logs/benchmarks/fits.tsv"
    params:
        config_hash=HASH["fits"],
    log:
        "logs/fits.log",
    threads: 1
    script:
        "../scripts/build_fits.py"
