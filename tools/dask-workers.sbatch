#!/usr/bin/env bash
# Dask workers for curvao's sweep as one SLURM job: one single-threaded worker process per
# CPU of the job, connecting to a running dask scheduler through its scheduler file.
#
#   dask scheduler --scheduler-file ~/curvao-scheduler.json &       # e.g. on the login node
#   sbatch --cpus-per-task 16 tools/dask-workers.sbatch ~/curvao-scheduler.json
#   snakemake --profile profiles/slurm --config 'sweep={scheduler_address: "tcp://HOST:PORT"}'
#
# The job runs in the environment it was submitted from (sbatch exports it), so submit it
# with curvao's virtual environment active; the scheduler file and the working directory
# (results/system.zarr, results/bank.zarr) must be on a file system the nodes share.
# Arguments after the scheduler file go to `dask worker`, e.g. `--host ADDRESS` (the
# address the scheduler and the client reach the workers at) or the TLS options
# (`--tls-ca-file`, `--tls-cert`, `--tls-key`, with a tls:// scheduler). Dask's nanny
# (the default) starts each worker with one BLAS/OpenMP thread, which curvao's bit-identical
# results rely on. The workers exit when the scheduler has been gone for 60 s, or when
# the job is cancelled or reaches its time limit (the sweep then reruns their tasks on
# other workers, or in its next run).
#
#SBATCH --job-name=curvao-dask-workers
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --mem-per-cpu=1000
#SBATCH --time=240
set -euo pipefail

scheduler_file="${1:?usage: sbatch [options] tools/dask-workers.sbatch SCHEDULER_FILE [dask worker options]}"
shift
exec dask worker --scheduler-file "$scheduler_file" \
    --nworkers "${SLURM_CPUS_PER_TASK:-1}" --nthreads 1 \
    --memory-limit "$((${SLURM_MEM_PER_CPU:-1000} * 1000000))" \
    --no-dashboard --death-timeout 60 \
    --name "slurm-${SLURM_JOB_ID:-0}" "$@"
