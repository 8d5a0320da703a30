#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, from Debian's packages, to run valex.sbatch the way
# a cluster's user would: munged, MariaDB + slurmdbd (sacct reads the accounting database),
# slurmctld and slurmd, each started directly (no systemd; proctrack/linuxproc, no cgroups).
# Configs, state, sockets and logs live in DIR; nothing under /etc is touched.
#   deploy/slurm/local-cluster.sh install        # apt-get install the packages (root)
#   deploy/slurm/local-cluster.sh up DIR         # then: export SLURM_CONF=DIR/slurm.conf
#   deploy/slurm/local-cluster.sh down DIR       # stops the daemons started by `up DIR`
# Ports (SLURM_PORT_BASE, default 16817): slurmctld +0, slurmd +1, slurmdbd +2, MariaDB +3, all
# on this host only. bench/ops/slurm.py brings a cluster up, runs the job and takes it down.
# SLURM_NETNS="NS:ADDR ..." makes one node per network namespace instead (nodes n0, n1, ...;
# deploy/multihost/netns.py makes them): the controller, its database and n0's slurmd in the
# first, one slurmd in each other; munge's socket is a file, so one munged serves them all. Run
# the client commands (sbatch, sacct) in the first namespace: `ip netns exec NS sbatch ...`.
set -euo pipefail
usage() { sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-0}"; }
PACKAGES=(munge slurm-wlm slurmdbd slurm-client mariadb-server mariadb-client)
cmd=${1:-}
case "$cmd" in
  -h|--help) usage 0 ;;
  install) apt-get install -y --no-install-recommends "${PACKAGES[@]}"; exit ;;
  up|down) dir=${2:?usage: $0 $cmd DIR}; mkdir -p "$dir"; dir=$(cd "$dir" && pwd) ;;
  *) usage 2 >&2 ;;
esac

