#!/usr/bin/env bash
# Run a sharded reconstruction on Kubernetes: the Indexed Job, then the fuse Job.
#
#   scripts/k8s/run-reconstruct.sh [TIMEOUT]     # TIMEOUT for kubectl wait, default 24h
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
timeout=${1:-24h}
kubectl apply -f "$here/reconstruct-job.yaml"
kubectl wait --for=condition=complete job/retrofit-reconstruct --timeout="$timeout"
kubectl apply -f "$here/fuse-job.yaml"
kubectl wait --for=condition=complete job/retrofit-fuse --timeout="$timeout"
