// A batch's inputs as the worker's device receives them (DESIGN 2, "A fed GPU"): a CUDA worker's
// loader keeps the frames as stored, uint8 RGB, and a float16 cache's tokens as their bits
// (data::LoaderOptions::raw_inputs), so a quarter (a half) of the float bytes cross to the GPU,
// through pinned memory and without a host wait; the device then makes the floats the model
// reads, the same floats the loader makes for a CPU worker (data::NormalizeFrame, HalfToFloat).
#pragma once

#include <torch/torch.h>

#include "data/pair_loader.h"  // Batch
#include "proto/config.pb.h"    // pb::DataConfig

namespace gdlam::worker {

/// uint8 RGB frames [N, H, W, 3] -> planar floats [N, 3, H, W] under `normalize`, on their device,
/// bit for bit data::NormalizeFrame's floats.
torch::Tensor NormalizeFrames(const torch::Tensor& rgb, pb::DataConfig::Normalize normalize);

/// The model's inputs of one batch on `device`: x_t, x_t1 [B, 3, H, W] and, when the batch has
/// cached tokens, u_t, u_t1 [B, tokens, dim], all float32; from a raw batch or a float one.
struct DeviceBatch {
  torch::Tensor x_t, x_t1, u_t, u_t1;
};
DeviceBatch SendBatch(const data::Batch& b, int64_t tokens, int64_t dim, pb::DataConfig::Normalize normalize,
                      torch::Device device);

}  // namespace gdlam::worker
