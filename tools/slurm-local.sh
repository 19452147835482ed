#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, to run curvao's SLURM profile without a cluster.
#
#   sudo tools/slurm-local.sh start    # install (Debian packages) if missing, configure, start
#   sudo tools/slurm-local.sh status   # daemons, node and queue; exit 0 when jobs can run
#   sudo tools/slurm-local.sh stop     # cancel every job of this cluster, stop the daemons
#
# The cluster: munged, slurmctld and slurmd on 127.0.0.1 (the node is this machine, with
# all its CPUs and memory), one partition `local` (the default) without a time limit, and
# no accounting database, so `sacct` does not answer (see profiles/slurm-local). Each CPU
# may hold two jobs (OverSubscribe=FORCE:2): a sweep job whose tasks run on dask workers
# that are themselves SLURM jobs then still finds a CPU. Finished jobs stay visible to
# `squeue` for MinJobAge = 300 s, which is what Snakemake's status queries rely on.
#
# Everything the cluster writes (state, spool, logs, pid files) lives under
# CURVAO_SLURM_DIR (default /var/lib/curvao-slurm); the configuration goes to
# /etc/slurm/slurm.conf, where the SLURM commands look for it, and is never written over
# unless an earlier `start` wrote it. Both `start` and `stop` may be repeated. Needs root.
set -euo pipefail

STATE="${CURVAO_SLURM_DIR:-/var/lib/curvao-slurm}"
CONF=/etc/slurm/slurm.conf
MARK="# curvao one-node test cluster: written by tools/slurm-local.sh"
PACKAGES=(slurmctld slurmd slurm-client munge)
STARTUP_S=60  # limit for each daemon to answer after it is started

say() { echo "slurm-local: $*" >&2; }
die() { say "$*"; exit 1; }

need_root() {
    [ "$(id -u)" -eq 0 ] || die "run as root (the daemons need it)"
}

# wait_for SECONDS COMMAND...: run COMMAND every 0.5 s until it succeeds
wait_for() {
    local limit=$1
    shift
    local deadline=$((SECONDS + limit))
    until "$@" >/dev/null 2>&1; do
        [ "$SECONDS" -lt "$deadline" ] || return 1
        sleep 0.5
    done
}

alive() {  # alive PIDFILE: the process named in PIDFILE runs
    [ -s "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null
}

install_packages() {
    if command -v slurmctld >/dev/null && command -v slurmd >/dev/null \
        && command -v sbatch >/dev/null && command -v munged >/dev/null; then
        return
    fi
    say "installing ${PACKAGES[*]} (apt-get)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null
    apt-get install -y -q --no-install-recommends "${PACKAGES[@]}" >/dev/null
}

munge_works() { munge -n 2>/dev/null | unmunge >/dev/null 2>&1; }

start_munge() {
    if [ ! -s /etc/munge/munge.key ]; then
        say "creating /etc/munge/munge.key"
        mkdir -p /etc/munge
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
    chown munge:munge /etc/munge /etc/munge/munge.key
    chmod 0700 /etc/munge
    chmod 0400 /etc/munge/munge.key
    if munge_works; then
        return  # a munged already runs (ours from an earlier start, or the system's)
    fi
    mkdir -p /run/munge /var/lib/munge /var/log/munge
    chown munge:munge /run/munge /var/lib/munge /var/log/munge
    runuser -u munge -- /usr/sbin/munged
    cp /run/munge/munged.pid "$STATE/munged.pid"  # stop ends only the munged started here
    wait_for "$STARTUP_S" munge_works || die "munged does not answer (see /var/log/munge/)"
}

# The configuration of this machine: its host name, all CPUs, the memory slurmd detects.
write_conf() {
    local host cpus mem
    host="$(hostname -s)"
    cpus="$(nproc --all)"
    mem="$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p')"
    [ -n "$mem" ] || die "slurmd -C reports no RealMemory"
    cat <<EOF
$MARK
# (rewritten by each start; remove it with the cluster: tools/slurm-local.sh stop, rm)
ClusterName=curvao-local
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
# only the loopback interface: nothing of this cluster can be reached from elsewhere
CommunicationParameters=NoCtldInAddrAny,NoInAddrAny
StateSaveLocation=$STATE/slurmctld
SlurmdSpoolDir=$STATE/slurmd
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd.log
# no cgroups (containers often lack them): processes are tracked through /proc
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
# finished jobs stay in squeue this long [s] (Snakemake's squeue status queries need it)
MinJobAge=300
# [s] between SIGTERM and SIGKILL for a cancelled or timed-out job
KillWait=10
ReturnToService=2
SlurmdParameters=config_overrides
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE:2
EOF
}

ctld_up() { scontrol ping 2>/dev/null | grep -q "is UP"; }

node_state() { sinfo -h -N -o %T 2>/dev/null | head -1; }

node_ready() {
    case "$(node_state)" in
        idle* | mixed* | allocated* | completing*) return 0 ;;
        *) return 1 ;;
    esac
}

