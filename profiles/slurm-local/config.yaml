# Additions to profiles/slurm for the one-node cluster of tools/slurm-local.sh; give both
# profiles, this one last (its keys replace those of the first):
#
#   sudo tools/slurm-local.sh start
#   snakemake --profile profiles/slurm --profile profiles/slurm-local --configfile config/test.yaml
#
# That cluster has no accounting database, so `sacct` does not answer: job states come
# from `squeue`, which shows a finished job for the cluster's MinJobAge (300 s; the
# executor falls back to sacct when MinJobAge is under 3 x the first status check delay).

slurm-status-command: squeue
slurm-init-seconds-before-status-checks: 1  # [s] first status query after a submission
                                            #   (then 10 s later each round, up to 180 s)
max-threads: 2                              # the node's CPUs: a job asking more is refused
latency-wait: 5                             # [s] one machine: outputs appear at once
