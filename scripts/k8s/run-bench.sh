#!/usr/bin/env bash
# Run the benchmark on Kubernetes: the Indexed Job, then (when it is complete) the merge Job.
#
#   scripts/k8s/run-bench.sh [TIMEOUT]     # TIMEOUT for kubectl wait, default 24h
#
# Expects the PersistentVolumeClaim of pvc.yaml with /data/MANIFEST.toml and the scenes on it.
# Kubernetes has no dependency between Jobs: the script waits for the first to complete.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
timeout=${1:-24h}
kubectl apply -f "$here/bench-job.yaml"
kubectl wait --for=condition=complete job/retrofit-bench --timeout="$timeout"
kubectl apply -f "$here/bench-merge-job.yaml"
kubectl wait --for=condition=complete job/retrofit-bench-merge --timeout="$timeout"
kubectl logs job/retrofit-bench-merge
