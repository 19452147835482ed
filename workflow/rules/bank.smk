# Stage 2: the command-matrix bank, one interaction/command matrix per defocus distance.


wildcard_constraints:
    defocus=r"\d+\.\d+",


rule bank_entry:
    input:
        system="results/system.zarr",
        # orders the jobs: the FFTs are planned alone before the bank needs them. A plain
        # input, not ancient(): with ancient(), Snakemake 9 skips every job after a rerun
        # fft_plans job (e.g. --rerun-incomplete after an interrupted fft_plans) even
        # where its output is missing. Rerunning fft_plans therefore rebuilds the bank.
        plans="results/fft_plans.json",
    output:
        update(directory("results/bank/defocus_{defocus}.zarr")),
    benchmark:
        "logs/benchmarks/bank/defocus_{defocus}.tsv"
    params:
        config_hash=HASH["calibration"],
    log:
        "logs/bank/defocus_{defocus}.log",
    threads: 1
    script:
        "../scripts/build_bank_entry.py"


rule bank:
    input:
        expand("results/bank/defocus_{defocus}.zarr", defocus=DEFOCUS_LABELS),
    output:
        update(directory("results/bank.zarr")),
    benchmark:
        "logs/benchmarks/bank.tsv"
    params:
        config_hash=HASH["bank"],
    log:
        "logs/bank.log",
    threads: 1
    script:
        "../scripts/gather_bank.py"
