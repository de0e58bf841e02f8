#!/usr/bin/env bash
# Submit a sharded reconstruction to Slurm: an array job of N shards over the views and the fuse
# job that waits for it.
#
#   scripts/slurm/submit-reconstruct.sh SCENE DEPTH_DIR CLOUD.ply N [reconstruct options...]
#
# Prints "ARRAY_ID FUSE_ID". Extra sbatch options go in
# SBATCH_OPTS (word-split), e.g. SBATCH_OPTS="--partition=gpu --time=2:00:00".
set -euo pipefail
if [ $# -lt 4 ]; then
  echo "usage: $0 SCENE DEPTH_DIR CLOUD.ply N [reconstruct options...]" >&2
  exit 1
fi
scene=$1 depth=$2 cloud=$3 n=$4
shift 4
case $n in
  '' | *[!0-9]* | 0) echo "error: the shard count N must be a positive integer, not '$n'" >&2; exit 1 ;;
esac
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
mkdir -p "$depth"
# shellcheck disable=SC2086
array=$(sbatch --parsable ${SBATCH_OPTS:-} --array=0-$((n - 1)) \
  --output="$depth/slurm-reconstruct-%A_%a.out" "$here/reconstruct.sbatch" "$scene" "$depth" "$@")
array=${array%%;*}
# shellcheck disable=SC2086
fuse=$(sbatch --parsable ${SBATCH_OPTS:-} --dependency=afterok:"$array" \
  --output="$depth/slurm-fuse-%j.out" "$here/fuse.sbatch" "$scene" "$depth" "$cloud")
fuse=${fuse%%;*}
echo "$array $fuse"
