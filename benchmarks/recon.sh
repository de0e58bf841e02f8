#!/usr/bin/env bash
# Reconstruction benchmark of issue 4 (see benchmarks/RESULTS.md, "Reconstruction (issue 4)").
#
#   bash benchmarks/recon.sh            # synthetic thin-structure scene, 2048x1365, 5 views
#   bash benchmarks/recon.sh real       # fountain-P11 (3072x2048) and templeSparseRing
#
# Everything is written under out/bench-recon*/ (results.json, tables.md, *.png); the small PNGs
# and the tables are copied into benchmarks/ by hand after a run. Set CARGO_TARGET_DIR as usual.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p retrofit-bench-recon
bin="${CARGO_TARGET_DIR:-target}/release/retrofit-bench-recon"
echo "uptime: $(uptime)"
if [[ "${1:-synthetic}" == "real" ]]; then
  data="../shared/data"
  "$bin" --scene "$data/fountain-P11" --out out/bench-recon-fountain ${NO_DENSE:+--no-dense}
  "$bin" --scene "$data/templeSparseRing" --out out/bench-recon-temple ${NO_DENSE:+--no-dense}
else
  "$bin" --out out/bench-recon --width 2048 --height 1365 --views 5 --seed 7 \
    ${NO_DENSE:+--no-dense} ${F1_CURVES:+--f1-curves}
fi
echo "uptime: $(uptime)"
