// The spatio-temporal transformer pieces the Genie-style baselines share (UniVLA's and DreamDojo's
// latent_action_model blocks.py: SpatioTemporalTransformer, SpatioTransformer): a pre-norm
// block with spatial and temporal attention, 1-D sinusoidal positions, and the LN - Linear - LN
// input projection.
#pragma once

#include <torch/torch.h>

#include "model/layers.h"  // Attention, Mlp

namespace gdlam::model {

/// Pre-norm block over tokens [B, T, S, W]: spatial self-attention within each frame, then (when
/// `temporal`, for T = 2 only) attention across the frames at each position, causal (frame t sees
/// itself, frame t+1 both: UniVLA's encoder) or not (DreamDojo's), then the MLP.
class SpaceTimeBlockImpl : public torch::nn::Module {
 public:
  SpaceTimeBlockImpl(int64_t width, int64_t heads, bool temporal, bool causal = true);
  /// `spatial_weights` (optional): receives the spatial attention's weights [B * T, H, S, S].
  torch::Tensor forward(torch::Tensor x, torch::Tensor* spatial_weights = nullptr);
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr}, norm3{nullptr};
  Attention spatial{nullptr}, temporal{nullptr};
  Mlp mlp{nullptr};
  bool causal = true;
};
TORCH_MODULE(SpaceTimeBlock);

/// 1-D sinusoidal positions [len, dim]: sin at even channels, cos at odd, periods up to 10^4
/// (UniVLA's PositionalEncoding, over the query-then-patch index of a frame).
torch::Tensor Sinusoidal1d(int64_t len, int64_t dim);

/// LayerNorm(in) - Linear(in, width) - LayerNorm(width): the transformers' input projection.
torch::nn::Sequential InProjection(int64_t in, int64_t width);

/// Frames [B, 3, H, W] -> patches [B, (H/p)(W/p), p * p * 3], each patch's pixels in (row, column,
/// channel) order (DreamDojo's patchify); and back.
torch::Tensor Patchify(const torch::Tensor& x, int64_t p);
torch::Tensor Unpatchify(const torch::Tensor& patches, int64_t p, int64_t height, int64_t width);

/// Frames in the loader's normalisation <-> [0, 1] (the pixel families' space: DreamDojo, LAPA);
/// `imagenet`: data.normalize is IMAGENET, else the frames are in [0, 1] already.
torch::Tensor ToUnitPixels(const torch::Tensor& x, bool imagenet);
torch::Tensor FromUnitPixels(const torch::Tensor& x, bool imagenet);

}  // namespace gdlam::model
