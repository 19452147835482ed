# Stage: uncorrected long-exposure images before the loop and their theta50 (paper Eq. 4),
# one per seeing of the sweep, from the system's phase screen.


rule longexposure:
    input:
        system="results/system.zarr",
    output:
        update(directory("results/longexposure.zarr")),
    benchmark:
        "logs/benchmarks/longexposure.tsv"
    params:
        config_hash=HASH["longexposure"],
    log:
        "logs/longexposure.log",
    threads: 1
    script:
        "../scripts/build_longexposure.py"
