#!/usr/bin/env bash
# Tries the Slurm recipe (noise-shard.sbatch, then merge.sbatch) on a one-node Slurm on
# this machine, and checks that the merged study equals the same study run unsharded.
#
#   sudo SERVOSCOPE=/path/to/servoscope deploy/slurm/try-local.sh
#
# Needs: root, Debian or Ubuntu (apt-get), and a servoscope binary: $SERVOSCOPE, else
# `servoscope` on PATH, else ./target/release/servoscope, else the repository's
# target/release/servoscope. It builds nothing.
#
# What it does:
#   1. installs slurmctld, slurmd, slurm-client (the slurm-wlm set), munge and jq if missing;
#      creates /etc/munge/munge.key if absent;
#   2. writes a slurm.conf for this host into a temporary directory (one node with
#      CPUs=$(nproc) and RealMemory from /proc/meminfo, one partition, no cgroups:
#      proctrack/linuxproc, task/none) and points every Slurm command at it with
#      SLURM_CONF, so /etc/slurm is neither read nor changed;
#   3. starts munged (if not running), slurmctld and slurmd, and waits for the node to be idle;
#   4. submits the recipe with a small study: SHARDS array tasks (default 4) of SEEDS
#      seeds (default 2) at SIGMAS (default 0,0.5), one CPU each, then the dependent merge;
#   5. runs the same study unsharded and compares the two JSON documents without the
#      fields that time the machine (the list in tests/shard.rs); prints PASS or FAIL;
#   6. submits a job asking for more CPUs than the node has, prints why it pends, cancels it;
#   7. on exit, stops the daemons it started, removes the munge key if it created it,
#      and removes the temporary directory (kept, with the logs, on failure).
#
# Exit status: 0 on PASS, non-zero on FAIL or on any error.
# Settings (environment): SHARDS, SEEDS, SIGMAS, TIMEOUT (seconds to wait for the jobs,
# default 600), KEEP=1 (keep the temporary directory).
set -euo pipefail

SHARDS=${SHARDS:-4}
SEEDS=${SEEDS:-2}
SIGMAS=${SIGMAS:-0,0.5}
TIMEOUT=${TIMEOUT:-600}
KEEP=${KEEP:-0}

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)

