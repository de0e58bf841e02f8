# Sourced by run-bench.sh and run-reconstruct.sh. Kubernetes has no dependency between Jobs, so
# the scripts apply one Job, wait for it to complete, then apply the next.
#
#   run_jobs TIMEOUT MANIFEST JOB [MANIFEST JOB]…   # MANIFEST in scripts/k8s; TIMEOUT for kubectl wait
run_jobs() {
  local dir timeout=$1
  dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
  shift
  while (($# >= 2)); do
    kubectl apply -f "$dir/$1"
    kubectl wait --for=condition=complete "job/$2" --timeout="$timeout"
    shift 2
  done
}
