// MPI_CHECK(call): a failing MPI call is reported with the call, file and line, then the job is
// aborted (llm.c's mpiCheck): an MPI error leaves no state worth continuing from.
#pragma once

#include <mpi.h>

#include <cstdio>

#include "common/error.h"  // GDLAM_ASSERT

#define MPI_CHECK(call)                                                                   \
  do {                                                                                    \
    const int mpi_rc_ = (call);                                                           \
    if (mpi_rc_ != MPI_SUCCESS) {                                                         \
      char mpi_msg_[MPI_MAX_ERROR_STRING];                                                \
      int mpi_len_ = 0;                                                                   \
      MPI_Error_string(mpi_rc_, mpi_msg_, &mpi_len_);                                     \
      std::fprintf(stderr, "gdlam: MPI error in %s at %s:%d: %s\n", #call, __FILE__, __LINE__, mpi_msg_); \
      MPI_Abort(MPI_COMM_WORLD, 4);                                                       \
    }                                                                                     \
  } while (0)
