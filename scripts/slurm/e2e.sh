#!/usr/bin/env bash
# End-to-end test on a real Slurm: a one-node cluster on localhost runs a sharded benchmark.
#
#   bash scripts/slurm/e2e.sh            # builds target/debug/retrofit first
#   RETROFIT=path/to/retrofit bash scripts/slurm/e2e.sh
#
# 1. installs slurm-wlm and munge from the distribution (apt) if they are missing (needs root);
# 2. starts munged, slurmctld and slurmd with a slurm.conf generated in a temporary folder:
#    munge's key and socket, Slurm's state, spool, logs and pid files there, free non-default
#    ports, no cgroups (proctrack/linuxproc, task/none);
# 3. writes three small synthetic scenes (320×213, 4 views) and a manifest of 3 scenes × 2
#    configurations, and submits the benchmark as a 3-task array job plus the merge job that
#    depends on it (scripts/slurm/submit-bench.sh);
# 4. runs the same manifest in one process, without Slurm;
# 5. checks that both leaderboards agree exactly on every deterministic column (all scores and
#    point counts: the CSV without its time and CPU columns), that the clouds are byte-identical
#    and that the pairs really ran on three shards;
# 6. submits a reconstruction of one of the scenes as a 3-task array job over its views plus
#    the fuse job that depends on it (scripts/slurm/submit-reconstruct.sh), and checks that the
#    cloud is byte-identical to a one-process `retrofit reconstruct` and that three runs wrote
#    the depth maps;
# 7. stops every daemon it started, by pid, also when a step fails, and prints
#    `slurm e2e: identical`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
repo=$PWD
timeout_s=${E2E_TIMEOUT:-300}

say() { echo "==> slurm e2e: $*" >&2; }
die() { echo "slurm e2e: FAILED: $*" >&2; exit 1; }

# --- 1. packages -----------------------------------------------------------------------------
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null \
  || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
  [ "$(id -u)" = 0 ] || die "slurm-wlm and munge are missing and this is not root: install them (apt-get install slurm-wlm munge)"
  command -v apt-get >/dev/null || die "slurm-wlm and munge are missing and there is no apt-get"
  say "installing slurm-wlm and munge"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y --no-install-recommends slurm-wlm munge >/dev/null \
    || { apt-get update >/dev/null && apt-get install -y --no-install-recommends slurm-wlm munge >/dev/null; } \
    || die "apt-get install slurm-wlm munge failed"
fi
[ "$(id -u)" = 0 ] || die "the one-node cluster runs its daemons as root (SlurmUser=root): run as root"

# --- the binary ------------------------------------------------------------------------------
if [ -z "${RETROFIT:-}" ]; then
  # the dev profile: what `cargo test` built is reused, and the scenes are tiny
  say "building target/debug/retrofit"
  cargo build --locked -q -p retrofit-cli --bin retrofit
  RETROFIT=$repo/target/debug/retrofit
fi
RETROFIT=$(cd "$(dirname "$RETROFIT")" && pwd)/$(basename "$RETROFIT")
[ -x "$RETROFIT" ] || die "$RETROFIT is not an executable"
export RETROFIT

