#!/usr/bin/env bash
# A private single-node Slurm cluster for meshlight's tests and benchmarks: munged, slurmctld and slurmd
# on localhost, all state, sockets and logs under DIR, on ports of its own, so that it neither needs nor
# touches a system Slurm. Needs root (slurmd runs jobs as their users) and Debian's slurm-wlm and munge.
#
#   tools/slurm-cluster.sh start DIR [SLOTS]   start it (SLOTS task slots on the machine's CPUs, default 8);
#                                               prints the SLURM_CONF line to export
#   tools/slurm-cluster.sh stop DIR            stop it (DIR stays, with its logs)
#
# The node has the machine's CPUs; the partition lets SLOTS / CPUs jobs share each CPU
# (OverSubscribe=FORCE), so that 8 array tasks run at once on a 2-core machine. Memory is not a
# consumable resource (SelectTypeParameters=CR_CPU), but `--mem` still reaches the job's environment
# (SLURM_MEM_PER_NODE), which meshlight's tasks read.
set -euo pipefail

cmd=${1:-}
dir=${2:-}
if [ -z "$cmd" ] || [ -z "$dir" ]; then
    echo "usage: $0 start|stop DIR [SLOTS]" >&2
    exit 2
fi

stop() {
    for p in slurmd slurmctld munged; do
        if [ -f "$dir/$p.pid" ]; then
            kill "$(cat "$dir/$p.pid")" 2>/dev/null || true
        fi
    done
    sleep 0.5
    for p in slurmd slurmctld munged; do
        if [ -f "$dir/$p.pid" ]; then
            kill -9 "$(cat "$dir/$p.pid")" 2>/dev/null || true
            rm -f "$dir/$p.pid"
        fi
    done
}

if [ "$cmd" = stop ]; then
    stop
    exit 0
fi
[ "$cmd" = start ] || { echo "unknown command $cmd" >&2; exit 2; }

for b in munged slurmctld slurmd sbatch sinfo; do
    command -v "$b" >/dev/null || { echo "$0: $b not found: apt-get install slurm-wlm munge" >&2; exit 1; }
done
[ "$(id -u)" = 0 ] || { echo "$0: needs root (slurmd runs the jobs as their users)" >&2; exit 1; }

slots=${3:-8}
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)
mkdir -p "$dir/state" "$dir/spool" "$dir/munge"
chmod 700 "$dir/munge"
stop

# munge: a key of our own, a socket of our own.
if [ ! -f "$dir/munge/munge.key" ]; then
    dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
fi
chmod 400 "$dir/munge/munge.key"
munged --force --key-file="$dir/munge/munge.key" --socket="$dir/munge/munge.sock" \
    --pid-file="$dir/munged.pid" --log-file="$dir/munge/munged.log" --seed-file="$dir/munge/munged.seed"

cpus=$(nproc)
mem=$(awk '/MemTotal/ { print int($2 / 1024) }' /proc/meminfo)
share=$(( (slots + cpus - 1) / cpus ))
# Ports of our own, from the folder's name, so that two clusters (or a system Slurm) do not meet.
base=$(( 20000 + $(printf '%s' "$dir" | cksum | cut -d' ' -f1) % 20000 ))
cat > "$dir/slurm.conf" <<EOF
ClusterName=meshlight
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort=$base
SlurmdPort=$((base + 1))
SlurmUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$dir/munge/munge.sock
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
SwitchType=switch/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=1
ReturnToService=2
SlurmdTimeout=30
InactiveLimit=0
MinJobAge=30
KillWait=2
MaxArraySize=10001
NodeName=meshlight NodeHostname=$(hostname) NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=test Nodes=meshlight Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE:$share
EOF
export SLURM_CONF=$dir/slurm.conf
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF" -N meshlight

# Up when the node is idle.
for _ in $(seq 1 60); do
    state=$(sinfo -h -N -o '%T' 2>/dev/null || true)
    if [ "$state" = idle ]; then
        echo "export SLURM_CONF=$SLURM_CONF"
        exit 0
    fi
    sleep 0.5
done
echo "$0: the node did not come up (state '${state:-none}'); logs in $dir" >&2
tail -5 "$dir/slurmctld.log" "$dir/slurmd.log" >&2 || true
exit 1
