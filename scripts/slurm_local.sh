#!/usr/bin/env bash
# A single-node SLURM cluster on this machine, for lfdbench's SLURM tests and benchmark.
#
#   bash scripts/slurm_local.sh start    # install (Debian: slurm-wlm, munge; as root) and start
#   bash scripts/slurm_local.sh status   # exit 0 if the partition `debug` is up
#   bash scripts/slurm_local.sh stop     # stop the daemons this script started
#
# One partition, `debug`, with all of this machine's cores and memory (RealMemory from
# /proc/meminfo). Everything it makes lives in one folder, $LFDBENCH_SLURM_DIR (default
# /tmp/lfdbench-slurm): slurm.conf, munge socket and key copy, state, spool, logs, pids.
# Works in a container/VM without systemd or cgroups: SlurmdUser=root,
# proctrack/linuxproc, task/none. There is no accounting database (slurmdbd): `sacct`
# does not work here; lfdbench's SLURM launcher then follows jobs with squeue/scontrol
# (see lfdbench/slurm.py). `start` is idempotent; `stop` kills only the pids it recorded.
#
# Client commands (sinfo, sbatch, ...) find the cluster through /etc/slurm/slurm.conf,
# which `start` links to the generated file when no slurm.conf is there (and `stop`
# removes the link); otherwise export SLURM_CONF=$LFDBENCH_SLURM_DIR/slurm.conf.
set -euo pipefail

DIR=${LFDBENCH_SLURM_DIR:-/tmp/lfdbench-slurm}
PORT=${LFDBENCH_SLURM_PORT:-6817}      # slurmctld; slurmd uses PORT+1
CONF=$DIR/slurm.conf
ETC_CONF=/etc/slurm/slurm.conf
export SLURM_CONF=$CONF

log() { echo "slurm_local: $*" >&2; }

alive() { [[ -s $DIR/$1.pid ]] && kill -0 "$(cat "$DIR/$1.pid")" 2>/dev/null; }

partition_up() {
    [[ -n $(timeout 10 sinfo -h -p debug -t idle,mix,alloc -o %n 2>/dev/null) ]]
}

status() {
    local ok=0
    for d in munged slurmctld slurmd; do
        if alive $d; then log "$d running (pid $(cat "$DIR/$d.pid"))"; else log "$d not running"; ok=1; fi
    done
    if command -v sinfo >/dev/null && partition_up; then
        log "partition debug up: $(sinfo -h -p debug -o '%D node(s), %c cpus/node, %m MB/node, %a')"
    else
        log "partition debug not up"; ok=1
    fi
    return $ok
}

