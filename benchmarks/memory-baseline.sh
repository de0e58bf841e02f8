#!/usr/bin/env bash
# Memory baseline of issue 14: peak RSS of `retrofit reconstruct` (defaults) on synthetic scenes
# of the same size with more and more views. Today's pipeline keeps every view's images and maps
# until fusion, so the peak grows with the number of views; the bounded pipeline must stay flat.
#
#   bash benchmarks/memory-baseline.sh [VIEWS...]     # default: 10 20 40
#
# Scenes: `retrofit synth --preset thin --width 1024 --height 683 --views N --seed 7`, written
# to out/mem-baseline/scene-N; peak RSS from GNU time (`/usr/bin/time -v`, "Maximum resident set
# size"). Prints one line per run: views, wall s, user+sys s, peak RSS MiB, points.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p retrofit-cli
bin="${CARGO_TARGET_DIR:-target}/release/retrofit"
out=out/mem-baseline
mkdir -p "$out"
views=("$@")
[[ ${#views[@]} -gt 0 ]] || views=(10 20 40)
echo "uptime: $(uptime)"
printf '%6s %8s %8s %10s %10s\n' views wall_s cpu_s peak_MiB points
for n in "${views[@]}"; do
  scene="$out/scene-$n"
  [[ -f "$scene/dslr_calibration_undistorted/cameras.txt" ]] ||
    "$bin" -q synth --preset thin --width 1024 --height 683 --views "$n" --seed 7 --out "$scene"
  log="$out/time-$n.txt"
  /usr/bin/time -v "$bin" -q reconstruct "$scene" --out "$out/cloud-$n.ply" 2> "$log"
  rss_kb=$(awk -F: '/Maximum resident set size/ {gsub(/ /, "", $2); print $2}' "$log")
  wall=$(awk '/Elapsed \(wall clock\)/ {print $NF}' "$log")
  user=$(awk -F: '/User time/ {print $2}' "$log")
  sys=$(awk -F: '/System time/ {print $2}' "$log")
  points=$(head -c 4096 "$out/cloud-$n.ply" | awk '/^element vertex/ {print $3; exit}')
  printf '%6s %8s %8.1f %10.1f %10s\n' "$n" "$wall" "$(echo "$user + $sys" | bc)" \
    "$(echo "$rss_kb / 1024" | bc -l)" "$points"
done
echo "uptime: $(uptime)"
