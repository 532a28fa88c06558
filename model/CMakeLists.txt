gdlam_library(gdlam_model
  SOURCES layers.cpp checkpointing.cpp tokenizer.cpp delta_encoder.cpp grouped_encoder.cpp spatial_gate.cpp grouped_predictor.cpp
          pixel_decoder.cpp lpips.cpp losses.cpp gdlam_model.cpp vector_quantizer.cpp space_time.cpp univla_lam.cpp dreamdojo_lam.cpp moto_lam.cpp nsvq.cpp lapa_lam.cpp family.cpp flops.cpp profile.cpp weight_decay.cpp device.cpp precision.cpp
  DEPS gdlam_common gdlam_proto gdlam_config)
gdlam_use_torch(gdlam_model)
