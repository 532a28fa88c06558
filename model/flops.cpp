#include "model/flops.h"

#include <cmath>

namespace gdlam::model {

namespace {
double Linear(double tokens, double in, double out) { return 2 * tokens * in * out; }
double AttnCore(double lq, double lk, double width) { return 4 * lq * lk * width; }  // QK^T and AV
double Conv(double h, double w, double cin, double cout, double k) { return 2 * h * w * cin * cout * k * k; }
}  // namespace

std::map<std::string, double> AnalyticForwardFlops(const GdlamModelImpl& m) {
  const auto& a = m.arch();
  const auto& mc = m.cfg_.model();
  const double P = double(a.grid() * a.grid()), D = double(a.hidden), d = double(mc.latent_dim()),
               N = double(mc.num_groups()), T = double(mc.tokens_per_group()), p = double(a.patch);
  std::map<std::string, double> f;

  // Tokenizer, two frames.
  double tok = Linear(P, 3 * p * p, D);  // patch embedding as a per-patch linear map
  if (a.kind == pb::TokenizerConfig::DINOV2) {
    const double L = 1 + double(a.registers) + P;
    double hidden = double(int64_t(D * a.mlp_ratio));
    for (int64_t i = 0; i < a.layers; ++i) {
      tok += 4 * Linear(L, D, D) + AttnCore(L, L, D);
      if (a.swiglu) {
        const double h = double((int64_t(hidden * 2.0 / 3.0) + 7) / 8 * 8);
        tok += Linear(L, D, 2 * h) + Linear(L, h, D);
      } else {
        tok += Linear(L, D, hidden) + Linear(L, hidden, D);
      }
    }
  }
  f["tokenizer"] = 2 * tok;

  // Delta encoder and compressor, two frames.
  const auto& de = mc.delta_encoder();
  const double hd = double(int64_t(D * de.mlp_ratio()));
  double delta = 0;
  for (int i = 0; i < de.depth(); ++i)
    delta += 2 * (4 * Linear(P, D, D) + AttnCore(P, P, D)) + Linear(P, D, hd) + Linear(P, hd, D);
  delta += Linear(P, D, 2 * D);                                          // FiLM
  delta += 4 * Linear(P, D, D) + AttnCore(P, P, D) + Conv(std::sqrt(P), std::sqrt(P), D, d, 3);  // compressor
  f["delta_encoder"] = 2 * delta;

  // Grouped encoder: N*tau queries over a memory of 2P tokens.
  const auto& ge = mc.grouped_encoder();
  const double W = double(ge.width()), Q = N * T, hg = double(int64_t(W * ge.mlp_ratio()));
  double enc = Linear(2 * P, d, W);
  for (int i = 0; i < ge.depth(); ++i)
    enc += 4 * Linear(Q, W, W) + AttnCore(Q, Q, W)                              // SA among queries
           + 2 * Linear(Q, W, W) + 2 * Linear(2 * P, W, W) + AttnCore(Q, 2 * P, W)  // CA into memory
           + Linear(Q, W, hg) + Linear(Q, hg, W);
  enc += mc.ablation().shared_bottleneck() ? Linear(1, Q * W, Q * 2 * d) : N * Linear(T, W, 2 * d);
  f["grouped_encoder"] = enc;

  // Predictor.
  const auto& pr = mc.predictor();
  const double Wp = double(pr.width()), hp = double(int64_t(Wp * pr.mlp_ratio())), h = double(pr.gate_hidden()),
               g2 = double(pr.gate_grid() * pr.gate_grid());
  double pred = Linear(P, d, Wp) + Linear(1, N * T * d, Wp);
  if (!mc.ablation().uniform_gate()) pred += N * (Linear(1, d, h) + Linear(1, h, h) + Linear(1, h, g2));
  for (int i = 0; i < pr.depth(); ++i) {
    pred += Linear(1, Wp, 6 * Wp) + 4 * Linear(P, Wp, Wp) + AttnCore(P, P, Wp);
    if (T == 1) {
      pred += N * (Linear(1, d, Wp) + Linear(1, Wp, Wp));  // out(V_g a_g), broadcast over tokens
      pred += Linear(P, N, Wp);  // the gated sum over groups, a [P, N] @ [N, W] product
    } else {
      pred += Linear(P, Wp, Wp) + 2 * N * Linear(T, d, Wp) + N * AttnCore(P, T, Wp) + N * Linear(P, Wp, Wp);
    }
    pred += N * Linear(1, d, 2 * Wp) + Linear(P, Wp, hp) + Linear(P, hp, Wp);
  }
  pred += Linear(P, Wp, d);
  f["predictor"] = pred;

  // Pixel decoder, for the anchor and the future frame.
  const double C = double(mc.pixel_decoder().width()), G = std::sqrt(P);
  f["pixel_decoder"] = 2 * (Linear(P, d, C) + 2 * Conv(G, G, C, C, 3) + Linear(P, C, p * p * 3));

  // LPIPS (VGG-16 convolutions on the decoded and the true future frame), when it is on.
  if (m.has_lpips()) {
    const double side = double(a.image_size);
    const int widths[5][3] = {{64, 64, 0}, {128, 128, 0}, {256, 256, 256}, {512, 512, 512}, {512, 512, 512}};
    double lp = 0, cin = 3;
    for (int s = 0; s < 5; ++s) {
      const double r = side / double(1 << s);
      for (int c : widths[s])
        if (c > 0) lp += Conv(r, r, cin, c, 3), cin = c;
      lp += Linear(r * r, cin, 1);
    }
    f["lpips"] = 2 * lp;
  }
  return f;
}

}  // namespace gdlam::model
