find_package(MPI REQUIRED COMPONENTS C)
gdlam_library(gdlam_worker
  SOURCES communicator.cpp device_inputs.cpp nccl_reducer.cpp adamw.cpp sharded_adamw.cpp grad_buckets.cpp trainer.cpp worker_main.cpp precompute.cpp
  DEPS gdlam_protocol gdlam_model gdlam_data gdlam_sharding gdlam_checkpoints gdlam_common gdlam_proto MPI::MPI_C)
gdlam_use_torch(gdlam_worker)
