gdlam_library(gdlam_sharding SOURCES sample_order.cpp DEPS gdlam_common)