base=${SLURM_PORT_BASE:-16817}
node=$(hostname -s)
export SLURM_CONF=$dir/slurm.conf
read -r -a netns <<<"${SLURM_NETNS:-}"
# inns NS CMD...: CMD in network namespace NS (as is when NS is empty).
inns() { local ns=$1; shift; if [ -n "$ns" ]; then ip netns exec "$ns" "$@"; else "$@"; fi; }
ctl_ns=
if [ ${#netns[@]} -gt 0 ]; then
  ctl_ns=${netns[0]%%:*}
  nodes_conf=$(for i in "${!netns[@]}"; do echo "NodeName=n$i NodeAddr=${netns[$i]#*:} CPUs=$(nproc) State=UNKNOWN"; done)
  ctl_host="$node(${netns[0]#*:})"  # slurmctld checks its host name; n0's address is where it listens
  first=n0
else
  nodes_conf="NodeName=$node CPUs=$(nproc) State=UNKNOWN"
  ctl_host=$node
  first=$node
fi

# Polls until the command succeeds: what a daemon says when it is ready is that it answers.
wait_until() {
  local what=$1 deadline=$((SECONDS + $2)); shift 2
  until "$@" >/dev/null 2>&1; do
    [ $SECONDS -lt $deadline ] || { echo "error: $what not ready within the time; logs in $dir/log" >&2; return 1; }
    sleep 0.2
  done
}

# Starts a daemon in the foreground mode (-D and the like) in its own session; its pid goes to
# DIR/pids so that `down` ends exactly these processes.
start() {
  local name=$1 ns=$2; shift 2
  # ip netns exec mounts a sysfs of the namespace's own, without the cgroup file systems slurmd
  # insists on finding (even with proctrack/linuxproc): mount them again as the host has them
  # (pid 1's mounts). Each exec keeps the pid.
  [ -z "$ns" ] || set -- ip netns exec "$ns" sh -c "$cgroups_as_host"'; exec "$@"' _ "$@"
  setsid "$@" >"$dir/log/$name.out" 2>&1 </dev/null &
  echo "$! $name" >>"$dir/pids"
}

# In mount order, so a parent (cgroup v1's tmpfs, made writable for the mount points) comes first;
# on a cgroup v2 host it is the one cgroup2 mount at /sys/fs/cgroup.
cgroups_as_host='while read -r src dst type opts _; do
  [ "$type" = tmpfs ] && opts=rw,mode=755
  case $dst in /sys/fs/cgroup | /sys/fs/cgroup/*) mkdir -p "$dst"; mount -t "$type" -o "$opts" "$src" "$dst" ;; esac
done </proc/1/mounts'

down() {
  [ -f "$dir/pids" ] || return 0
  # Reverse order of start: slurmd, slurmctld, slurmdbd, MariaDB, munged.
  tac "$dir/pids" | while read -r pid name; do
    kill "$pid" 2>/dev/null || continue
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -9 "$pid" 2>/dev/null || true
    echo "stopped $name ($pid)"
  done
  rm -f "$dir/pids"
}

if [ "$cmd" = down ]; then down; exit; fi

for tool in munged mungekey slurmctld slurmd slurmdbd sacctmgr sbatch mariadbd mariadb-install-db; do
  command -v "$tool" >/dev/null || { echo "error: $tool is not installed: run $0 install" >&2; exit 1; }
done
[ ! -f "$dir/pids" ] || { echo "error: $dir already has a cluster: $0 down $dir" >&2; exit 1; }
mkdir -p "$dir"/{log,munge,ctld,mysql} "$dir/slurmd/$first"
for i in "${!netns[@]}"; do mkdir -p "$dir/slurmd/n$i"; done
chmod 0700 "$dir/munge"
trap 'echo "error: bringing the cluster up failed; stopping what started" >&2; down' ERR

# munge: the credentials every Slurm message carries; its own key and socket here.
mungekey --create --keyfile="$dir/munge/munge.key" --force
start munged "" munged --foreground --force --socket="$dir/munge/socket" --key-file="$dir/munge/munge.key" \
  --pid-file="$dir/munge/munged.pid" --seed-file="$dir/munge/seed" --log-file="$dir/log/munged.log"
wait_until munged 20 munge --socket="$dir/munge/socket" -n

# MariaDB for slurmdbd: a private data folder, TCP on loopback only, a password made here.
pass=$(openssl rand -hex 16)
mariadb-install-db --no-defaults --datadir="$dir/mysql" --user=root --auth-root-authentication-method=socket \
  --skip-test-db >"$dir/log/mariadb-install.log" 2>&1
start mariadbd "$ctl_ns" mariadbd --no-defaults --datadir="$dir/mysql" --user=root --socket="$dir/mysql.sock" \
  --port=$((base + 3)) --bind-address=127.0.0.1 --skip-name-resolve --pid-file="$dir/mysql.pid" \
  --innodb-buffer-pool-size=32M --log-error="$dir/log/mariadb.log"
sql() { inns "$ctl_ns" mariadb --no-defaults --socket="$dir/mysql.sock" -uroot -e "$1"; }
wait_until MariaDB 60 sql 'SELECT 1'
sql "CREATE DATABASE slurm_acct_db; CREATE USER 'slurm'@'127.0.0.1' IDENTIFIED BY '$pass';
     GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';"

auth="AuthType=auth/munge
AuthInfo=socket=$dir/munge/socket"
# slurmdbd reads slurmdbd.conf next to $SLURM_CONF; it must be private to SlurmUser.
(umask 077; cat >"$dir/slurmdbd.conf" <<EOF
$auth
DbdHost=localhost
DbdPort=$((base + 2))
SlurmUser=root
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$((base + 3))
StorageUser=slurm
StoragePass=$pass
StorageLoc=slurm_acct_db
PidFile=$dir/slurmdbd.pid
LogFile=$dir/log/slurmdbd.log
EOF
)
cat >"$SLURM_CONF" <<EOF
ClusterName=valex
SlurmctldHost=$ctl_host
SlurmctldPort=$base
SlurmdPort=$((base + 1))
$auth
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$dir/ctld
SlurmdSpoolDir=$dir/slurmd/%n
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd-%n.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd-%n.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/linux
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$((base + 2))
# The munge socket for messages to slurmdbd (AuthInfo covers the others).
AccountingStoragePass=$dir/munge/socket
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
$nodes_conf
PartitionName=main Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF

start slurmdbd "$ctl_ns" slurmdbd -D
wait_until slurmdbd 60 inns "$ctl_ns" sacctmgr -n list cluster
inns "$ctl_ns" sacctmgr -i add cluster valex >/dev/null
start slurmctld "$ctl_ns" slurmctld -D -f "$SLURM_CONF"
ctld_up() { inns "$ctl_ns" scontrol ping | grep -q UP; }
wait_until slurmctld 60 ctld_up
if [ ${#netns[@]} -gt 0 ]; then
  for i in "${!netns[@]}"; do start "slurmd-n$i" "${netns[$i]%%:*}" slurmd -D -f "$SLURM_CONF" -N "n$i"; done
else
  start slurmd "" slurmd -D -f "$SLURM_CONF"
fi
count=$(( ${#netns[@]} > 0 ? ${#netns[@]} : 1 ))
all_idle() { [ "$(inns "$ctl_ns" sinfo -h -t idle -o %D)" = "$count" ]; }
wait_until "slurmd ($count nodes idle)" 60 all_idle
trap - ERR
echo "export SLURM_CONF=$SLURM_CONF"
