#include "eval/diagnose.h"

#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <algorithm>
#include <cstdio>
#include <map>
#include <nlohmann/json.hpp>
#include <numeric>
#include <random>

#include "common/atomic_file.h"     // WriteFileAtomic
#include "common/error.h"           // GDLAM_CHECK
#include "common/threads.h"         // ChooseThreads
#include "data/pair_loader.h"       // PairIndex, FillPairs
#include "eval/checkpoint_model.h"  // LoadCheckpointModel
#include "eval/device_reads.h"      // DeviceReads
#include "eval/encode.h"            // CheckDataMatchesModel
#include "eval/linear_probe.h"      // LinearProbe, Nmse
#include "model/device.h"           // ParseDeviceFlag
#include "model/gdlam_model.h"      // GdlamModelImpl
#include "model/losses.h"           // LossMx, LossGs, LossGe, LossOrth, LossLatentMse, LossLatentCos

namespace gdlam::eval {

namespace {

using json = nlohmann::json;

torch::Tensor PerPairMse(const torch::Tensor& a, const torch::Tensor& b) {
  return (a - b).pow(2).flatten(1).mean(1);  // [B]
}

// Running sums of per-pair values, reported as means over the pairs; they land through `reads`.
struct Sums {
  DeviceReads* reads = nullptr;
  std::map<std::string, double> v;  // a map: `reads` holds pointers to its values
  double n = 0;
  void Add(const std::string& k, const torch::Tensor& per_pair) { reads->AddTo(&v[k], per_pair.sum()); }
  double Mean(const std::string& k) const { return v.at(k) / n; }
};

// Per-sample gradient on the code a, its component along the sphere (a is unit per token, so
// only that part moves it), as the norm per group averaged over samples and groups. Losses are
// batch means, so the per-sample gradient is B times the batch one.
torch::Tensor TangentNorm(const torch::Tensor& g, const torch::Tensor& a) {
  const auto t = g - (g * a).sum(-1, true) * a;
  return t.pow(2).sum({2, 3}).sqrt().mean(1) * double(a.size(0));  // [B]
}

// How much of the action a linear probe (Appendix B's) reads from features [n, C]: the first
// three quarters of the pairs fit it, the rest score it. Per action dimension and overall.
json ProbeFeatures(const std::vector<float>& rows, const std::vector<float>& act, int64_t n, int64_t A) {
  const int64_t C = int64_t(rows.size()) / n, n_fit = n * 3 / 4;
  using RowMajor = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  const Matrix z = Eigen::Map<const RowMajor>(rows.data(), n, C).cast<double>();
  const Matrix a = Eigen::Map<const RowMajor>(act.data(), n, A).cast<double>();
  const Matrix zf = z.topRows(n_fit), af = a.topRows(n_fit), zt = z.bottomRows(n - n_fit), at = a.bottomRows(n - n_fit);
  const auto probe = LinearProbe::Fit(zf, af);
  const Matrix err = probe.Predict(zt) - at;
  json per_dim = json::array();
  for (int64_t k = 0; k < A; ++k) {
    const double var = (at.col(k).array() - at.col(k).mean()).square().mean();
    per_dim.push_back(var > 0 ? err.col(k).squaredNorm() / double(n - n_fit) / var : 0.0);
  }
  return {{"nmse", Nmse(probe, zt, at)}, {"nmse_per_dim", per_dim}, {"components", probe.num_components()}};
}

}  // namespace

int RunDiagnose(const DiagnoseArgs& args) {
  LoadedModel m = LoadCheckpointModel(args.checkpoint, args.weights, args.overrides);
  const torch::Device device = model::ParseDeviceFlag(args.device);
  m.model->to(device);  // loaded on the CPU; frames and actions are made there and moved
  // Diagnose reads GDLAM's own parts (the compressed tokens, the predictor, the pixel decoder).
  auto* gdlam = dynamic_cast<model::GdlamModelImpl*>(m.model.get());
  GDLAM_CHECK(gdlam != nullptr, "{}: diagnose reads GDLAM's parts; this checkpoint is a {} model (use gdlam eval)",
              m.dir, m.model->family());
  model::GdlamModelImpl& gm = *gdlam;
  torch::set_num_threads(ChooseThreads(m.cfg.eval().threads(), 1).threads);
  const auto store = data::EpisodeStore::Open(args.data);
  CheckDataMatchesModel(*store, m);
  const data::PairIndex index(*store, m.cfg.data().stride());
  GDLAM_CHECK(index.size() >= 2, "{}: {} pair(s) at stride {}: the diagnosis needs at least 2", args.data, index.size(),
              m.cfg.data().stride());
  GDLAM_CHECK(args.pairs >= 2, "--pairs {}: at least 2", args.pairs);
  std::vector<uint64_t> ids(index.size());
  std::iota(ids.begin(), ids.end(), 0);
  std::mt19937_64 rng(m.cfg.eval().seed());
  std::shuffle(ids.begin(), ids.end(), rng);  // pairs from every episode; partners from other episodes
  ids.resize(std::min<size_t>(ids.size(), size_t(args.pairs)));
  const int batch = std::max(2, args.batch_size > 0 ? args.batch_size : m.cfg.eval().batch_size());
  const int64_t N = m.cfg.model().num_groups();

  torch::NoGradGuard no_grad;
  DeviceReads reads;  // declared first: it holds pointers into what follows
  Sums s;
  s.reads = &reads;
  torch::Tensor c_sum, c_sq, gate_sum, a_sum;
  std::vector<float> f_code, f_tokens, f_frozen, f_action;  // rows per pair, for the probes
  data::Batch b;
  for (size_t begin = 0; begin < ids.size(); begin += size_t(batch)) {
    std::vector<uint64_t> part(ids.begin() + long(begin), ids.begin() + long(std::min(ids.size(), begin + size_t(batch))));
    if (part.size() < 2) break;  // a partner is another pair of the same batch
    data::FillPairs(*store, index, m.cfg.data(), part, &b);
    const int64_t B = b.size;
    auto x_t = model::ToDevice(torch::from_blob(b.x_t.data(), {B, 3, b.height, b.width}, torch::kFloat), device);
    auto x_t1 = model::ToDevice(torch::from_blob(b.x_t1.data(), {B, 3, b.height, b.width}, torch::kFloat), device);
    auto [e_t, e_t1] = gm.EncodeFrames(x_t, x_t1);
    const auto& c_t = e_t.c;
    const auto& c_t1 = e_t1.c;
    const auto lat = gm.grouped_encoder(c_t, c_t1);
    auto a = lat.a;  // eval mode: renorm(mu), [B, N, tau, d]
    if (m.cfg.train().oracle_code() != pb::TrainConfig::OFF) {  // the run was trained on the oracle code
      const auto& v = m.cfg.train().oracle_code() == pb::TrainConfig::ACTION ? b.net_action : b.factors;
      GDLAM_CHECK(!v.empty(), "{}: the checkpoint was trained with train.oracle_code, and the data has no actions or "
                              "factors", args.data);
      const auto vals =
          model::ToDevice(torch::from_blob(const_cast<float*>(v.data()), {B, int64_t(v.size()) / B}, torch::kFloat), device);
      a = model::OracleCode(vals, a.size(1), a.size(2), a.size(3));
    }
    s.Add("code/mu_norm", lat.mu.pow(2).sum({2, 3}).sqrt().mean(1));
    s.Add("code/sigma", (0.5 * lat.logvar).exp().mean({1, 2, 3}));
    const auto other = a.roll(1, 0);                        // each pair gets its neighbour's code
    const auto pred = gm.Predict(c_t, a);
    const auto pred_other = gm.Predict(c_t, other).z;
    s.Add("latent/copy", PerPairMse(c_t, c_t1));
    s.Add("latent/pred", PerPairMse(pred.z, c_t1));
    s.Add("latent/pred_other_code", PerPairMse(pred_other, c_t1));
    s.Add("latent/step", PerPairMse(pred.z, c_t));
    s.Add("latent/action_effect", PerPairMse(pred.z, pred_other));
    for (int64_t g = 0; g < N; ++g) {  // group g's code from the partner, the others kept
      auto mixed = a.clone();
      mixed.select(1, g).copy_(other.select(1, g));
      s.Add("latent/group_effect" + std::to_string(g), PerPairMse(pred.z, gm.Predict(c_t, mixed).z));
    }
    {  // The pull on the code: reconstruction against the regularisers at their final weights.
      torch::AutoGradMode grad_on(true);
      const auto& L = m.cfg.loss();
      auto ag = a.detach().clone().requires_grad_(true);
      const auto p = gm.Predict(c_t, ag);
      auto rec = L.pixel_mse() * (gm.Decode(p.z) - x_t1).pow(2).mean() +
                 L.latent_mse() * model::LossLatentMse(p.z, c_t1) + L.latent_cos() * model::LossLatentCos(p.z, c_t1);
      auto reg = L.lambda_mx().end() * model::LossMx(ag) + L.lambda_gs().end() * model::LossGs(ag) +
                 L.lambda_ge().end() * model::LossGe(p.gates) +
                 L.lambda_orth().end() * model::LossOrth(ag, m.cfg.model().static_group());
      const auto g_rec = torch::autograd::grad({rec}, {ag}, {}, true)[0];
      s.Add("grad/rec", TangentNorm(g_rec, a));
      if (reg.requires_grad()) s.Add("grad/regularisers", TangentNorm(torch::autograd::grad({reg}, {ag})[0], a));
      else s.Add("grad/regularisers", torch::zeros({B}, x_t.options()));
    }
    if (store->action_dim() > 0) {  // where is the action linearly visible: code, compressed tokens, frozen tokens
      reads.AppendTo(&f_code, a);
      reads.AppendTo(&f_tokens, c_t1 - c_t);
      const auto u = gm.Tokenize(torch::cat({x_t, x_t1}, 0));
      reads.AppendTo(&f_frozen, u.narrow(0, B, B) - u.narrow(0, 0, B));
      f_action.insert(f_action.end(), b.net_action.begin(), b.net_action.end());
    }
    const auto dec_t = gm.Decode(c_t), dec_t1 = gm.Decode(c_t1);
    s.Add("pixel/change", PerPairMse(x_t, x_t1));
    s.Add("pixel/anchor", PerPairMse(dec_t, x_t));
    s.Add("pixel/floor", PerPairMse(dec_t1, x_t1));
    s.Add("pixel/copy", PerPairMse(dec_t, x_t1));
    s.Add("pixel/pred", PerPairMse(gm.Decode(pred.z), x_t1));
    s.Add("pixel/pred_other_code", PerPairMse(gm.Decode(pred_other), x_t1));
    s.Add("pixel/decoded_change", PerPairMse(dec_t, dec_t1));
    const auto cs = c_t.sum(0), cq = c_t.pow(2).sum(0), gs = pred.gates.sum(std::vector<int64_t>{0, 2}) / double(pred.gates.size(2));
    c_sum = c_sum.defined() ? c_sum + cs : cs;
    c_sq = c_sq.defined() ? c_sq + cq : cq;
    gate_sum = gate_sum.defined() ? gate_sum + gs : gs;
    const auto as = a.sum(0);
    a_sum = a_sum.defined() ? a_sum + as : as;
    s.n += double(B);
    reads.Flush();  // this batch's values: one copy to the host, no wait
  }
  reads.Wait();  // the one wait for the device (eval/device_reads.h)
  // Variance of the compressed tokens across pairs, per token and channel, averaged: how much
  // the tokens vary between scenes, against how much they change within a pair (latent/copy).
  const auto mean = c_sum / s.n;
  const double c_var = (c_sq / s.n - mean.pow(2)).mean().item<double>();
  const auto gates = (gate_sum / s.n).to(torch::kCPU);
  // The code's spread: for unit vectors 1 - |E[a]|^2 is the total variance (0 = the same code for
  // every pair, 1 = directions with no common mean), per group.
  const auto spread = (1 - (a_sum / s.n).pow(2).sum(-1)).mean(-1).to(torch::kCPU);  // per token of the group, averaged

  json j;
  j["checkpoint"] = m.dir;
  j["data"] = args.data;
  j["pairs"] = s.n;
  for (const auto& [k, v] : s.v) j[k] = v / s.n;
  j["latent/token_variance"] = c_var;
  j["code/spread"] = std::vector<float>(spread.data_ptr<float>(), spread.data_ptr<float>() + spread.numel());
  j["gate_mean"] = std::vector<float>(gates.data_ptr<float>(), gates.data_ptr<float>() + gates.numel());
  const double gap = s.Mean("pixel/copy") - s.Mean("pixel/floor");
  j["pixel/gap_closed"] = gap > 0 ? (s.Mean("pixel/copy") - s.Mean("pixel/pred")) / gap : 0.0;
  j["pixel/gap_closed_by_code"] = gap > 0 ? (s.Mean("pixel/pred_other_code") - s.Mean("pixel/pred")) / gap : 0.0;
  const double lgap = s.Mean("latent/copy");
  j["latent/gap_closed"] = lgap > 0 ? (lgap - s.Mean("latent/pred")) / lgap : 0.0;
  j["latent/gap_closed_by_code"] = lgap > 0 ? (s.Mean("latent/pred_other_code") - s.Mean("latent/pred")) / lgap : 0.0;

  const int64_t A = store->action_dim(), n_rows = int64_t(f_action.size()) / std::max<int64_t>(1, A);
  if (A > 0 && n_rows >= 8) {
    j["probe/code"] = ProbeFeatures(f_code, f_action, n_rows, A);
    j["probe/token_difference"] = ProbeFeatures(f_tokens, f_action, n_rows, A);
    j["probe/frozen_token_difference"] = ProbeFeatures(f_frozen, f_action, n_rows, A);
  }
  std::printf("diagnose: %s on %.0f pairs of %s\n", m.dir.c_str(), s.n, args.data.c_str());
  std::printf("  token space (MSE per channel)    copy %.3e  prediction %.3e  with another pair's code %.3e\n",
              s.Mean("latent/copy"), s.Mean("latent/pred"), s.Mean("latent/pred_other_code"));
  std::printf("    token variance across pairs %.3e; the predictor moves the tokens by %.3e; the code moves the "
              "prediction by %.3e\n", c_var, s.Mean("latent/step"), s.Mean("latent/action_effect"));
  std::printf("    one group's code swapped:");
  for (int64_t g = 0; g < N; ++g) std::printf(" g%lld %.3e", (long long)g, s.Mean("latent/group_effect" + std::to_string(g)));
  std::printf("\n  pixels (MSE)                     x_t vs x_t+1 %.4f  anchor %.4f  floor (decoded true future) %.4f\n",
              s.Mean("pixel/change"), s.Mean("pixel/anchor"), s.Mean("pixel/floor"));
  std::printf("    decoded copy %.4f  prediction %.4f  with another pair's code %.4f  decoded change %.4f\n",
              s.Mean("pixel/copy"), s.Mean("pixel/pred"), s.Mean("pixel/pred_other_code"), s.Mean("pixel/decoded_change"));
  std::printf("  share of the copy-to-truth gap closed: tokens %.3f (by the code %.3f), pixels %.3f (by the code %.3f)\n",
              j["latent/gap_closed"].get<double>(), j["latent/gap_closed_by_code"].get<double>(),
              j["pixel/gap_closed"].get<double>(), j["pixel/gap_closed_by_code"].get<double>());
  std::printf("  gradient on the code (per sample, along the sphere): reconstruction %.3e, regularisers %.3e "
              "(lambda_mx, gs, ge, orth at their final weights)\n", s.Mean("grad/rec"), s.Mean("grad/regularisers"));
  std::printf("  code: spread per group (1 - |E a|^2; 0 = one code for all pairs)");
  for (int64_t g = 0; g < N; ++g) std::printf(" %.3f", spread[g].item<double>());
  std::printf("; |mu| %.3f, sigma %.3f\n", s.Mean("code/mu_norm"), s.Mean("code/sigma"));
  if (j.contains("probe/code")) {
    std::printf("  linear probe NMSE of the action (fit on 3/4 of the pairs, scored on the rest; per dimension):\n");
    for (const char* k : {"probe/code", "probe/token_difference", "probe/frozen_token_difference"}) {
      std::printf("    %-32s %.3f  [", k, j[k]["nmse"].get<double>());
      for (const auto& v : j[k]["nmse_per_dim"]) std::printf(" %.2f", v.get<double>());
      std::printf(" ]\n");
    }
  }
  std::printf("  mean gate per group:");
  for (int64_t g = 0; g < N; ++g) std::printf(" %.3f", gates[g].item<double>());
  std::printf("\n");
  if (!args.out.empty()) WriteFileAtomic(args.out, j.dump(2) + "\n");
  return 0;
}

}  // namespace gdlam::eval
