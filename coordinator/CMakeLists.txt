gdlam_library(gdlam_coordinator SOURCES schedule.cpp metrics_log.cpp coordinator.cpp
  DEPS gdlam_protocol gdlam_checkpoints gdlam_config gdlam_sharding gdlam_common gdlam_proto)
gdlam_use_torch(gdlam_coordinator)
