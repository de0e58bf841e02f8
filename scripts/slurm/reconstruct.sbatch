#!/usr/bin/env bash
# One shard of a reconstruction: an array task over the scene's views, writing its views' depth
# maps into a shared depth folder without fusing.
#
#   sbatch --array=0-3 scripts/slurm/reconstruct.sbatch SCENE DEPTH_DIR [reconstruct options...]
#
# Then fuse.sbatch (with --dependency=afterok:<this job>) fuses the folder into one cloud;
# submit-reconstruct.sh submits both.
#SBATCH --job-name=retrofit-reconstruct
#SBATCH --output=retrofit-reconstruct-%A_%a.out
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: sbatch --array=0-(N-1) $0 SCENE DEPTH_DIR [reconstruct options...]" >&2
  exit 1
fi
scene=$1 depth=$2
shift 2
exec "${RETROFIT:-retrofit}" reconstruct "$scene" --depth-dir "$depth" --shard auto --no-fuse "$@"
