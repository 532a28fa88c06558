# Shared start of the MPI integration scripts (train_tests.sh, eval_tests.sh), sourced after
# they read their arguments: a fresh WORK directory, the mpirun flags this host needs, fail().
rm -rf "$work" && mkdir -p "$work"
cd "$work"
export OMPI_MCA_coll_libnbc_iallreduce_algorithm=1  # as scripts/launch.sh
flags=(--oversubscribe --bind-to none)
[ "$(id -u)" -eq 0 ] && flags+=(--allow-run-as-root)
fail() { echo "FAIL: $*" >&2; exit 1; }
