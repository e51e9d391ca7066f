#!/usr/bin/env bash
# Merges every shard's partial document into noise.json (run after the array: afterok).
#SBATCH --job-name=servoscope-merge
#SBATCH --cpus-per-task=1
#SBATCH --time=00:10:00
#SBATCH --output=merge.log
set -euo pipefail
servoscope experiment merge parts/noise-*.json --json noise.json