# --- 2. daemons ------------------------------------------------------------------------------
tmp=$(mktemp -d "${TMPDIR:-/tmp}/retrofit-slurm-e2e.XXXXXX")
started_munged=""
cleanup() {
  local rc=$?
  set +e
  if [ -n "${SLURM_CONF:-}" ] && [ -f "$tmp/slurmctld.pid" ]; then
    scancel --quiet --user=root --partition=debug 2>/dev/null
  fi
  for f in "$tmp/slurmd.pid" "$tmp/slurmctld.pid"; do
    if [ -f "$f" ]; then
      pid=$(cat "$f")
      [ -n "$pid" ] && kill "$pid" 2>/dev/null
    fi
  done
  [ -n "$started_munged" ] && kill "$started_munged" 2>/dev/null
  # wait (bounded) until they are gone, then the temporary folder goes
  for _ in $(seq 50); do
    alive=0
    for f in "$tmp/slurmd.pid" "$tmp/slurmctld.pid"; do
      [ -f "$f" ] && kill -0 "$(cat "$f")" 2>/dev/null && alive=1
    done
    [ -n "$started_munged" ] && kill -0 "$started_munged" 2>/dev/null && alive=1
    [ $alive = 0 ] && break
    sleep 0.1
  done
  if [ $rc != 0 ]; then
    for log in "$tmp"/munge/munged.log "$tmp"/slurmctld.log "$tmp"/slurmd.log "$tmp"/sharded/slurm-*.out; do
      [ -f "$log" ] && { echo "--- $log (last lines)" >&2; tail -n 20 "$log" >&2; }
    done
  fi
  if [ -n "${E2E_KEEP:-}" ]; then echo "kept $tmp" >&2; else rm -rf "$tmp"; fi
  exit $rc
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# munge as ../shared/docs/slurm-local.md describes (a 1024-byte key, mode 0400, folders owned
# by munge, munged run as munge), but private to this run: its key, socket, pid, log and seed
# live in the temporary folder, so a munged already running, or another run of this script at
# the same time, is left alone.
say "starting munged"
chmod 0755 "$tmp"
mkdir -p "$tmp/munge" "$tmp/munge-run"
dd if=/dev/urandom of="$tmp/munge/munge.key" bs=1024 count=1 status=none
chown munge:munge "$tmp/munge" "$tmp/munge-run" "$tmp/munge/munge.key"
chmod 0700 "$tmp/munge"
chmod 0755 "$tmp/munge-run" # munged wants the socket's folder open to everyone
chmod 0400 "$tmp/munge/munge.key"
socket=$tmp/munge-run/munge.socket
runuser -u munge -- munged --socket="$socket" --key-file="$tmp/munge/munge.key" \
  --pid-file="$tmp/munge-run/munged.pid" --log-file="$tmp/munge/munged.log" \
  --seed-file="$tmp/munge/munged.seed" || die "munged did not start ($tmp/munge/munged.log)"
started_munged=$(cat "$tmp/munge-run/munged.pid")
munge -S "$socket" -n | unmunge -S "$socket" >/dev/null || die "munge -n | unmunge failed"

# two free TCP ports (the defaults 6817/6818 are left alone)
read -r ctld_port d_port < <(python3 -c '
import socket
socks = [socket.socket() for _ in range(2)]
for s in socks: s.bind(("", 0))
print(*[s.getsockname()[1] for s in socks])')
host=$(hostname -s)
mem_mib=$(awk '/MemTotal/ { printf "%d", $2 / 1024 - 1024 }' /proc/meminfo)
mkdir -p "$tmp/state" "$tmp/spool"
export SLURM_CONF=$tmp/slurm.conf
cat > "$SLURM_CONF" <<CONF
ClusterName=retrofit-e2e
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$socket
SlurmctldPort=$ctld_port
SlurmdPort=$d_port
StateSaveLocation=$tmp/state
SlurmdSpoolDir=$tmp/spool
SlurmctldPidFile=$tmp/slurmctld.pid
SlurmdPidFile=$tmp/slurmd.pid
SlurmctldLogFile=$tmp/slurmctld.log
SlurmdLogFile=$tmp/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
NodeName=$host CPUs=$(nproc) RealMemory=$mem_mib State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
say "starting slurmctld and slurmd (ports $ctld_port, $d_port; $tmp)"
slurmctld -f "$SLURM_CONF" || die "slurmctld did not start"
slurmd -f "$SLURM_CONF" || die "slurmd did not start"
for _ in $(seq 100); do
  state=$(sinfo -h -n "$host" -o %t 2>/dev/null || true)
  case $state in idle*) break ;; esac
  sleep 0.2
done
case ${state:-} in idle*) ;; *) die "the node is not idle after 20 s (sinfo: '${state:-}')" ;; esac

# --- 3. scenes, manifest, the sharded run ----------------------------------------------------
say "writing 3 synthetic scenes (320x213, 4 views)"
seed=1
for preset in thin boxes planes; do
  "$RETROFIT" -q synth --preset $preset --width 320 --height 213 --views 4 --seed $seed \
    --out "$tmp/scenes/$preset" >/dev/null
  seed=$((seed + 1))
done
cat > "$tmp/MANIFEST.toml" <<'TOML'
tolerances = [0.01, 0.02, 0.05, 0.1]

[[scene]]
path = "scenes/thin"

