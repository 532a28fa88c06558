#include "eval/phase_causal.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <deque>

#include "common/error.h"         // UserError
#include "common/progress.h"      // Progress
#include "data/pair_loader.h"     // PairIndex, FillPairs
#include "eval/device_reads.h"     // DeviceReads
#include "eval/gate_leakage.h"
#include "eval/gate_maps.h"
#include "eval/phase_information.h"  // CrossR2Stat
#include "eval/pictures.h"        // WriteMatrixHeatmap
#include "eval/report.h"          // SeedStat
#include "model/device.h"         // DeviceOf

namespace gdlam::eval {

namespace {

/// Codes of the pairs `ids` in the causal protocols' layout [B, N', U'].
torch::Tensor SubjectCodes(LoadedModel& m, const data::EpisodeStore& store, const data::PairIndex& index,
                           const std::vector<uint64_t>& ids, data::Batch* b) {
  data::FillPairs(store, index, m.cfg.data(), ids, b);
  const int64_t B = b->size, H = b->height, W = b->width;
  const torch::Device device = model::DeviceOf(*m.model);
  auto x_t = model::ToDevice(torch::from_blob(b->x_t.data(), {B, 3, H, W}, torch::kFloat), device);
  auto x_t1 = model::ToDevice(torch::from_blob(b->x_t1.data(), {B, 3, H, W}, torch::kFloat), device);
  return SubjectCode(m.model->EncodePair(x_t, x_t1).code);
}

torch::Tensor Noise(uint64_t seed, uint64_t pair, int j, int64_t units) {
  auto gen = at::detail::createCPUGenerator(Mix(Mix(seed) ^ pair) + uint64_t(j));
  return at::normal(0.0, 1.0, {units}, gen);
}

/// For each pair of `ids`, another pair of the causal set, drawn from (stream, pair, slot): the
/// donor of a resampled group (slot = group) or a swap partner (slot = partner index).
std::vector<uint64_t> Donors(const std::vector<uint64_t>& causal, const std::vector<uint64_t>& ids, uint64_t stream,
                             uint64_t slot) {
  const uint64_t R = causal.size();
  std::vector<uint64_t> donors;
  for (uint64_t id : ids) {
    const uint64_t q = Mix(Mix(Mix(stream) ^ id) + slot);
    uint64_t d = causal[size_t(q % R)];
    if (d == id) d = causal[size_t((q + 1) % R)];
    donors.push_back(d);
  }
  return donors;
}

json ResponseJson(const std::vector<ResponseSums>& per_seed) {
  const int N = per_seed.front().groups;
  const double S = double(per_seed.size());
  auto reading = [&](bool from_round_trip) {  // Diag, Leakage and the seed-mean matrix of one reading
    std::vector<double> diag, leak, mean(size_t(N * N), 0.0);
    for (const auto& r : per_seed) {
      diag.push_back(from_round_trip ? r.DiagFromRoundTrip() : r.Diag());
      leak.push_back(from_round_trip ? r.LeakageFromRoundTrip() : r.Leakage());
      const auto m = from_round_trip ? r.MatrixFromRoundTrip() : r.Matrix();
      for (size_t i = 0; i < m.size(); ++i) mean[i] += m[i] / S;
    }
    json M = json::array();
    for (int i = 0; i < N; ++i) M.push_back(std::vector<double>(mean.begin() + i * N, mean.begin() + (i + 1) * N));
    json out{{"diag", SeedStat(diag)}, {"leakage", SeedStat(leak)}, {"matrix", M}};
    double d = 0, l = 0;
    for (size_t k = 0; k < diag.size(); ++k) d += diag[k], l += leak[k];
    if (l > 0) out["ratio"] = d / l;  // Diag / Leakage of the seed means
    return out;
  };
  std::vector<double> floor(size_t(N), 0.0);
  for (const auto& r : per_seed) {
    const auto f = r.Floor();
    for (size_t i = 0; i < f.size(); ++i) floor[i] += f[i] / S;
  }
  json out = reading(false);
  out["from_round_trip"] = reading(true);
  out["round_trip_floor"] = floor;
  return out;
}

std::vector<double> MatrixOf(const json& r) {
  std::vector<double> v;
  for (const auto& row : r["matrix"])
    for (const auto& x : row) v.push_back(x.get<double>());
  return v;
}

}  // namespace

CausalResult RunCausal(LoadedModel& m, const data::EpisodeStore& store, const std::vector<uint64_t>& causal,
                       const std::vector<double>& sigma, const pb::EvalConfig& e, const Ranks& ranks, bool with_masks) {
  const data::PairIndex index(store, m.cfg.data().stride());
  const auto seeds = Seeds(e);
  const int64_t R = int64_t(causal.size());
  const auto [begin, end] = ranks.BatchSlice(R, e.batch_size());
  const int model_groups = int(m.model->code_shape().groups);
  const int N = model_groups > 1 ? model_groups : 2;
  CausalResult out;
  // Every accumulator as one flat vector, to sum per batch and then over batches in batch order
  // (DESIGN 8): the result is bitwise that of one process, whatever the number of ranks.
  auto pack = [](CausalResult& r, std::vector<double>* flat, bool unpack) {
    size_t at = 0;
    auto one = [&](double& v) {
      if (unpack) v = (*flat)[at];
      else flat->push_back(v);
      ++at;
    };
    for (auto* set : {&r.noise, &r.resample, &r.swap})
      for (auto& sums : *set) {
        for (auto* part : {&sums.sum, &sums.sum_rt, &sums.count, &sums.floor})
          for (auto& v : *part) one(v);
        one(sums.floor_count);
      }
    for (double* v : {&r.fidelity.tokenizer_mse, &r.fidelity.tokenizer_cos, &r.fidelity.latent_mse,
                      &r.fidelity.latent_cos, &r.fidelity.copy_mse, &r.fidelity.copy_cos, &r.fidelity.count, &r.leak_sum, &r.leak_count, &r.gate_distance,
                      &r.gate_count})
      one(*v);
    for (auto* set : {&r.gate_mean, &r.gate_coverage})
      for (auto& v : *set) one(v);
    return at;
  };
  CausalResult zero;
  zero.noise.assign(seeds.size(), ResponseSums(N));
  zero.resample = zero.swap = zero.noise;
  if (model_groups >= 2) zero.gate_mean = zero.gate_coverage = std::vector<double>(size_t(model_groups), 0.0);
  std::vector<double> per_batch;  // [local batches][accumulators]
  std::deque<CausalResult> batch_sums;  // a deque: `reads` holds pointers into its elements
  DeviceReads reads;
  int bg_bit = -1;
  for (size_t i = 0; i < store.mask_names().size(); ++i)
    if (store.mask_names()[i] == "background") bg_bit = int(i);
  torch::NoGradGuard no_grad;
  data::Batch b, donor_batch;
  const int64_t G = m.model->grid();
  const torch::Device device = model::DeviceOf(*m.model);  // frames, masks and noise are made on the CPU and moved
  Progress progress("eval: causal protocols", double(R), "pairs");
  for (int64_t s = begin; s < end; s += e.batch_size()) {
    const int64_t stop = std::min<int64_t>(end, s + e.batch_size());
    std::vector<uint64_t> ids(causal.begin() + s, causal.begin() + stop);
    CausalResult& acc = batch_sums.emplace_back(zero);  // this batch's sums, landed after the loop
    data::FillPairs(store, index, m.cfg.data(), ids, &b);
    const int64_t B = b.size, H = b.height, W = b.width;
    auto x_t = model::ToDevice(torch::from_blob(b.x_t.data(), {B, 3, H, W}, torch::kFloat).clone(), device);
    auto x_t1 = model::ToDevice(torch::from_blob(b.x_t1.data(), {B, 3, H, W}, torch::kFloat).clone(), device);
    const auto pair = m.model->EncodePair(x_t, x_t1);
    const auto subject = ModelSubject(*m.model, pair.frame);
    const auto A = SubjectCode(pair.code);  // [B, N', U']
    const int64_t U = A.size(2);
    AccumulateFidelity(*m.model, x_t, x_t1, pair, &acc.fidelity, &reads);
    const auto gates = m.model->Gates(pair.frame, pair.code);  // [B, N, P], undefined without gates
    if (with_masks && bg_bit >= 0 && gates.defined()) {
      auto masks = torch::empty({B, H, W}, torch::kUInt8);
      for (int64_t i = 0; i < B; ++i) store.ReadMask(b.episode[size_t(i)], b.t[size_t(i)], masks[i].data_ptr<uint8_t>());
      const auto background = model::ToDevice(BackgroundPerToken(masks, bg_bit, G), device);
      const auto leak = GateLeakage(gates, background, m.model->static_group());
      reads.AddTo(&acc.leak_sum, leak.sum());
      acc.leak_count += double(B);
    }
    if (model_groups >= 2) {  // how the groups' gate maps differ (eval/gate_maps.h)
      const auto shapes = GateMapShapes(gates);
      const auto mean = shapes.mean.to(torch::kDouble).sum(0), cover = shapes.coverage.to(torch::kDouble).sum(0);
      GDLAM_ASSERT(mean.numel() == model_groups && cover.numel() == model_groups, "gate maps of {} groups, the model's {}",
                   mean.numel(), model_groups);
      reads.AddTo(acc.gate_mean.data(), mean);
      reads.AddTo(acc.gate_coverage.data(), cover);
      reads.AddTo(&acc.gate_distance, shapes.distance.to(torch::kDouble).sum());
      acc.gate_count += double(B);
    }
    reads.AppendTo(&out.codes, A.reshape({B, -1}));
    for (size_t si = 0; si < seeds.size(); ++si) {
      const uint64_t seed = seeds[si];
      for (int j = 0; j < N; ++j) {
        // (1) noise with the group's standard deviation.
        std::vector<torch::Tensor> eps;
        for (int64_t i = 0; i < B; ++i) eps.push_back(Noise(seed, ids[size_t(i)], j, U));
        const auto noise = model::ToDevice(torch::stack(eps), device);
        AccumulateResponse(subject, A, NoiseIntervention(subject, A, j, sigma[size_t(j)], noise), j, e.response_eps(),
                           &acc.noise[si], &reads);
        // (1') resampling from the group's marginal: group j of another held-out pair.
        const auto donors = Donors(causal, ids, seed ^ 0x52455341ull, uint64_t(j));
        AccumulateResponse(subject, A, SpliceGroup(A, SubjectCodes(m, store, index, donors, &donor_batch), j), j,
                           e.response_eps(), &acc.resample[si], &reads);
      }
      // (3) group-swap sweep: for each partner clip, every group k spliced in turn.
      for (int p = 0; p < e.swap_partners(); ++p) {
        const auto donor = SubjectCodes(m, store, index, Donors(causal, ids, seed ^ 0x53574150ull, uint64_t(p)),
                                        &donor_batch);
        for (int k = 0; k < N; ++k)
          AccumulateResponse(subject, A, SpliceGroup(A, donor, k), k, e.response_eps(), &acc.swap[si], &reads);
      }
    }
    reads.Flush();  // this batch's values: one copy to the host, no wait
    if (ranks.root()) progress.Update(double(std::min<int64_t>(R, (stop - begin) * ranks.size)));
  }
  reads.Wait();  // the one wait for the device (eval/device_reads.h)
  for (auto& acc : batch_sums) pack(acc, &per_batch, false);
  // Batch sums gathered in batch order, added on rank 0 in that order, and sent to every rank.
  out.noise = zero.noise, out.resample = zero.resample, out.swap = zero.swap;
  out.gate_mean = zero.gate_mean, out.gate_coverage = zero.gate_coverage;
  std::vector<double> total;
  const size_t width = pack(out, &total, false);
  const auto batches = GatherDoubles(ranks, per_batch);
  if (ranks.root())
    for (size_t k = 0; k < batches.size(); ++k) total[k % width] += batches[k];
  BroadcastDoubles(ranks, &total);
  pack(out, &total, true);
  out.codes = GatherFloats(ranks, out.codes);
  out.pairs = R;
  return out;
}

void ReportCausal(const CausalResult& causal, const std::string& gate, const pb::EvalConfig& e, const std::string& data,
                  const std::string& out, Clock* clock, json* report, json* skipped) {
  json c;
  c["half_split"] = gate != "model";
  c["gate"] = gate;
  c["noise"] = ResponseJson(causal.noise);
  c["resample"] = ResponseJson(causal.resample);
  c["swap"] = ResponseJson(causal.swap);
  const auto Mn = MatrixOf(c["noise"]), Ms = MatrixOf(c["swap"]);
  double max_diff = 0;
  for (size_t i = 0; i < Mn.size(); ++i) max_diff = std::max(max_diff, std::fabs(Mn[i] - Ms[i]));
  c["swap_max_diff"] = max_diff;
  {
    const int Ng = causal.noise.front().groups;
    const int64_t rows = causal.pairs;
    CodeSet cs;
    cs.codes = Matrix(rows, int64_t(causal.codes.size()) / rows);
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t j = 0; j < cs.codes.cols(); ++j) cs.codes(i, j) = causal.codes[size_t(i * cs.codes.cols() + j)];
    cs.groups.assign(size_t(Ng), int(cs.codes.cols()) / Ng);
    try {
      c["cross_r2"] = CrossR2Stat(cs, e, clock);
    } catch (const UserError& err) {  // a collapsed code (e.g. one VQ code for every pair): say so, go on
      skipped->push_back({{"metric", "Cross-R^2"}, {"reason", err.what()}});
    }
  }
  (*report)["causal"] = c;
  WriteMatrixHeatmap(out + "/response_matrix.png", "response matrix M (noise; Appendix H)", Mn, causal.noise.front().groups,
                     "row i: responding group", "column j: intervened group");
  WriteMatrixHeatmap(out + "/swap_matrix.png", "group-swap sweep matrix (Appendix H)", Ms, causal.swap.front().groups,
                     "row i: responding group", "column k: swapped group");
  const auto& f = causal.fidelity;
  (*report)["fidelity"] = {{"tokenizer_mse", f.tokenizer_mse / f.count}, {"tokenizer_cos", f.tokenizer_cos / f.count},
                           {"latent_mse", f.latent_mse / f.count}, {"latent_cos", f.latent_cos / f.count},
                           {"copy_tokenizer_mse", f.copy_mse / f.count}, {"copy_tokenizer_cos", f.copy_cos / f.count},
                           {"pairs", f.count}};
  if (causal.gate_count > 0) {
    json mean = json::array(), cover = json::array();
    for (size_t k = 0; k < causal.gate_mean.size(); ++k) {
      mean.push_back(causal.gate_mean[k] / causal.gate_count);
      cover.push_back(causal.gate_coverage[k] / causal.gate_count);
    }
    (*report)["gate_maps"] = {{"mean", mean}, {"coverage", cover},
                              {"distance", causal.gate_distance / causal.gate_count}, {"pairs", causal.gate_count}};
  }
  if (causal.leak_count > 0) {
    (*report)["gate_leakage"] = causal.leak_sum / causal.leak_count;
  } else {
    skipped->push_back({{"metric", "gate leakage (Table \"Sensitivity\")"},
                        {"reason", data + " has no background masks (only the synthetic world has them)"}});
  }
}

}  // namespace gdlam::eval
