#!/usr/bin/env bash
# One shard of a benchmark: an array task of `retrofit bench MANIFEST --out DIR --shard auto`.
#
#   sbatch --array=0-3 scripts/slurm/bench.sbatch MANIFEST.toml OUT_DIR
#
# Each task runs its share of the manifest's (scene, configuration) pairs, read from
# SLURM_ARRAY_TASK_ID and the array's size; OUT_DIR must be on a file system every node sees.
# Finished pairs are skipped, so a failed array can simply be submitted again. Then
# bench-merge.sbatch (with --dependency=afterok:<this job>) writes the leaderboard;
# submit-bench.sh submits both. RETROFIT names the binary (default: retrofit on PATH); sbatch
# passes the submitting shell's environment on.
#SBATCH --job-name=retrofit-bench
#SBATCH --output=retrofit-bench-%A_%a.out
#SBATCH --cpus-per-task=1
set -euo pipefail
if [ $# -ne 2 ]; then
  echo "usage: sbatch --array=0-(N-1) $0 MANIFEST.toml OUT_DIR" >&2
  exit 1
fi
exec "${RETROFIT:-retrofit}" bench "$1" --out "$2" --shard auto
