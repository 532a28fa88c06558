gdlam_library(gdlam_sharding SOURCES sample_order.cpp shard_layout.cpp DEPS gdlam_common)
