# Snakemake profile for a SLURM cluster:
#
#   pip install -e ".[slurm]"                         # once: snakemake-executor-plugin-slurm
#   snakemake --profile profiles/slurm                # every rule a SLURM job
#   snakemake --profile profiles/slurm --config sweep='{split: seeing}' ...  # see below
#
# Job states come from sacct; on a cluster without an accounting database add
# --slurm-status-command squeue. Without a cluster: tools/slurm-local.sh start, then add
# --profile profiles/slurm-local (docs/slurm.md).
#
# Every key is a snakemake command-line option (`jobs: 50` = `--jobs 50`). The working
# directory (results/, logs/, .snakemake/) must be on a file system that the login node
# and the compute nodes share; the jobs run curvao from the same environment, so install
# it (pip install -e .) where the nodes see it.
#
# Resources: mem_mb [MB] and runtime [min] per job; threads set the job's CPUs
# (--cpus-per-task) and, for the sweep, the number of dask workers it starts. The numbers
# are for the paper's configuration (config/config.yaml), from measurements on a 2-core
# machine (peak memory of a single process: system 0.41 GB, bank entry 0.29 GB at
# l = 0.1 m, a sweep worker 0.23 GB at l = 0.1 m, long exposure 0.30 GB; wall times
# 4 s, 6 s, 15 s for a sweep task of two 300-iteration loops at l = 0.1 m, 34 s) with a
# wide margin. Raise them for bigger systems (more pixels, a larger Fresnel grid).
#
# Sweep, unsplit (sweep.split: none, the default): one job `sweep` with 16 CPUs, about
# 22 core-hours of loops for the full grid, so about 1.5 h.
# Sweep, split (sweep.split: seeing): 22 jobs `sweep_part` per realisation (one per seeing
# value; realisation 0 about 1 core-hour each, the others less: a defocus window; the
# longest task ~12 min: the 10 loops at l = 0.1 m) and a short
# `sweep_merge`. An interrupted or timed-out sweep job resumes from results/work/ when it
# is run again (retries below, or a second snakemake call).
# Rules not listed (the Sec. 4 stage: k3, adaptive, fig3-fig6) get default-resources;
# k3 and adaptive start dask workers, one per thread, capped at max-threads. Their full-size
# run times have not been measured (the quick config runs them in ~6 min on 2 cores).

executor: slurm
jobs: 50                       # SLURM jobs queued or running at a time
cores: 256                     # CPUs in use at once over all jobs; also workflow.cores, the
                               #   threads of rules that ask for "all cores" (set below for
                               #   the sweep; the Sec. 4 rules k3 and adaptive take it, capped:)
max-threads: 16                # no job asks for more CPUs than this
latency-wait: 60               # [s] wait for outputs to appear on the shared file system
retries: 1                     # rerun a failed job once (a sweep job resumes where it stopped)
rerun-incomplete: true
printshellcmds: true

default-resources:              # rules not listed under set-resources
  mem_mb: "max(2000, 500 * threads)"  # rules with dask workers: ~0.3 GB per worker, with margin
  runtime: 60
  # slurm_account: "my_account"      # uncomment and set for your site
  # slurm_partition: "standard"

set-threads:
  system: 1
  bank_entry: 1
  bank: 1
  sweep: 16
  sweep_part: 8
  sweep_merge: 1
  longexposure: 1
  fits: 1
  fig2: 1

set-resources:
  system:
    mem_mb: 2000
    runtime: 15
  bank_entry:                  # one job per defocus distance (30 for the paper)
    mem_mb: 2000
    runtime: 15
  bank:
    mem_mb: 2000
    runtime: 10
  sweep:                       # 16 dask workers (+ client and scheduler) of ~0.3 GB each
    mem_mb: 8000
    runtime: 240
  sweep_part:                # 8 dask workers
    mem_mb: 4000
    runtime: 60
  sweep_merge:
    mem_mb: 2000
    runtime: 10
  longexposure:
    mem_mb: 2000
    runtime: 20
  fits:
    mem_mb: 2000
    runtime: 10
  fig2:
    mem_mb: 2000
    runtime: 10