install() {
    local missing=()
    for cmd in slurmctld slurmd sbatch munged; do
        command -v $cmd >/dev/null || missing+=($cmd)
    done
    [[ ${#missing[@]} -eq 0 ]] && return 0
    if [[ $(id -u) -ne 0 ]] || ! command -v apt-get >/dev/null; then
        log "missing ${missing[*]} and cannot install them (needs root and apt-get)"; return 1
    fi
    log "installing slurm-wlm and munge (missing: ${missing[*]})"
    local policy_made=0
    if [[ ! -e /usr/sbin/policy-rc.d ]]; then  # no service starts on its own during install
        printf '#!/bin/sh\nexit 101\n' >/usr/sbin/policy-rc.d; chmod +x /usr/sbin/policy-rc.d
        policy_made=1
    fi
    local rc=0
    # one `apt-get update` first if the lists are empty (a fresh container)
    ls /var/lib/apt/lists/*_Packages >/dev/null 2>&1 || apt-get update -q >/dev/null || rc=$?
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        slurm-wlm munge >"$DIR/log/apt.log" 2>&1 || rc=$?
    [[ $policy_made -eq 1 ]] && rm -f /usr/sbin/policy-rc.d
    if [[ $rc -ne 0 ]]; then log "apt-get failed (see $DIR/log/apt.log)"; return 1; fi
}

write_conf() {
    local host node_line mem_mb plugdir
    host=$(hostname -s)
    # topology as slurmd sees it; memory from /proc/meminfo (MemTotal, in MB)
    node_line=$(slurmd -C 2>/dev/null | head -1 | sed -E 's/ RealMemory=[0-9]+//; s/ UpTime=.*//')
    [[ $node_line == NodeName=* ]] || node_line="NodeName=$host CPUs=$(nproc)"
    mem_mb=$(awk '/^MemTotal:/ {print int($2 / 1024)}' /proc/meminfo)
    cat >"$CONF" <<EOF
# written by lfdbench scripts/slurm_local.sh; do not edit (start rewrites it)
ClusterName=lfdbench
SlurmctldHost=$host
SlurmctldPort=$PORT
SlurmdPort=$((PORT + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$DIR/munge/munge.socket.2
CredType=cred/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.daemon.pid
SlurmdPidFile=$DIR/slurmd.daemon.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
# a container or VM without systemd/cgroups
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SwitchType=switch/none
LaunchParameters=use_interactive_step
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
DefMemPerCPU=1024
SchedulerType=sched/backfill
ReturnToService=2
# no slurmdbd: no accounting (sacct fails); jobs stay in slurmctld's memory MinJobAge s
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MinJobAge=600
# SIGTERM, then SIGKILL KillWait s later (cancel, time limit)
KillWait=30
InactiveLimit=0
SlurmctldTimeout=30
SlurmdTimeout=60
$node_line RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
EOF
}

start_daemon() {  # name, command...: run in the foreground of its own session, record its pid
    local name=$1; shift
    setsid "$@" >>"$DIR/log/$name.out" 2>&1 </dev/null &
    echo $! >"$DIR/$name.pid"
}

start() {
    if alive munged && alive slurmctld && alive slurmd && partition_up; then
        log "already running"; status; return 0
    fi
    # a half-started cluster of ours is stopped first; someone else's daemons are left alone
    stop_ours quiet
    mkdir -p "$DIR"/{log,state,spool,munge}
    chmod 700 "$DIR/munge"
    local t0=$SECONDS
    install
    local t_install=$((SECONDS - t0))
    write_conf
    # munge: our own daemon on our own socket, with a key of our own
    if [[ ! -s $DIR/munge/munge.key ]]; then
        dd if=/dev/urandom bs=1 count=1024 of="$DIR/munge/munge.key" status=none
        chmod 400 "$DIR/munge/munge.key"
    fi
    start_daemon munged munged -F --force --key-file="$DIR/munge/munge.key" \
        --socket="$DIR/munge/munge.socket.2" --pid-file="$DIR/munge/munged.pid" \
        --log-file="$DIR/log/munged.log" --seed-file="$DIR/munge/munged.seed"
    for _ in $(seq 50); do [[ -S $DIR/munge/munge.socket.2 ]] && break; sleep 0.1; done
    if [[ ! -e $ETC_CONF ]]; then
        mkdir -p /etc/slurm && ln -s "$CONF" "$ETC_CONF" && echo "$ETC_CONF" >"$DIR/etc_link"
    elif [[ $(readlink -f $ETC_CONF) != "$CONF" ]]; then
        log "note: $ETC_CONF is someone else's; use SLURM_CONF=$CONF with client commands"
    fi
    start_daemon slurmctld slurmctld -D -i -f "$CONF"
    start_daemon slurmd slurmd -D -f "$CONF"
    local ok=1
    for _ in $(seq 120); do
        if partition_up; then ok=0; break; fi
        alive slurmctld && alive slurmd || break
        sleep 0.25
    done
    if [[ $ok -ne 0 ]]; then
        log "SLURM did not come up; logs in $DIR/log"; tail -5 "$DIR"/log/*.log >&2 || true
        stop_ours quiet; return 1
    fi
    log "started in $((SECONDS - t0)) s (install ${t_install} s); partition debug:" \
        "$(sinfo -h -p debug -o '%D node(s), %c cpus, %m MB')"
    log "config $CONF, logs $DIR/log"
}

stop_ours() {
    local quiet=${1:-}
    for d in slurmd slurmctld munged; do
        if alive $d; then
            local pid; pid=$(cat "$DIR/$d.pid")
            kill "$pid" 2>/dev/null || true
            for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
            kill -0 "$pid" 2>/dev/null && kill -9 "$pid" 2>/dev/null || true
            [[ -z $quiet ]] && log "stopped $d (pid $pid)"
        fi
        rm -f "$DIR/$d.pid"
    done
    if [[ -s $DIR/etc_link ]] && [[ -L $(cat "$DIR/etc_link") ]]; then
        rm -f "$(cat "$DIR/etc_link")"; rm -f "$DIR/etc_link"
    fi
    return 0
}

case ${1:-} in
    start) start ;;
    stop) stop_ours ;;
    status) status ;;
    *) echo "usage: $0 start|stop|status" >&2; exit 2 ;;
esac
