#!/usr/bin/env bash
# Run a sharded reconstruction on Kubernetes: the Indexed Job, then the fuse Job.
#
#   scripts/k8s/run-reconstruct.sh [TIMEOUT]     # TIMEOUT for kubectl wait, default 24h
set -euo pipefail
# shellcheck source=jobs.sh
. "$(dirname "${BASH_SOURCE[0]}")/jobs.sh"
run_jobs "${1:-24h}" reconstruct-job.yaml retrofit-reconstruct fuse-job.yaml retrofit-fuse
