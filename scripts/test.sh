#!/usr/bin/env bash
# The one test command: sets up everything a fresh machine needs, then runs every test.
#
#   bash scripts/test.sh            # venv + ONNX Runtime and rerun-sdk wheels + chromium + cargo test --workspace,
#                                   # then the scheduler scripts (k8s check, Slurm end-to-end)
#   bash scripts/test.sh -- <args>  # extra arguments go to `cargo test`
#
# ONNX Runtime is not a Rust dependency: it comes from the PyPI wheel onnxruntime==1.31.1,
# installed into a repo-local virtual environment (.venv/), and is loaded at run time by the
# retrofit-onnx crate (ort's load-dynamic feature). The ONNX tests fail, not skip, without it.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

ORT_VERSION=1.31.1
RERUN_VERSION=0.36.3
PYTHON=${PYTHON:-python3}

if [ ! -x .venv/bin/python ]; then
  echo "==> creating .venv"
  "$PYTHON" -m venv .venv
fi
if ! .venv/bin/python -c "import onnxruntime, sys; sys.exit(onnxruntime.__version__ != '$ORT_VERSION')" 2>/dev/null; then
  echo "==> installing onnxruntime==$ORT_VERSION into .venv"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check "onnxruntime==$ORT_VERSION" numpy
fi
# PyYAML checks the Kubernetes manifests (scripts/k8s/check.py)
if ! .venv/bin/python -c "import yaml" 2>/dev/null; then
  echo "==> installing pyyaml into .venv"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check pyyaml
fi
lib=$(ls .venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so."$ORT_VERSION" 2>/dev/null | head -n 1)
if [ -z "$lib" ]; then
  echo "error: libonnxruntime.so.$ORT_VERSION not found in .venv after installing onnxruntime==$ORT_VERSION" >&2
  exit 1
fi
export ORT_DYLIB_PATH="$PWD/$lib"
echo "==> ONNX Runtime: $ORT_DYLIB_PATH"

# The Rerun CLI of the rerun-sdk wheel reads the recordings in the tests (`rerun rrd verify` /
# `rrd print`, tests/tests/viz_rrd.rs, which fail without it); its version matches the re_sdk
# crate (Cargo.toml). The tests switch its usage data off in a scratch configuration.
if ! .venv/bin/python -c "import rerun, sys; sys.exit(rerun.__version__ != '$RERUN_VERSION')" 2>/dev/null; then
  echo "==> installing rerun-sdk==$RERUN_VERSION into .venv"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check "rerun-sdk==$RERUN_VERSION"
fi
if [ ! -x .venv/bin/rerun ]; then
  echo "error: .venv/bin/rerun not found after installing rerun-sdk==$RERUN_VERSION" >&2
  exit 1
fi

# Headless Chromium renders the HTML report in the tests (Debian's package; CI runs as root).
if [ ! -x /usr/bin/chromium ]; then
  echo "==> installing chromium"
  if [ "$(id -u)" = 0 ]; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium \
      || { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium; }
  else
    echo "error: /usr/bin/chromium is missing and this is not root: install Debian's chromium package" >&2
    exit 1
  fi
fi

if [ ! -d ../shared ]; then
  echo "warning: ../shared (reference data) is missing next to the repository: tests that need it will fail" >&2
fi

args=()
if [ "${1:-}" = "--" ]; then shift; args=("$@"); fi
# `rerun` is not a default feature of the CLI (it doubles a clean build); the tests build it
echo "==> cargo test --workspace --features retrofit-tests/rerun"
cargo test --workspace --locked --no-fail-fast --features retrofit-tests/rerun "${args[@]}"

echo "==> scheduler scripts: shell syntax, Kubernetes manifests"
for f in scripts/slurm/*.sh scripts/slurm/*.sbatch scripts/k8s/*.sh; do
  bash -n "$f"
done
.venv/bin/python scripts/k8s/check.py
# a one-node Slurm cluster runs a sharded benchmark (installs slurm-wlm and munge if missing)
# with the CLI binary that `cargo test` has just built for the tests package's integration tests
# (a separate `cargo build -p retrofit-tests` resolves other features and rebuilds ~10 minutes of
# dependencies)
echo "==> Slurm end-to-end (scripts/slurm/e2e.sh)"
e2e_bin="${CARGO_TARGET_DIR:-target}/debug/retrofit-e2e"
if [ ! -x "$e2e_bin" ]; then
  echo "error: $e2e_bin was not built by cargo test (the retrofit-tests package's binary)" >&2
  exit 1
fi
RETROFIT="$e2e_bin" bash scripts/slurm/e2e.sh
