# Where the coordinator and the workers meet (DESIGN 2): the run's arguments, the message tags,
# protobuf messages over MPI, and MPI_CHECK. No LibTorch: the coordinator needs no model to talk.
find_package(MPI REQUIRED COMPONENTS C)
gdlam_library(gdlam_protocol SOURCES protocol.cpp DEPS gdlam_common gdlam_proto MPI::MPI_C)
