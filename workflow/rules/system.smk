# Stage 1: the optical system (pupil, sub-apertures, bimorph influence functions, phase screen).


rule system:
    output:
        update(directory("results/system.zarr")),
    benchmark:
        "logs/benchmarks/system.tsv"
    params:
        config_hash=HASH["system"],
    log:
        "logs/system.log",
    threads: 1
    script:
        "../scripts/build_system.py"
