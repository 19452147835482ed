# Stage 3: the Sec. 3 sweep, one closed loop per (seeing, defocus, gain), as dask tasks.
# Progress is kept in results/work/ (not a Snakemake output, so it survives an interrupted
# run); rerunning resumes from it. Finished stores are copied atomically.
#
# sweep.split: none   rule sweep: one job runs every task (on a LocalCluster with the job's
#                     threads, or on the dask cluster of sweep.scheduler_address).
# sweep.split: seeing rule sweep_seeing: one job per seeing value (wildcard `seeing`, the
#                     zero-padded index into the seeing axis) writes results/sweep/
#                     seeing_<i>.zarr; rule sweep_merge combines them into results/sweep.zarr,
#                     bit for bit the store of the unsplit run. For batch clusters
#                     (profiles/slurm), where each job is one allocation.

from curvao.sweep import part_labels

SWEEP_PARTS = part_labels(config)


if config["sweep"].get("split", "none") == "seeing":

    rule sweep_seeing:
        input:
            system="results/system.zarr",
            bank="results/bank.zarr",
        output:
            update(directory("results/sweep/seeing_{seeing}.zarr")),
        params:
            config_hash=HASH["sweep"],
            work="results/work/sweep/seeing_{seeing}.zarr",
            seeing_index=lambda wildcards: int(wildcards.seeing),
        wildcard_constraints:
            seeing="|".join(SWEEP_PARTS),
        log:
            "logs/sweep/seeing_{seeing}.log",
        threads: workflow.cores
        script:
            "../scripts/run_sweep.py"

    rule sweep_merge:
        input:
            expand("results/sweep/seeing_{seeing}.zarr", seeing=SWEEP_PARTS),
        output:
            update(directory("results/sweep.zarr")),
        params:
            config_hash=HASH["sweep"],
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
        params:
            config_hash=HASH["sweep"],
            work="results/work/sweep.zarr",
            seeing_index=None,
        log:
            "logs/sweep.log",
        threads: workflow.cores
        script:
            "../scripts/run_sweep.py"
