#!/usr/bin/env bash
# A one-node Slurm on this machine, for the `--slurm` tests and for trying `granchaos ensemble --slurm`
# without a real cluster.  Needs root (it installs Debian packages and writes /etc/slurm).
#
#   scripts/slurm.sh install   apt-get install slurm-wlm munge (apt-get update once first); idempotent
#   scripts/slurm.sh start     munge key, /etc/slurm/slurm.conf, start munged + slurmctld + slurmd,
#                              wait until `sinfo` shows the node idle; idempotent (a running Slurm whose
#                              node answers is left alone and not recorded, so `stop` never touches it)
#   scripts/slurm.sh stop      stop the daemons that `start` started, by the PIDs it recorded
#   scripts/slurm.sh status    sinfo and squeue
#
# The node is this machine: NodeName and SlurmctldHost are `hostname -s`, both at 127.0.0.1, so all
# Slurm traffic stays on the loopback.  CPUs come from `nproc`, RealMemory from `free -m` (90 %).
# ProctrackType=proctrack/linuxproc and TaskPlugin=task/none: no cgroups needed (containers, gVisor).
# One partition, `debug` (Default=YES); override the name with GRANCHAOS_SLURM_PARTITION.
# GRANCHAOS_SLURM_STATE (default /var/spool/granchaos-slurm) holds the PID file and the logs.
# GRANCHAOS_SLURM_TIMEOUT (default 60) is how long `start` waits for the node to turn idle.
set -euo pipefail

STATE="${GRANCHAOS_SLURM_STATE:-/var/spool/granchaos-slurm}"
PIDS="$STATE/pids"
PARTITION="${GRANCHAOS_SLURM_PARTITION:-debug}"
TIMEOUT="${GRANCHAOS_SLURM_TIMEOUT:-60}"
CONF_DIR=/etc/slurm
CONF="$CONF_DIR/slurm.conf"

say() { echo "slurm.sh: $*" >&2; }
die() { say "error: $*"; exit 1; }

need_root() {
    [ "$(id -u)" = 0 ] || die "must run as root (it installs packages and writes $CONF_DIR)"
}

cmd_install() {
    need_root
    if command -v sbatch >/dev/null && command -v slurmctld >/dev/null \
            && command -v slurmd >/dev/null && command -v munged >/dev/null; then
        return 0
    fi
    export DEBIAN_FRONTEND=noninteractive
    say "installing slurm-wlm and munge"
    apt-get update -q >/dev/null
    apt-get install -y -q --no-install-recommends slurm-wlm munge >/dev/null
    command -v sbatch >/dev/null || die "slurm-wlm installed but sbatch is not on PATH"
}

node_state() { timeout 10 sinfo -h -p "$PARTITION" -o %t 2>/dev/null | head -n1 || true; }

alive() { [ -n "${1:-}" ] && kill -0 "$1" 2>/dev/null; }

write_conf() {
    local host cpus mem
    host="$(hostname -s)"
    cpus="$(nproc)"
    mem="$(free -m | awk '/^Mem:/ {print int($2 * 0.9)}')"
    [ "${mem:-0}" -gt 0 ] || mem=1024
    mkdir -p "$CONF_DIR" "$STATE" /var/spool/slurmctld /var/spool/slurmd /run/slurm
    cat > "$CONF" <<EOF
# Written by granchaos scripts/slurm.sh: a one-node Slurm on $host (all traffic on 127.0.0.1).
ClusterName=granchaos
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
ReturnToService=2
SlurmctldPort=6817
SlurmdPort=6818
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurm/slurmctld.pid
SlurmdPidFile=/run/slurm/slurmd.pid
SlurmctldLogFile=$STATE/slurmctld.log
SlurmdLogFile=$STATE/slurmd.log
SlurmctldTimeout=30
SlurmdTimeout=60
InactiveLimit=0
MinJobAge=5
KillWait=5
Waittime=0
SchedulerParameters=sched_interval=2
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=$PARTITION Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
EOF
    # Slurm 22.05 wants a cgroup.conf only for cgroup plugins; an empty one silences its warning.
    [ -f "$CONF_DIR/cgroup.conf" ] || echo "CgroupPlugin=autodetect" > "$CONF_DIR/cgroup.conf"
}

