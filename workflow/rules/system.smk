# Stage 1: the optical system (pupil, sub-apertures, bimorph influence functions, phase screen).


rule system:
    input:
        # a screen file is read by its content (its digest is in the stage hash, HASH)
        screen=[SETTINGS.atmosphere.screen_file] if SETTINGS.atmosphere.screen_file else [],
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
