#include "worker/device_inputs.h"

#include "common/error.h"  // GDLAM_ASSERT
#include "model/device.h"  // ToDevice

namespace gdlam::worker {

using model::ToDevice;

torch::Tensor NormalizeFrames(const torch::Tensor& rgb, pb::DataConfig::Normalize normalize) {
  GDLAM_ASSERT(rgb.dim() == 4 && rgb.size(3) == 3 && rgb.scalar_type() == torch::kByte, "NormalizeFrames: {} of {}",
               c10::str(rgb.sizes()), c10::toString(rgb.scalar_type()));
  // Per channel, a multiply by a float scalar, then an add (no fused multiply-add):
  // NormalizeFrame's two roundings. Scalars, not tensors: a small host tensor copied to the GPU
  // would wait for the stream.
  auto x = rgb.to(torch::kFloat);
  for (int c = 0; c < 3; ++c) {
    float scale, shift;
    data::FrameScaleShift(normalize, c, &scale, &shift);
    x.select(3, c).mul_(scale).add_(shift);
  }
  return x.permute({0, 3, 1, 2}).contiguous();
}

DeviceBatch SendBatch(const data::Batch& b, int64_t tokens, int64_t dim, pb::DataConfig::Normalize normalize,
                      torch::Device device) {
  const int64_t B = b.size, H = b.height, W = b.width;
  DeviceBatch out;
  const auto frames = [&](const std::vector<float>& x, const std::vector<uint8_t>& rgb) {
    if (!rgb.empty())
      return NormalizeFrames(ToDevice(torch::from_blob(const_cast<uint8_t*>(rgb.data()), {B, H, W, 3}, torch::kByte), device),
                             normalize);
    return ToDevice(torch::from_blob(const_cast<float*>(x.data()), {B, 3, H, W}, torch::kFloat), device);
  };
  out.x_t = frames(b.x_t, b.rgb_t);
  out.x_t1 = frames(b.x_t1, b.rgb_t1);
  const auto cached = [&](const std::vector<float>& u, const std::vector<uint16_t>& bits) {
    if (!bits.empty())  // float16 -> float32 is exact: HalfToFloat's values
      return ToDevice(torch::from_blob(const_cast<uint16_t*>(bits.data()), {B, tokens, dim}, torch::kShort), device)
          .view(torch::kHalf)
          .to(torch::kFloat);
    return ToDevice(torch::from_blob(const_cast<float*>(u.data()), {B, tokens, dim}, torch::kFloat), device);
  };
  if (!b.u_t.empty() || !b.h_t.empty()) {
    out.u_t = cached(b.u_t, b.h_t);
    out.u_t1 = cached(b.u_t1, b.h_t1);
  }
  return out;
}

}  // namespace gdlam::worker