[[scene]]
path = "scenes/boxes"

[[scene]]
path = "scenes/planes"

[[config]]
name = "sparse-20"
mode = "sparse"
fraction = 0.2
backbone-resolution = 160

[[config]]
name = "coarse"
mode = "coarse"
backbone-resolution = 160
TOML

wait_for() { # job ids...: until none is pending or running, at most $timeout_s
  local t0=$SECONDS
  while [ -n "$(squeue -h -j "$(IFS=,; echo "$*")" -o %i 2>/dev/null)" ]; do
    [ $((SECONDS - t0)) -lt "$timeout_s" ] || die "jobs $* still queued or running after $timeout_s s"
    sleep 0.5
  done
}
job_state() { scontrol show job "$1" 2>/dev/null | tr ' ' '\n' | sed -n 's/^JobState=//p' | sort -u | tr '\n' ' '; }
submit_pair() { # SCRIPT ARGS...: SCRIPT's array job and its dependent job, submitted from $tmp;
  # waits for both and checks that both completed
  local script=$1 array dependent j s
  shift
  read -r array dependent < <(cd "$tmp" && bash "$repo/scripts/slurm/$script" "$@")
  [ -n "${dependent:-}" ] || die "$script submitted no jobs"
  wait_for "$array" "$dependent"
  for j in "$array" "$dependent"; do
    s=$(job_state "$j")
    [ "$s" = "COMPLETED " ] || die "job $j ended $s"
  done
}

say "submitting the benchmark: 3 shards + the dependent merge"
t_slurm=$SECONDS
submit_pair submit-bench.sh MANIFEST.toml sharded 3
say "Slurm run done in $((SECONDS - t_slurm)) s"

# --- 4. the same in one process --------------------------------------------------------------
say "the same manifest in one process"
(cd "$tmp" && "$RETROFIT" -q bench MANIFEST.toml --out single >/dev/null \
  && "$RETROFIT" -q bench merge single >/dev/null)

# --- 5. compare ------------------------------------------------------------------------------
# every column of leaderboard.csv before time_s and cpu_s (the last two) is deterministic
scores() { awk -F, -v OFS=, '{ NF -= 2; print }' "$1"; }
[ -s "$tmp/sharded/leaderboard.csv" ] || die "the merge job wrote no leaderboard"
[ "$(wc -l < "$tmp/single/leaderboard.csv")" = 33 ] || die "expected 1 + 2 configs × (mean + 3 scenes) × 4 tolerances = 33 CSV lines"
diff <(scores "$tmp/single/leaderboard.csv") <(scores "$tmp/sharded/leaderboard.csv") >&2 \
  || die "the sharded leaderboard differs from the one-process leaderboard"
for c in "$tmp"/single/clouds/*.ply; do
  cmp "$c" "$tmp/sharded/clouds/$(basename "$c")" || die "cloud $(basename "$c") differs"
done
shards=$(cat "$tmp"/sharded/results/*.json | sed -n 's/^ *"shard": "\(.*\)",*$/\1/p' | sort -u | tr '\n' ' ')
[ "$shards" = "0/3 1/3 2/3 " ] || die "the results came from shards '$shards', expected 0/3 1/3 2/3"
grep -q "Benchmark leaderboard" "$tmp"/sharded/slurm-merge-*.out || die "the merge job printed no table"

# --- 6. a sharded reconstruction ------------------------------------------------------------
say "submitting a reconstruction: 3 shards over the views + the dependent fuse"
t_slurm=$SECONDS
submit_pair submit-reconstruct.sh scenes/thin depth cloud.ply 3 --backbone-resolution 160
say "Slurm reconstruction done in $((SECONDS - t_slurm)) s"
"$RETROFIT" -q reconstruct "$tmp/scenes/thin" --backbone-resolution 160 --out "$tmp/one.ply" >/dev/null
cmp "$tmp/one.ply" "$tmp/cloud.ply" || die "the sharded cloud differs from the one-process cloud"
runs=$(find "$tmp/depth" -name '*.json' -exec cat {} + | sed -n 's/^ *"run_id": "\(.*\)",*$/\1/p' | sort -u | wc -l)
[ "$runs" = 3 ] || die "the depth maps were written by $runs runs, expected the 3 shards"

echo "slurm e2e: identical"
