# Hosts on one machine for the multi-host tests: Linux network namespaces joined by veth pairs to
# a bridge, one address each in 198.18.0.0/15 (the range RFC 2544 reserves for such tests), and
# an Open MPI launch agent (agent.sh) that enters a host's namespace where a cluster uses ssh.
# Open MPI then starts one daemon per host and sees each as a node of its own: TCP between
# hosts, shared memory only within one. Needs root and iproute2. Source it, then:
#   hosts_up N                        # N hosts; hosts_down runs on exit, whatever happens
#   mpirun "${hosts_mpirun[@]}" ...   # the hostfile, the agent, TCP on the test network only
# Host i is namespace ${hosts_prefix}h$i at ${hosts_ip[i]}; this machine is .254 on the bridge.
# The file system stays shared (one disk), as a cluster's run directory must be.

hosts_dir=$(dirname "$(readlink -f "${BASH_SOURCE[0]}")")
hosts_prefix="" hosts_net="" hosts_n=0
hosts_ip=() hosts_mpirun=()

hosts_up() {
  local n=$1 i ns
  # Without root there are no namespaces to make: exit 77, which CTest reports as a skip.
  [ "$(id -u)" -eq 0 ] || { echo "SKIP: the hosts need root (network namespaces)"; exit 77; }
  command -v ip > /dev/null || { echo "hosts_up: needs iproute2 (ip)" >&2; return 1; }
  hosts_prefix="gd$(($$ % 100000))"
  # A /24 of 198.18.0.0/15 no interface here uses yet.
  for hosts_net in $(seq $(($$ % 200 + 1)) 254) $(seq 1 $(($$ % 200))); do
    ip -4 -o addr show | grep -q " 198\.18\.$hosts_net\." || break
  done
  trap hosts_down EXIT
  ip link add "${hosts_prefix}br" type bridge
  ip addr add "198.18.$hosts_net.254/24" dev "${hosts_prefix}br"
  ip link set "${hosts_prefix}br" up
  : > "$work/hostfile"
  : > "$work/hosts.map"
  for i in $(seq 1 "$n"); do
    ns=${hosts_prefix}h$i
    hosts_ip[i]=198.18.$hosts_net.$i
    ip netns add "$ns"
    ip link add "${hosts_prefix}v$i" type veth peer name eth0 netns "$ns"
    ip link set "${hosts_prefix}v$i" master "${hosts_prefix}br" up
    ip -n "$ns" addr add "${hosts_ip[i]}/24" dev eth0
    ip -n "$ns" link set eth0 up
    ip -n "$ns" link set lo up
    echo "${hosts_ip[i]} slots=64" >> "$work/hostfile"
    echo "${hosts_ip[i]} $ns" >> "$work/hosts.map"
  done
  hosts_n=$n
  export GDLAM_HOSTS_MAP=$work/hosts.map GDLAM_HOSTS_LOG=$work/hosts.log
  : > "$GDLAM_HOSTS_LOG"
  hosts_mpirun=(--hostfile "$work/hostfile" --mca plm_rsh_agent "$hosts_dir/agent.sh"
                --mca oob_tcp_if_include "198.18.$hosts_net.0/24" --mca btl_tcp_if_include "198.18.$hosts_net.0/24")
  echo "hosts: $n namespace host(s) ${hosts_ip[*]} on ${hosts_prefix}br"
}

# Every process in the hosts killed, the namespaces and the bridge removed (idempotent).
hosts_down() {
  local i ns
  [ -n "$hosts_prefix" ] || return 0
  for i in $(seq 1 "$hosts_n"); do
    ns=${hosts_prefix}h$i
    ip netns pids "$ns" 2> /dev/null | xargs -r kill -9 2> /dev/null || true
    ip netns del "$ns" 2> /dev/null || true
  done
  ip link del "${hosts_prefix}br" 2> /dev/null || true
  hosts_prefix=""
}

# Host i's processes killed: the host is lost.
hosts_kill() { ip netns pids "${hosts_prefix}h$1" | xargs -r kill -9 2> /dev/null || true; }  # (one may have just exited)