cmd_start() {
    need_root
    install_packages
    mkdir -p "$STATE/slurmctld" "$STATE/slurmd" "$STATE/log" /etc/slurm
    local wanted
    wanted="$(write_conf)"
    if [ -e "$CONF" ] && ! head -1 "$CONF" | grep -qxF "$MARK"; then
        die "$CONF exists and was not written by this script; not touching it"
    fi
    if [ -e "$CONF" ] && [ "$(cat "$CONF")" != "$wanted" ] \
        && { alive "$STATE/slurmctld.pid" || alive "$STATE/slurmd.pid"; }; then
        say "the configuration changed; restarting"
        stop_slurm
    fi
    printf '%s\n' "$wanted" >"$CONF"
    start_munge
    if ! alive "$STATE/slurmctld.pid"; then
        slurmctld
    fi
    wait_for "$STARTUP_S" ctld_up || die "slurmctld does not answer (see $STATE/log/slurmctld.log)"
    if ! alive "$STATE/slurmd.pid"; then
        slurmd
    fi
    if ! wait_for "$STARTUP_S" node_ready; then
        # a node left down or drained by an earlier run: give it back to the scheduler
        scontrol update NodeName="$(hostname -s)" State=RESUME >/dev/null 2>&1 || true
        wait_for "$STARTUP_S" node_ready \
            || die "node not ready: $(node_state) (see $STATE/log/slurmd.log)"
    fi
    say "up: $(sinfo -h -o '%P %D node(s) %c CPUs %m MB %T')"
}

# End every job of this cluster, then slurmd and slurmctld (by their pid files).
stop_slurm() {
    if ctld_up; then
        local jobs
        jobs="$(squeue -h -t PENDING,RUNNING,SUSPENDED,COMPLETING -o %i)"
        if [ -n "$jobs" ]; then
            say "cancelling jobs $(echo "$jobs" | tr '\n' ' ')"
            # shellcheck disable=SC2086
            scancel $jobs || true
            wait_for 60 sh -c '[ -z "$(squeue -h -t PENDING,RUNNING,SUSPENDED,COMPLETING -o %i)" ]' \
                || say "jobs still ending: $(squeue -h -o '%i %T' | tr '\n' ' ')"
        fi
    fi
    local name
    for name in slurmd slurmctld; do
        stop_daemon "$name"
    done
}

# stop_daemon NAME: end the process in $STATE/NAME.pid, if it runs, and remove the file
stop_daemon() {
    local pidfile="$STATE/$1.pid" pid
    if alive "$pidfile"; then
        pid="$(cat "$pidfile")"
        kill "$pid"
        wait_for 30 sh -c "! kill -0 $pid 2>/dev/null" || die "$1 (pid $pid) does not stop"
    fi
    rm -f "$pidfile"
}

cmd_stop() {
    need_root
    [ -d "$STATE" ] || { say "not running"; return 0; }
    stop_slurm
    stop_daemon munged  # only a munged that start started
    say "stopped"
}

cmd_status() {
    local name up=0
    for name in munged slurmctld slurmd; do
        if alive "$STATE/$name.pid"; then
            echo "$name: running (pid $(cat "$STATE/$name.pid"))"
        elif [ "$name" = munged ] && munge_works; then
            echo "munged: running (not started by this script)"
        else
            echo "$name: not running"
            up=1
        fi
    done
    if ctld_up; then
        sinfo -N -o '%N %P %T %c %m'
        squeue -o '%i %j %T %M %l %C %R'
    fi
    [ "$up" -eq 0 ] && node_ready
}

case "${1:-}" in
    start) cmd_start ;;
    stop) cmd_stop ;;
    status) cmd_status ;;
    *)
        echo "usage: $0 start|stop|status" >&2
        exit 2
        ;;
esac