start_munge() {
    if timeout 5 munge -n 2>/dev/null | timeout 5 unmunge >/dev/null 2>&1; then
        return 0                                    # a munged already answers: leave it alone
    fi
    mkdir -p /etc/munge /run/munge /var/lib/munge /var/log/munge
    if [ ! -s /etc/munge/munge.key ]; then
        say "creating /etc/munge/munge.key"
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
    fi
    chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null || true
    chmod 0700 /etc/munge
    chmod 0400 /etc/munge/munge.key
    chmod 0755 /run/munge
    rm -f /run/munge/munged.pid
    if id munge >/dev/null 2>&1; then
        runuser -u munge -- munged
    else
        munged --force
    fi
    local i
    for i in $(seq 50); do
        [ -s /run/munge/munged.pid ] && break
        sleep 0.1
    done
    [ -s /run/munge/munged.pid ] || die "munged did not start (see /var/log/munge/munged.log)"
    echo "munged $(cat /run/munge/munged.pid)" >> "$PIDS"
    timeout 5 munge -n | timeout 5 unmunge >/dev/null || die "munge does not answer (munge -n | unmunge)"
}

start_daemon() {   # name, pid file, command...
    local name="$1" pidfile="$2"
    shift 2
    rm -f "$pidfile"
    "$@" || die "$name failed to start (see $STATE/$name.log)"
    local i
    for i in $(seq 100); do
        [ -s "$pidfile" ] && alive "$(cat "$pidfile")" && break
        sleep 0.1
    done
    [ -s "$pidfile" ] || die "$name did not write $pidfile (see $STATE/$name.log)"
    echo "$name $(cat "$pidfile")" >> "$PIDS"
}

recorded_alive() {   # 0 if every daemon in the PID file is alive
    [ -s "$PIDS" ] || return 1
    local name pid
    while read -r name pid; do
        alive "$pid" || return 1
    done < "$PIDS"
}

cmd_start() {
    need_root
    command -v slurmctld >/dev/null || die "Slurm is not installed: run scripts/slurm.sh install"
    mkdir -p "$STATE"
    local st
    st="$(node_state)"
    case "$st" in
        idle*|mix*|alloc*)
            # Up already (started earlier by this script, or by someone else): leave it as it is.
            if [ -f "$PIDS" ] && ! recorded_alive; then rm -f "$PIDS"; fi
            say "Slurm already up (node $st)"
            return 0 ;;
    esac
    # Anything recorded before but not answering: stop it and start afresh.
    [ -f "$PIDS" ] && cmd_stop
    : > "$PIDS"
    write_conf
    start_munge
    start_daemon slurmctld /run/slurm/slurmctld.pid slurmctld -i
    start_daemon slurmd /run/slurm/slurmd.pid slurmd -N "$(hostname -s)"
    local waited=0
    while :; do
        st="$(node_state)"
        case "$st" in
            idle*) break ;;
            down*|drain*|fail*)
                scontrol update nodename="$(hostname -s)" state=resume >/dev/null 2>&1 || true ;;
        esac
        [ "$waited" -ge "$TIMEOUT" ] && die "node not idle after ${TIMEOUT}s (state '${st:-none}'; see $STATE/*.log)"
        sleep 1
        waited=$((waited + 1))
    done
    say "Slurm up: partition $PARTITION, node $(hostname -s), $(nproc) CPUs (${waited}s)"
}

cmd_stop() {
    [ -f "$PIDS" ] || return 0
    local name pid order=(slurmd slurmctld munged) n
    for n in "${order[@]}"; do
        while read -r name pid; do
            [ "$name" = "$n" ] || continue
            if alive "$pid"; then
                kill "$pid" 2>/dev/null || true
                local i
                for i in $(seq 50); do alive "$pid" || break; sleep 0.1; done
                alive "$pid" && kill -9 "$pid" 2>/dev/null || true
            fi
        done < "$PIDS"
    done
    rm -f "$PIDS"
}

cmd_status() {
    sinfo || true
    squeue || true
}

case "${1:-}" in
    install) cmd_install ;;
    start) cmd_start ;;
    stop) cmd_stop ;;
    status) cmd_status ;;
    *) echo "usage: $0 install|start|stop|status" >&2; exit 2 ;;
esac
