#!/usr/bin/env bash
# The leaderboard of a benchmark folder, after its array job (see bench.sbatch):
#
#   sbatch --dependency=afterok:<array job id> scripts/slurm/bench-merge.sbatch OUT_DIR
#
# Writes OUT_DIR/leaderboard.md, .csv and .json and prints the table into the job's output.
#SBATCH --job-name=retrofit-bench-merge
#SBATCH --output=retrofit-bench-merge-%j.out
#SBATCH --cpus-per-task=1
set -euo pipefail
if [ $# -ne 1 ]; then
  echo "usage: sbatch --dependency=afterok:JOB $0 OUT_DIR" >&2
  exit 1
fi
exec "${RETROFIT:-retrofit}" bench merge "$1"
