gdlam_library(gdlam_data
  SOURCES episode_store.cpp dataset_writer.cpp synth_world.cpp net_action.cpp
          pair_loader.cpp video_ingest.cpp feature_cache.cpp ingest_sink.cpp ingest_robomimic.cpp ingest_rlds.cpp
          ingest_lerobot.cpp pair_index.cpp mixture.cpp
  DEPS gdlam_common gdlam_proto gdlam_sharding gdlam_opencv HDF5::HDF5 ZLIB::ZLIB Threads::Threads)
