#!/usr/bin/env bash
# Submit a benchmark to Slurm: an array job of N shards and the merge job that waits for it.
#
#   scripts/slurm/submit-bench.sh MANIFEST.toml OUT_DIR N
#
# Extra sbatch options for both jobs go in SBATCH_OPTS (word-split), e.g.
# SBATCH_OPTS="--partition=cpu --time=4:00:00". Prints the two job ids, "ARRAY_ID MERGE_ID".
# The merge runs only if every shard succeeded (afterok); the jobs' output goes to OUT_DIR.
set -euo pipefail
if [ $# -ne 3 ]; then
  echo "usage: $0 MANIFEST.toml OUT_DIR N" >&2
  exit 1
fi
manifest=$1 out=$2 n=$3
case $n in
  '' | *[!0-9]* | 0) echo "error: the shard count N must be a positive integer, not '$n'" >&2; exit 1 ;;
esac
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
mkdir -p "$out"
# shellcheck disable=SC2086
array=$(sbatch --parsable ${SBATCH_OPTS:-} --array=0-$((n - 1)) \
  --output="$out/slurm-bench-%A_%a.out" "$here/bench.sbatch" "$manifest" "$out")
array=${array%%;*}
# shellcheck disable=SC2086
merge=$(sbatch --parsable ${SBATCH_OPTS:-} --dependency=afterok:"$array" \
  --output="$out/slurm-merge-%j.out" "$here/bench-merge.sbatch" "$out")
merge=${merge%%;*}
echo "$array $merge"
