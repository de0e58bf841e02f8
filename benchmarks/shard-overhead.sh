#!/usr/bin/env bash
# Sharding overhead of issue 15: the CPU time (user + sys) of N shards (`reconstruct --shard I/N
# --no-fuse --depth-dir D`, one after the other) plus `retrofit fuse`, against one
# `retrofit reconstruct` process, on one synthetic scene; every sharded cloud is compared with
# the one-process cloud (cmp).
#
#   bash benchmarks/shard-overhead.sh [--width W --height H --views V] [-- RECONSTRUCT FLAGS...]
#   RETROFIT=path/to/retrofit bash benchmarks/shard-overhead.sh   # a given binary, no build
#
# Defaults: `retrofit synth --preset thin --width 1024 --height 683 --views 12 --seed 7`, written
# to out/shard-overhead/scene-WxH-V, and N = 1 2 3 4. CPU times from GNU time
# (`/usr/bin/time -f '%U %S'`). Prints one line per configuration: shards, CPU s, overhead
# against one process, and whether the cloud is identical.
set -euo pipefail
cd "$(dirname "$0")/.."
width=1024 height=683 views=12
while [[ $# -gt 0 ]]; do
  case "$1" in
    --width) width=$2; shift 2 ;;
    --height) height=$2; shift 2 ;;
    --views) views=$2; shift 2 ;;
    --) shift; break ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
flags=("$@")
# RETROFIT=path/to/retrofit measures that binary instead of building one
if [[ -n "${RETROFIT:-}" ]]; then
  bin=$RETROFIT
else
  cargo build --release -p retrofit-cli
  bin="${CARGO_TARGET_DIR:-target}/release/retrofit"
fi
out=out/shard-overhead
scene="$out/scene-${width}x${height}-$views"
mkdir -p "$out"
[[ -f "$scene/dslr_calibration_undistorted/cameras.txt" ]] ||
  "$bin" -q synth --preset thin --width "$width" --height "$height" --views "$views" --seed 7 \
    --out "$scene"

# CPU seconds (user + sys) of one command
cpu() {
  local t
  t=$(mktemp)
  /usr/bin/time -o "$t" -f '%U %S' "$@" > /dev/null
  awk '{printf "%.2f", $1 + $2}' "$t"
  rm -f "$t"
}

echo "uptime: $(uptime)"
echo "scene: $scene; flags: ${flags[*]:-(defaults)}"
one=$(cpu "$bin" -q reconstruct "$scene" --out "$out/one.ply" "${flags[@]}")
printf '%8s %10s %10s %10s  %s\n' shards cpu_s overhead fuse_cpu_s cloud
printf '%8s %10s %10s %10s  %s\n' "1 proc" "$one" "-" "-" "$(head -c 4096 "$out/one.ply" |
  awk '/^element vertex/ {print $3 " points"; exit}')"
for n in 1 2 3 4; do
  d="$out/depth-$n"
  rm -rf "$d" "$out/fused-$n.ply"
  total=0
  per=()
  for ((i = 0; i < n; i++)); do
    c=$(cpu "$bin" -q reconstruct "$scene" --depth-dir "$d" --shard "$i/$n" --no-fuse \
      "${flags[@]}")
    per+=("$c")
    total=$(echo "$total + $c" | bc)
  done
  f=$(cpu "$bin" -q fuse "$scene" --depth-dir "$d" --out "$out/fused-$n.ply")
  total=$(echo "$total + $f" | bc)
  same=$(cmp -s "$out/one.ply" "$out/fused-$n.ply" && echo identical || echo DIFFERENT)
  printf '%8s %10.2f %9.1f%% %10s  %s (shards: %s)\n' "$n" "$total" \
    "$(echo "100 * ($total - $one) / $one" | bc -l)" "$f" "$same" "${per[*]}"
done
echo "uptime: $(uptime)"
