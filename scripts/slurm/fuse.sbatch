#!/usr/bin/env bash
# Fuse a depth folder into one cloud, after the array job of reconstruct.sbatch:
#
#   sbatch --dependency=afterok:<array job id> scripts/slurm/fuse.sbatch SCENE DEPTH_DIR CLOUD.ply
#
#SBATCH --job-name=retrofit-fuse
#SBATCH --output=retrofit-fuse-%j.out
set -euo pipefail
if [ $# -ne 3 ]; then
  echo "usage: sbatch --dependency=afterok:JOB $0 SCENE DEPTH_DIR CLOUD.ply" >&2
  exit 1
fi
exec "${RETROFIT:-retrofit}" fuse "$1" --depth-dir "$2" --out "$3"
