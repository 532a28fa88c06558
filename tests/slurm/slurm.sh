# A Slurm cluster of one node on this machine for the Slurm test: munged, slurmctld and slurmd
# from Debian's packages, with every file (key, sockets, state, logs, config) under $work and
# free ports, so that nothing of the machine's own configuration is read or changed. Needs root.
# Source it, then:
#   slurm_up            # the daemons up and the node idle; slurm_down runs on exit
#   sbatch ...          # SLURM_CONF points at this cluster
# The node has this machine's name and cores; jobs may overcommit them (--overcommit).

slurm_pids=()

slurm_up() {
  local dir=$work/slurm port1 port2 node cpus
  # Without root the daemons cannot run as the test configures them: exit 77, a CTest skip.
  [ "$(id -u)" -eq 0 ] || { echo "SKIP: the Slurm daemons need root"; exit 77; }
  for b in munged slurmctld slurmd sbatch scontrol; do
    command -v $b > /dev/null || { echo "slurm_up: $b not found (scripts/setup.sh installs slurmctld, slurmd, slurm-client, munge)" >&2; return 1; }
  done
  mkdir -p "$dir"/{state,spool,log}
  trap slurm_down EXIT
  dd if=/dev/urandom of="$dir/munge.key" bs=1024 count=1 2> /dev/null
  chmod 600 "$dir/munge.key"
  munged --force --socket="$dir/munge.sock" --key-file="$dir/munge.key" --pid-file="$dir/munged.pid" \
    --log-file="$dir/log/munged.log" --seed-file="$dir/munged.seed"
  slurm_pids+=("$(cat "$dir/munged.pid")")
  # Two free ports (the kernel's choice, released just before the daemons bind them).
  read -r port1 port2 < <(python3 -c 'import socket
s = [socket.socket() for _ in range(2)]
for x in s: x.bind(("127.0.0.1", 0))
print(*[x.getsockname()[1] for x in s])')
  node=$(hostname) cpus=$(nproc)
  cat > "$dir/slurm.conf" <<EOF
ClusterName=gdlamtest
SlurmctldHost=$node(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$dir/munge.sock
CredType=cred/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldPort=$port1
SlurmdPort=$port2
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
MpiDefault=none
MinJobAge=600
NodeName=$node NodeAddr=127.0.0.1 CPUs=$cpus State=UNKNOWN
PartitionName=test Nodes=$node Default=YES MaxTime=INFINITE State=UP
EOF
  export SLURM_CONF=$dir/slurm.conf
  slurmctld -D -f "$SLURM_CONF" > "$dir/log/slurmctld.out" 2>&1 &
  slurm_pids+=($!)
  slurmd -D -f "$SLURM_CONF" > "$dir/log/slurmd.out" 2>&1 &
  slurm_pids+=($!)
  for _ in $(seq 300); do  # "idle" exactly: "idle*" is a node that does not respond
    sinfo -h -o %t 2> /dev/null | grep -qx idle && { echo "slurm: 1 node ($node, $cpus CPUs) idle; SLURM_CONF=$SLURM_CONF"; return 0; }
    sleep 0.2
  done
  echo "slurm_up: the node did not come up: $(tail -n 3 "$dir"/log/*.log "$dir"/log/*.out 2> /dev/null)" >&2
  return 1
}

# Every job cancelled, the daemons stopped (idempotent).
slurm_down() {
  [ ${#slurm_pids[@]} -gt 0 ] || return 0
  scancel --user=root 2> /dev/null || true
  kill "${slurm_pids[@]}" 2> /dev/null || true
  sleep 0.5
  kill -9 "${slurm_pids[@]}" 2> /dev/null || true
  slurm_pids=()
}

# The state of job $1 (PENDING, RUNNING, COMPLETED, ...).
slurm_state() { scontrol show job "$1" 2> /dev/null | grep -o 'JobState=[A-Z_]*' | cut -d= -f2; }
