#include "eval/phase_encoding.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "data/mixture.h"   // SourceStride
#include "eval/split.h"     // Permutation
#include "model/device.h"   // DeviceOf

namespace gdlam::eval {

namespace fs = std::filesystem;

PairSets ChoosePairs(uint64_t n, const pb::EvalConfig& e, json* notes) {
  const uint64_t want = uint64_t(e.probe_pairs()) + uint64_t(e.mi_pairs()) + uint64_t(e.causal_pairs());
  const double f = n >= want ? 1.0 : double(n) / double(want);
  if (f < 1)
    notes->push_back(fmt::format("the data hold {} pairs, fewer than the {} requested (probe {} + MI {} + causal {}); "
                                 "every set was scaled by {:.3f}", n, want, e.probe_pairs(), e.mi_pairs(),
                                 e.causal_pairs(), f));
  const auto perm = Permutation(int(n), Mix(e.seed() ^ 0x50414952ull));
  PairSets s;
  size_t at = 0;
  auto take = [&](int count, std::vector<uint64_t>* dst) {
    const size_t k = size_t(std::floor(count * f));
    for (size_t i = 0; i < k && at < perm.size(); ++i) dst->push_back(uint64_t(perm[at++]));
  };
  take(e.probe_pairs(), &s.probe);
  take(e.mi_pairs(), &s.mi);
  take(e.causal_pairs(), &s.causal);
  return s;
}

CodeSet GroupedCodes(const EncodedPairs& e) {
  CodeSet cs;
  cs.codes = e.Pooled();
  if (e.groups > 1) {
    cs.groups.assign(size_t(e.groups), e.units);
  } else {  // Appendix A scores a monolithic code as one group
    cs.groups = {e.units};
  }
  return cs;
}

int StrideFor(const pb::DataConfig& run, const std::string& path, size_t k, size_t n, std::string* why) {
  const auto same = [&](const std::string& a) {
    std::error_code ec;
    return fs::equivalent(a, path, ec);
  };
  int match = -1;
  for (int s = 0; s < run.sources_size() && match < 0; ++s)
    if (same(run.sources(s).path())) match = s, *why = fmt::format("training source {} (same path)", s);
  if (match < 0 && size_t(run.sources_size()) == n)
    match = int(k), *why = fmt::format("training source {} (same position among {})", k, n);
  if (match < 0) {
    *why = "data.stride";
    return run.stride();
  }
  const auto store = data::EpisodeStore::Open(path);
  return data::SourceStride(run, match, *store);
}

std::vector<PlanItem> PlanCheckpoint(LoadedModel& m, const data::EpisodeStore& store, const PairSets& sets,
                                     int64_t ood_pairs, const pb::EvalConfig& e) {
  const int N = int(m.model->code_shape().groups), S = m.cfg.data().image_size();
  const int64_t B = std::min<int64_t>(4, e.batch_size());
  torch::NoGradGuard no_grad;  // the model's part only: PlanEstimators trains
  const torch::Device device = model::DeviceOf(*m.model);
  const auto x = torch::randn({B, 3, S, S}).to(device), x1 = torch::randn({B, 3, S, S}).to(device);
  const auto pair = m.model->EncodePair(x, x1);
  // Each timed run ends when the device has done its work (a GPU's kernels run after the call returns).
  const double encode = SecondsPerUnit([&](int k) {
    for (int i = 0; i < k; ++i) m.model->EncodePair(x, x1);
    model::Synchronize(device);
  }) / double(B);
  // A decode of the response matrix: the predictor, then the encoder re-reads the result.
  const double decode = SecondsPerUnit([&](int k) {
    for (int i = 0; i < k; ++i) m.model->Reencode(pair.frame, m.model->PredictNext(pair.frame, pair.code));
    model::Synchronize(device);
  }) / double(B);
  const int Nc = N > 1 ? N : 2, P = e.swap_partners();
  // Per causal pair and seed: donors encoded for resampling (Nc) and swaps (P); decodes for noise
  // and resampling (2 Nc) and the swap sweep (P Nc); once per pair the fidelity decode (~ an encode).
  const int64_t R = int64_t(sets.causal.size());
  std::vector<PlanItem> items;
  items.push_back({"encoding", fmt::format("{} held-out + {} OOD pairs", sets.probe.size() + sets.mi.size(), ood_pairs),
                   encode * double(sets.probe.size() + sets.mi.size() + size_t(ood_pairs))});
  items.push_back({"causal protocols", fmt::format("{} pairs x {} seed(s) x ({} encodes + {} decodes)", R, e.num_seeds(),
                                                   Nc + P, 2 * Nc + P * Nc),
                   double(R) * (encode + e.num_seeds() * ((Nc + P) * encode + (2 * Nc + P * Nc) * decode))});
  EvalShape shape;
  shape.probe_pairs = int64_t(sets.probe.size());
  shape.mi_pairs = int64_t(sets.mi.size());
  shape.cross_pairs = R;
  shape.units = int(pair.code.size(1) * pair.code.size(2) * pair.code.size(3));
  shape.cross_groups = Nc;
  shape.action_dim = store.action_dim();
  if (store.action_dim() > 0) shape.factor_sets.push_back(store.action_dim());
  if (!store.factor_names().empty()) shape.factor_sets.push_back(int(store.factor_names().size()));
  {
    at::AutoGradMode grad(true);
    for (auto& it : PlanEstimators(e, shape)) items.push_back(std::move(it));
  }
  return items;
}

}  // namespace gdlam::eval
