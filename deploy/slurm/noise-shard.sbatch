#!/usr/bin/env bash
# One shard of `servoscope experiment noise` per array task.
#   jid=$(sbatch --parsable --array=0-15 deploy/slurm/noise-shard.sbatch)
#   sbatch --dependency=afterok:$jid deploy/slurm/merge.sbatch
#SBATCH --job-name=servoscope-noise
#SBATCH --cpus-per-task=4
#SBATCH --time=02:00:00
#SBATCH --output=noise-shard-%a.log
set -euo pipefail
mkdir -p parts
# Settings: every shard must use the same (the merge checks them).
servoscope experiment noise \
  --seeds 20 --sigmas 0,0.1,0.25,0.5,1,2 \
  --shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}" \
  --threads "${SLURM_CPUS_PER_TASK:-1}" \
  --json "parts/noise-${SLURM_ARRAY_TASK_ID}.json" --quiet
