# Schemas (DESIGN 3): config, dataset metadata. Generated code is its own library.
set(PROTOS options.proto config.proto messages.proto checkpoint.proto event.proto tf_example.proto)
protobuf_generate_cpp(PROTO_SRCS PROTO_HDRS ${PROTOS})
add_library(gdlam_proto STATIC ${PROTO_SRCS} ${PROTO_HDRS})
# Generated headers are included as "proto/config.pb.h".
target_include_directories(gdlam_proto SYSTEM PUBLIC ${CMAKE_BINARY_DIR} ${CMAKE_CURRENT_BINARY_DIR})
target_link_libraries(gdlam_proto PUBLIC protobuf::libprotobuf)
add_library(gdlam::proto ALIAS gdlam_proto)
