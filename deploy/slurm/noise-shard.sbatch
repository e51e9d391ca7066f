#!/usr/bin/env bash
# One shard of `servoscope experiment noise` per array task.
#   jid=$(sbatch --parsable --array=0-15 deploy/slurm/noise-shard.sbatch)
#   sbatch --dependency=afterok:$jid deploy/slurm/merge.sbatch
# CPUs per task: 1 by default. #SBATCH lines cannot read variables; give another count on
# the command line, which overrides the directive: sbatch --cpus-per-task=4 --array=0-15 ...
# A task asking for more CPUs than any node of the partition has never starts: it pends
# with the reason PartitionConfig (deploy/README.md).
# Study size: SEEDS (default 20) and SIGMAS (default 0,0.1,0.25,0.5,1,2) in the environment
# of sbatch, which passes it to the job: SEEDS=2 SIGMAS=0,0.5 sbatch --array=0-3 ...
#SBATCH --job-name=servoscope-noise
#SBATCH --cpus-per-task=1
#SBATCH --time=02:00:00
#SBATCH --output=noise-shard-%a.log
set -euo pipefail
mkdir -p parts
# Settings: every shard must use the same (the merge checks them).
servoscope experiment noise \
  --seeds "${SEEDS:-20}" --sigmas "${SIGMAS:-0,0.1,0.25,0.5,1,2}" \
  --shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}" \
  --threads "${SLURM_CPUS_PER_TASK:-1}" \
  --json "parts/noise-${SLURM_ARRAY_TASK_ID}.json" --quiet
