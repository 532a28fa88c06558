#include "eval/causal.h"

#include "common/error.h"  // GDLAM_ASSERT

namespace gdlam::eval {

torch::Tensor SubjectCode(const torch::Tensor& a) {
  const int64_t B = a.size(0), N = a.size(1), U = a.size(2) * a.size(3);
  if (N > 1) return a.reshape({B, N, U});
  GDLAM_CHECK(U >= 2 && U % 2 == 0, "the monolithic code has {} unit(s); the half split of Appendix H needs an even number", U);
  return a.reshape({B, 2, U / 2});
}

std::string GateKind(const model::LatentActionModel& m) {
  if (m.code_shape().groups > 1) return "model";
  return m.has_code_attention() ? "half split of the decoder's attention to the code" : "fixed half split";
}

CausalSubject ModelSubject(model::LatentActionModel& m, const torch::Tensor& frame) {
  const auto shape = m.code_shape();
  const int64_t N = shape.groups, T = shape.tokens, d = shape.dim, G = m.grid();
  CausalSubject s;
  s.groups = N > 1 ? int(N) : 2;
  auto to_model = [=](const torch::Tensor& a) { return a.reshape({a.size(0), N, T, d}); };
  auto from_model = [=](const torch::Tensor& a) {
    return N > 1 ? a.reshape({a.size(0), N, T * d}) : a.reshape({a.size(0), 2, T * d / 2});
  };
  auto* model = &m;  // the subject lives for one batch, within the model's lifetime
  s.decode = [model, frame, to_model](const torch::Tensor& a) { return model->PredictNext(frame, to_model(a)); };
  s.reencode = [model, frame, from_model](const torch::Tensor& future) { return from_model(model->Reencode(frame, future)); };
  s.project = [model, to_model, from_model](const torch::Tensor& a) { return from_model(model->ProjectCode(to_model(a))); };
  if (N > 1) {
    s.gates = [model, frame, to_model](const torch::Tensor& a) { return model->Gates(frame, to_model(a)); };
  } else {
    // Appendix H: "a fixed half-image split of the code's decoder attention map": the left and
    // right token columns, each weighted by where the decoder attends to the code when it does
    // (UniVLA, LAPA), the same map for both halves; a decoder that adds the code to every token
    // (DreamDojo, Moto) or a GDLAM at N = 1 has no such map and keeps the plain halves.
    auto cols = torch::arange(G, frame.options().dtype(torch::kLong)).repeat({G});  // column of each token, row-major grid
    auto left = (cols < (G + 1) / 2).to(torch::kFloat);
    auto halves = torch::stack({left, 1 - left});  // [2, P]
    if (m.has_code_attention())
      s.gates = [model, frame, to_model, halves](const torch::Tensor& a) {
        return halves.unsqueeze(0) * model->CodeAttention(frame, to_model(a)).unsqueeze(1);  // [B, 2, P]
      };
    else
      s.gates = [halves](const torch::Tensor& a) { return halves.unsqueeze(0).expand({a.size(0), 2, halves.size(1)}); };
  }
  return s;
}

double ResponseSums::DiagOf(const std::vector<double>& s) const {
  double d = 0;
  for (int j = 0; j < groups; ++j) d += Mean(s, j, j);
  return d / groups;
}

double ResponseSums::LeakageOf(const std::vector<double>& s) const {
  if (groups < 2) return 0;
  double l = 0;
  for (int i = 0; i < groups; ++i)
    for (int j = 0; j < groups; ++j)
      if (i != j) l += Mean(s, i, j);
  return l / (double(groups) * (groups - 1));
}

std::vector<double> ResponseSums::MatrixOf(const std::vector<double>& s) const {
  std::vector<double> out(size_t(groups) * size_t(groups));
  for (int i = 0; i < groups; ++i)
    for (int j = 0; j < groups; ++j) out[size_t(i * groups + j)] = Mean(s, i, j);
  return out;
}

std::vector<double> ResponseSums::Floor() const {
  std::vector<double> out(floor.size(), 0.0);
  for (size_t i = 0; i < floor.size(); ++i) out[i] = floor_count > 0 ? floor[i] / floor_count : 0.0;
  return out;
}

// Appendix H (1): the gate-weighted, normalised change of the decoded feature map.
void AccumulateResponse(const CausalSubject& s, const torch::Tensor& a, const torch::Tensor& a_j, int j, double eps0,
                        ResponseSums* out, DeviceReads* reads) {
  GDLAM_ASSERT(out->groups == s.groups && j >= 0 && j < s.groups, "response sums for {} groups, intervention {}",
               out->groups, j);
  torch::NoGradGuard no_grad;
  const auto base = s.decode(a);                       // D(z, a) [B, P, F]
  const auto base_rt = s.decode(s.reencode(base));     // D(z, a'_0): the unintervened round trip
  const auto gate = s.gates(a).unsqueeze(-1);          // [B, N, P, 1]
  const auto moved = s.decode(s.reencode(s.decode(a_j)));  // D(z, a'), a' re-inferred from the intervened prediction
  const auto den = (gate * base.unsqueeze(1)).flatten(2).norm(2, -1) + eps0;  // [B, N]
  auto response = [&](const torch::Tensor& from, const torch::Tensor& to) {   // [N] sums over samples
    const auto num = (gate * (to - from).unsqueeze(1)).flatten(2).norm(2, -1);  // [B, N]
    return (num / den).sum(0);
  };
  const auto m = response(base, moved), m_rt = response(base_rt, moved), fl = response(base, base_rt);
  const int64_t N = s.groups;  // column j of the row-major [N, N] sums: every N-th element from j
  GDLAM_ASSERT(m.numel() == N, "the gates have {} groups, the subject {}", m.numel(), N);
  reads->AddTo(out->sum.data() + j, m, N);
  reads->AddTo(out->sum_rt.data() + j, m_rt, N);
  reads->AddTo(out->floor.data(), fl);
  out->count[size_t(j)] += double(a.size(0));
  out->floor_count += double(a.size(0));
}

torch::Tensor NoiseIntervention(const CausalSubject& s, const torch::Tensor& a, int j, double sigma,
                                const torch::Tensor& noise) {
  auto out = a.clone();
  out.select(1, j).add_(noise * sigma);
  return s.project(out);
}

torch::Tensor SpliceGroup(const torch::Tensor& a, const torch::Tensor& donor, int j) {
  auto out = a.clone();
  out.select(1, j).copy_(donor.select(1, j));
  return out;
}

std::vector<double> GroupStd(const torch::Tensor& codes) {
  const auto var = codes.to(torch::kDouble).var(0, /*unbiased=*/false).mean(-1);  // [N]
  std::vector<double> out;
  for (int64_t g = 0; g < var.size(0); ++g) out.push_back(std::sqrt(var[g].item<double>()));
  return out;
}

}  // namespace gdlam::eval
