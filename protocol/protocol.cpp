#include "protocol/protocol.h"

#include <mpi.h>
#include <unistd.h>

#include <vector>

#include "protocol/mpi_check.h"  // MPI_CHECK

namespace gdlam::protocol {

void SendProto(const google::protobuf::Message& m, int dest, int tag) {
  const std::string bytes = m.SerializeAsString();
  MPI_CHECK(MPI_Send(bytes.data(), int(bytes.size()), MPI_BYTE, dest, tag, MPI_COMM_WORLD));
}

namespace {
void ReceiveProbed(google::protobuf::Message* m, const MPI_Status& st) {
  int n = 0;
  MPI_CHECK(MPI_Get_count(&st, MPI_BYTE, &n));
  std::vector<char> buf(size_t(std::max(n, 1)));
  MPI_CHECK(MPI_Recv(buf.data(), n, MPI_BYTE, st.MPI_SOURCE, st.MPI_TAG, MPI_COMM_WORLD, MPI_STATUS_IGNORE));
  GDLAM_ASSERT(m->ParseFromArray(buf.data(), n), "message from rank {} with tag {} does not parse", st.MPI_SOURCE, st.MPI_TAG);
}
}  // namespace

bool TryRecvProto(google::protobuf::Message* m, int source, int tag) {
  int flag = 0;
  MPI_Status st;
  MPI_CHECK(MPI_Iprobe(source, tag, MPI_COMM_WORLD, &flag, &st));
  if (!flag) return false;
  ReceiveProbed(m, st);
  return true;
}

void RecvProto(google::protobuf::Message* m, int source, int tag, int sleep_us) {
  while (!TryRecvProto(m, source, tag)) ::usleep(useconds_t(sleep_us));
}

void BroadcastProto(google::protobuf::Message* m) {
  int rank = 0;
  MPI_CHECK(MPI_Comm_rank(MPI_COMM_WORLD, &rank));
  std::string bytes = rank == 0 ? m->SerializeAsString() : std::string();
  int n = int(bytes.size());
  MPI_CHECK(MPI_Bcast(&n, 1, MPI_INT, 0, MPI_COMM_WORLD));
  bytes.resize(size_t(n));
  MPI_CHECK(MPI_Bcast(bytes.data(), n, MPI_BYTE, 0, MPI_COMM_WORLD));
  if (rank != 0) GDLAM_ASSERT(m->ParseFromString(bytes), "broadcast message does not parse");
}

}  // namespace gdlam::protocol
