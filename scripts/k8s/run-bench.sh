#!/usr/bin/env bash
# Run the benchmark on Kubernetes: the Indexed Job, then (when it is complete) the merge Job.
#
#   scripts/k8s/run-bench.sh [TIMEOUT]     # TIMEOUT for kubectl wait, default 24h
#
# Expects the PersistentVolumeClaim of pvc.yaml with /data/MANIFEST.toml and the scenes on it.
# Kubernetes has no dependency between Jobs: the script waits for the first to complete.
set -euo pipefail
# shellcheck source=jobs.sh
. "$(dirname "${BASH_SOURCE[0]}")/jobs.sh"
run_jobs "${1:-24h}" bench-job.yaml retrofit-bench bench-merge-job.yaml retrofit-bench-merge
kubectl logs job/retrofit-bench-merge
