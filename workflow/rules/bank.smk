# Stage 2: the command-matrix bank, one interaction/command matrix per defocus distance.


wildcard_constraints:
    defocus=r"\d+\.\d+",


rule bank_entry:
    input:
        system="results/system.zarr",
        # only its existence orders the jobs: new plans change no matrix
        plans=ancient("results/fft_plans.json"),
    output:
        directory("results/bank/defocus_{defocus}.zarr"),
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
        directory("results/bank.zarr"),
    benchmark:
        "logs/benchmarks/bank.tsv"
    params:
        config_hash=HASH["bank"],
    log:
        "logs/bank.log",
    threads: 1
    script:
        "../scripts/gather_bank.py"
