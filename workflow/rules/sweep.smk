# Stage 3: the Sec. 3 sweep, one closed loop per (realisation, seeing, defocus, gain), as
# dask tasks. Progress is kept in results/work/ (not a Snakemake output, so it survives an
# interrupted run); rerunning resumes from it. Finished stores are copied atomically.
#
# sweep.split: none   rule sweep: one job runs every task (on a LocalCluster with the job's
#                     threads, or on the dask cluster of sweep.scheduler_address).
# sweep.split: seeing rule sweep_part: one job per realisation and seeing value (wildcards
#                     `realization`, and `seeing`, the zero-padded index into the seeing
#                     axis) writes results/sweep/realization_<r>/seeing_<i>.zarr; a part of
#                     realisation r > 0 starts from realisation 0's part of the same seeing
#                     (its defocus window). Rule sweep_merge combines them into
#                     results/sweep.zarr, bit for bit the store of the unsplit run. For batch
#                     clusters (profiles/slurm), where each job is one allocation, and for
#                     runs longer than a sitting: each finished part is kept on its own.

if SETTINGS.sweep.split == "seeing":

    rule sweep_part:
        input:
            system="results/system.zarr",
            bank="results/bank.zarr",
            reference=sweep_reference,
        output:
            update(directory("results/sweep/realization_{realization}/seeing_{seeing}.zarr")),
        benchmark:
            "logs/benchmarks/sweep/realization_{realization}/seeing_{seeing}.tsv"
        params:
            config_hash=sweep_part_hash,
            work="results/work/sweep/realization_{realization}/seeing_{seeing}.zarr",
            seeing_index=lambda wildcards: int(wildcards.seeing),
            realization=lambda wildcards: int(wildcards.realization),
        wildcard_constraints:
            seeing="|".join(SWEEP_PARTS),
            realization="|".join(SWEEP_REALIZATIONS),
        log:
            "logs/sweep/realization_{realization}/seeing_{seeing}.log",
        threads: lambda wildcards: workflow.cores
        script:
            "../scripts/run_sweep.py"

    rule sweep_merge:
        input:
            expand(
                "results/sweep/realization_{realization}/seeing_{seeing}.zarr",
                realization=SWEEP_REALIZATIONS,
                seeing=SWEEP_PARTS,
            ),
        output:
            update(directory("results/sweep.zarr")),
        benchmark:
            "logs/benchmarks/sweep.tsv"
        params:
            config_hash=store_hash(SETTINGS),
        log:
            "logs/sweep.log",
        threads: 1
        script:
            "../scripts/merge_sweep.py"

else:

    rule sweep:
        input:
            system="results/system.zarr",
            bank="results/bank.zarr",
        output:
            update(directory("results/sweep.zarr")),
        benchmark:
            "logs/benchmarks/sweep.tsv"
        params:
            config_hash=store_hash(SETTINGS),
            work="results/work/sweep.zarr",
            seeing_index=None,
            realization=None,
        log:
            "logs/sweep.log",
        threads: lambda wildcards: workflow.cores
        script:
            "../scripts/run_sweep.py"
