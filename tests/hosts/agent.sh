#!/usr/bin/env bash
# Open MPI's launch agent for the namespace hosts of hosts.sh (plm_rsh_agent), in place of ssh:
#   agent.sh [ssh options] HOST COMMAND...
# runs COMMAND through a shell inside HOST's network namespace ($GDLAM_HOSTS_MAP: "address
# namespace" lines) and a UTS namespace whose hostname is the namespace's name, with this
# process's environment, as ssh would run it on that host. The hostname matters: Open MPI names
# its shared-memory segments after it, and two hosts called alike would map the same segment.
set -euo pipefail
while [[ $# -gt 0 && $1 == -* ]]; do shift; done
host=$1
shift
ns=$(awk -v h="$host" '$1 == h { print $2 }' "${GDLAM_HOSTS_MAP:?no GDLAM_HOSTS_MAP}")
[ -n "$ns" ] || { echo "agent.sh: host $host is not in $GDLAM_HOSTS_MAP" >&2; exit 255; }
[ -z "${GDLAM_HOSTS_LOG:-}" ] || echo "$host $ns" >> "$GDLAM_HOSTS_LOG"
exec ip netns exec "$ns" unshare --uts /bin/sh -c "hostname $ns && exec $*"
