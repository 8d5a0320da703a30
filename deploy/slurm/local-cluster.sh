#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, from Debian's packages, to run valex.sbatch the way
# a cluster's user would: munged, MariaDB + slurmdbd (sacct reads the accounting database),
# slurmctld and slurmd, each started directly (no systemd; proctrack/linuxproc, no cgroups).
# Configs, state, sockets and logs live in DIR; nothing under /etc is touched.
#   deploy/slurm/local-cluster.sh install        # apt-get install the packages (root)
#   deploy/slurm/local-cluster.sh up DIR         # then: export SLURM_CONF=DIR/slurm.conf
#   deploy/slurm/local-cluster.sh down DIR       # stops the daemons started by `up DIR`
# Ports (SLURM_PORT_BASE, default 16817): slurmctld +0, slurmd +1, slurmdbd +2, MariaDB +3, all
# on this host only. bench/slurm.py brings a cluster up, runs the job and takes it down.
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
  local name=$1; shift
  setsid "$@" >"$dir/log/$name.out" 2>&1 </dev/null &
  echo "$! $name" >>"$dir/pids"
}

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
mkdir -p "$dir"/{log,munge,ctld,slurmd,mysql}
chmod 0700 "$dir/munge"
trap 'echo "error: bringing the cluster up failed; stopping what started" >&2; down' ERR

# munge: the credentials every Slurm message carries; its own key and socket here.
mungekey --create --keyfile="$dir/munge/munge.key" --force
start munged munged --foreground --force --socket="$dir/munge/socket" --key-file="$dir/munge/munge.key" \
  --pid-file="$dir/munge/munged.pid" --seed-file="$dir/munge/seed" --log-file="$dir/log/munged.log"
wait_until munged 20 munge --socket="$dir/munge/socket" -n

# MariaDB for slurmdbd: a private data folder, TCP on loopback only, a password made here.
pass=$(openssl rand -hex 16)
mariadb-install-db --no-defaults --datadir="$dir/mysql" --user=root --auth-root-authentication-method=socket \
  --skip-test-db >"$dir/log/mariadb-install.log" 2>&1
start mariadbd mariadbd --no-defaults --datadir="$dir/mysql" --user=root --socket="$dir/mysql.sock" \
  --port=$((base + 3)) --bind-address=127.0.0.1 --skip-name-resolve --pid-file="$dir/mysql.pid" \
  --innodb-buffer-pool-size=32M --log-error="$dir/log/mariadb.log"
sql() { mariadb --no-defaults --socket="$dir/mysql.sock" -uroot -e "$1"; }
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
SlurmctldHost=$node
SlurmctldPort=$base
SlurmdPort=$((base + 1))
$auth
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$dir/ctld
SlurmdSpoolDir=$dir/slurmd
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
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
NodeName=$node CPUs=$(nproc) State=UNKNOWN
PartitionName=main Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF

start slurmdbd slurmdbd -D
wait_until slurmdbd 60 sacctmgr -n list cluster
sacctmgr -i add cluster valex >/dev/null
start slurmctld slurmctld -D -f "$SLURM_CONF"
ctld_up() { scontrol ping | grep -q UP; }
wait_until slurmctld 60 ctld_up
start slurmd slurmd -D -f "$SLURM_CONF"
node_idle() { [ "$(sinfo -h -n "$node" -o %T)" = idle ]; }
wait_until "slurmd (node $node idle)" 60 node_idle
trap - ERR
echo "export SLURM_CONF=$SLURM_CONF"