say() { printf '== %s\n' "$*"; }
die() { printf 'try-local: %s\n' "$*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || die "must be run as root (it installs packages and starts daemons)"
command -v apt-get >/dev/null || die "needs apt-get (Debian or Ubuntu)"

# The binary, found before anything is installed or started.
bin=${SERVOSCOPE:-}
if [ -z "$bin" ]; then
  if command -v servoscope >/dev/null; then bin=$(command -v servoscope)
  elif [ -x ./target/release/servoscope ]; then bin=./target/release/servoscope
  elif [ -x "$repo/target/release/servoscope" ]; then bin=$repo/target/release/servoscope
  fi
fi
[ -n "$bin" ] || die "no servoscope binary: set SERVOSCOPE=/path/to/servoscope, put it on PATH, or run cargo build --release first"
[ -x "$bin" ] || die "SERVOSCOPE=$bin is not an executable file"
bin=$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")

for d in slurmctld slurmd; do
  if pidof "$d" >/dev/null; then
    die "$d is already running here (pid $(pidof "$d")); this script only sets up a Slurm of its own"
  fi
done
munge_was_running=0
pidof munged >/dev/null && munge_was_running=1
systemd=0
pidof systemd >/dev/null && [ -d /run/systemd/system ] && systemd=1

# State for the cleanup.
work=""
ctld_pid=""
slurmd_pid=""
started_munge=0
created_key=0
result=FAIL

cleanup() {
  local rc=$?
  set +e
  for p in $slurmd_pid $ctld_pid; do
    kill -TERM "$p" 2>/dev/null
  done
  for p in $slurmd_pid $ctld_pid; do
    for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.2; done
    kill -KILL "$p" 2>/dev/null
    wait "$p" 2>/dev/null
  done
  [ -n "$slurmd_pid$ctld_pid" ] && say "stopped slurmd and slurmctld"
  if [ "$started_munge" = 1 ]; then
    if [ "$systemd" = 1 ]; then
      systemctl stop munge
    elif [ -f /run/munge/munged.pid ]; then
      kill -TERM "$(cat /run/munge/munged.pid)"
    else
      # None ran when this script began, so every munged now is its own.
      # shellcheck disable=SC2046
      kill -TERM $(pidof munged)
    fi
    for _ in $(seq 50); do pidof munged >/dev/null || break; sleep 0.2; done
    say "stopped munged"
  fi
  if [ "$created_key" = 1 ]; then
    rm -f /etc/munge/munge.key
    say "removed the munge key it created"
  fi
  if [ -n "$work" ]; then
    if [ "$result" = PASS ] && [ "$KEEP" != 1 ]; then
      rm -rf "$work"
    else
      say "kept $work (slurm.conf, logs, JSON)"
    fi
  fi
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 1' INT TERM HUP

# 1. Packages and the munge key.
# slurmctld, slurmd and slurm-client are what the slurm-wlm package installs, without its
# recommended plugins (HDF5, IPMI, ROCm and their -dev packages), which are not needed here.
need=()
command -v slurmctld >/dev/null || need+=(slurmctld)
command -v slurmd >/dev/null || need+=(slurmd)
command -v sbatch >/dev/null || need+=(slurm-client)
command -v munged >/dev/null || need+=(munge)
command -v jq >/dev/null || need+=(jq)
if [ ${#need[@]} -gt 0 ]; then
  say "installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q --no-install-recommends "${need[@]}"
fi
# A package's install may have started munged; that is this script's doing too.
if [ "$munge_was_running" = 0 ] && pidof munged >/dev/null; then started_munge=1; fi
if [ ! -s /etc/munge/munge.key ]; then
  say "creating /etc/munge/munge.key"
  if command -v mungekey >/dev/null; then
    mungekey --create --keyfile=/etc/munge/munge.key
  else
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
  fi
  chown munge:munge /etc/munge/munge.key
  chmod 0400 /etc/munge/munge.key
  created_key=1
fi

# 2. slurm.conf in a temporary directory.
work=$(mktemp -d /tmp/servoscope-slurm.XXXXXX)
chmod 0755 "$work"
mkdir -p "$work/state" "$work/spool" "$work/bin" "$work/run"
ln -s "$bin" "$work/bin/servoscope"
host=$(hostname -s)
cpus=$(nproc)
mem_mb=$(awk '/^MemTotal:/ { print int($2 / 1024) }' /proc/meminfo)
plugins=$(dirname "$(find /usr/lib /usr/lib64 -name 'select_cons_res.so' -o -name 'select_cons_tres.so' 2>/dev/null | head -n 1)")
if [ -e "$plugins/select_cons_tres.so" ]; then select=select/cons_tres; else select=select/cons_res; fi
cat >"$work/slurm.conf" <<EOF
# Written by deploy/slurm/try-local.sh: one node, this host, no cgroups.
ClusterName=servoscope-try
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/run/slurmctld.pid
SlurmdPidFile=$work/run/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SelectType=$select
SelectTypeParameters=CR_CPU
# The node as configured here, even where slurmd sees other sockets, cores or threads.
SlurmdParameters=config_overrides
ReturnToService=2
MinJobAge=3600
MpiDefault=none
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=try Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF=$work/slurm.conf
say "versions"
sinfo --version
munged --version 2>&1 | head -n 1
"$bin" --version
# shellcheck source=/dev/null
echo "host $host, nproc $cpus, MemTotal $mem_mb MiB, $(uname -sr), $(. /etc/os-release && echo "$PRETTY_NAME")"
say "slurm.conf ($SLURM_CONF)"
grep -v '^#' "$SLURM_CONF"

# 3. The daemons.
if ! pidof munged >/dev/null; then
  say "starting munged"
  if [ "$systemd" = 1 ]; then
    systemctl start munge
  else
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    chown munge:munge /run/munge /var/log/munge /var/lib/munge
    runuser -u munge -- /usr/sbin/munged
  fi
  started_munge=1
fi
for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.2; done
munge -n | unmunge >/dev/null || die "munge does not work (munge -n | unmunge)"

say "starting slurmctld and slurmd"
# In the foreground (-D) as children of this script, so it stops exactly these.
slurmctld -D -f "$SLURM_CONF" >>"$work/slurmctld.out" 2>&1 &
ctld_pid=$!
slurmd -D -f "$SLURM_CONF" >>"$work/slurmd.out" 2>&1 &
slurmd_pid=$!

daemon_logs() {
  for f in slurmctld.out slurmctld.log slurmd.out slurmd.log; do
    [ -s "$work/$f" ] && { echo "--- $f (last 20 lines)"; tail -n 20 "$work/$f"; }
  done
  return 0
}
state=""
for _ in $(seq 60); do
  kill -0 "$ctld_pid" 2>/dev/null || { daemon_logs; die "slurmctld exited"; }
  kill -0 "$slurmd_pid" 2>/dev/null || { daemon_logs; die "slurmd exited"; }
  state=$(sinfo -h -N -n "$host" -o %T 2>/dev/null || true)
  [ "$state" = idle ] && break
  sleep 1
done
[ "$state" = idle ] || { daemon_logs; die "node $host not idle after 60 s (state: ${state:-none})"; }
say "sinfo"
sinfo
sinfo -N -o '%N %c %m %T'

# 4. The recipe, with a small study.
cd "$work"
export PATH=$work/bin:$PATH SEEDS SIGMAS
say "recipe: $SHARDS shards, SEEDS=$SEEDS SIGMAS=$SIGMAS, one CPU per task"
t0=$(date +%s.%N)
jid=$(sbatch --parsable --array=0-$((SHARDS - 1)) --cpus-per-task=1 "$here/noise-shard.sbatch")
mid=$(sbatch --parsable --dependency=afterok:"$jid" "$here/merge.sbatch")
echo "array job $jid, merge job $mid (afterok:$jid)"

job_logs() {
  for f in "$work"/noise-shard-*.log "$work"/merge.log; do
    [ -e "$f" ] && { echo "--- $(basename "$f")"; cat "$f"; }
  done
  return 0
}
# One line per job: id (array tasks as ID_TASK), name, state, exit code.
job_states() {
  local line
  { scontrol -o show job "$jid"; scontrol -o show job "$mid"; } | while read -r line; do
    local id task name st ex
    id=$(sed -nE 's/^JobId=([0-9]+) .*/\1/p' <<<"$line")
    task=$(sed -nE 's/.* ArrayTaskId=([0-9]+) .*/\1/p' <<<"$line")
    name=$(sed -nE 's/.* JobName=([^ ]+) .*/\1/p' <<<"$line")
    st=$(sed -nE 's/.* JobState=([A-Z_]+) .*/\1/p' <<<"$line")
    ex=$(sed -nE 's/.* ExitCode=([0-9:]+) .*/\1/p' <<<"$line")
    if [ -n "$task" ]; then id=${jid}_$task; fi
    echo "$id $name $st exit $ex"
  done | sort -V
}
# Every job leaves squeue when it ends; MinJobAge keeps it in scontrol.
waited=0
while [ -n "$(squeue -h -j "$jid,$mid" -o %i 2>/dev/null)" ]; do
  # A failed shard leaves the merge pending for ever (afterok cannot be met).
  if [ "$(squeue -h -j "$mid" -o %r 2>/dev/null)" = DependencyNeverSatisfied ]; then
    squeue -j "$jid,$mid" -o '%i %j %T %r'
    job_states
    job_logs
    scancel "$mid"
    echo "FAIL: a shard failed, so the merge job cannot run"
    exit 1
  fi
  if [ "$waited" -ge "$TIMEOUT" ]; then
    squeue -j "$jid,$mid" -o '%i %j %T %r'
    job_logs
    scancel "$jid" "$mid"
    echo "FAIL: jobs not done after $TIMEOUT s"
    exit 1
  fi
  sleep 1
  waited=$((waited + 1))
done
t1=$(date +%s.%N)
say "jobs"
job_states
awk "BEGIN { printf \"submit to merged: %.1f s\\n\", $t1 - $t0 }"
if job_states | grep -qv ' COMPLETED exit 0:0$' || [ ! -s noise.json ]; then
  job_logs
  daemon_logs
  echo "FAIL: a job did not complete, or the merge job wrote no noise.json"
  exit 1
fi
echo "parts: $(cd parts && echo *)"
echo "merge.log: $(head -n 1 merge.log)"

# 5. The same study unsharded, and the comparison.
say "unsharded: servoscope experiment noise --seeds $SEEDS --sigmas $SIGMAS"
t0=$(date +%s.%N)
servoscope experiment noise --seeds "$SEEDS" --sigmas "$SIGMAS" --json whole.json --quiet
t1=$(date +%s.%N)
awk "BEGIN { printf \"unsharded: %.1f s\n\", $t1 - $t0 }"

# The fields that time the machine, as tests/shard.rs leaves out, at any depth.
machine='["wall_secs","total_secs","data_secs","fit_secs","threads","step_time_us",
  "step_time_us_max","step_time_us_median","time_us","realtime_factor","update_us_mean"]'
strip() {
  jq -S --argjson m "$machine" \
    'walk(if type == "object" then with_entries(select(.key | IN($m[]) | not)) else . end)' "$1"
}
strip noise.json >merged.cmp
strip whole.json >whole.cmp
say "comparison (without ${machine//[$'\n' ]/})"
echo "runs: merged $(jq '.details.runs | length' noise.json), unsharded $(jq '.details.runs | length' whole.json)"
echo "wall_secs: merged (sum of the shards) $(jq '.details.wall_secs' noise.json), unsharded $(jq '.details.wall_secs' whole.json)"
if cmp -s merged.cmp whole.cmp; then
  echo "merged noise.json equals the unsharded whole.json ($(wc -c <whole.cmp) bytes compared)"
  result=PASS
else
  echo "merged noise.json differs from the unsharded whole.json:"
  diff merged.cmp whole.cmp | head -n 40
  result=FAIL
fi

# 6. More CPUs than the node has: the job is accepted and never starts.
say "a job asking for $((cpus + 1)) CPUs on a $cpus-CPU node"
if big=$(sbatch --parsable --cpus-per-task=$((cpus + 1)) --wrap true 2>&1); then
  reason=""
  for _ in $(seq 15); do
    reason=$(squeue -h -j "$big" -o '%T %r')
    case "$reason" in *None* | "") sleep 1 ;; *) break ;; esac
  done
  echo "job $big: $reason"
  scancel "$big"
  echo "cancelled $big"
else
  echo "sbatch refused it: $big"
fi

echo
echo "$result: $SHARDS shards merged vs unsharded (Slurm $(sinfo --version | awk '{ print $2 }'), $cpus CPUs)"
[ "$result" = PASS ]
