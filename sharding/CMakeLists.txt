gdlam_library(gdlam_sharding SOURCES sample_order.cpp shard_layout.cpp issue_order.cpp DEPS gdlam_common)
