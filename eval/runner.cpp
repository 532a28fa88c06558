#include "eval/runner.h"

#include <google/protobuf/util/message_differencer.h>
#include <mpi.h>
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>

#include "checkpoints/checkpoint.h"  // ListCheckpoints
#include "common/atomic_file.h"      // WriteFileAtomic
#include "common/error.h"            // UserError, GDLAM_CHECK
#include "common/npy.h"              // WriteNpy
#include "common/progress.h"         // Progress
#include "common/threads.h"          // ChooseThreads
#include "config/config.h"           // Load, LoadFromString, ToText
#include "data/mixture.h"            // SourceStride
#include "data/pair_loader.h"        // PairIndex, FillPairs
#include "eval/barber_agakov.h"
#include "eval/causal.h"
#include "eval/checkpoint_model.h"
#include "eval/codes_io.h"
#include "eval/cross_r2.h"
#include "eval/dci.h"
#include "eval/distributed.h"
#include "eval/encode.h"
#include "eval/fidelity.h"
#include "eval/gate_leakage.h"
#include "eval/gate_maps.h"
#include "eval/histogram_mi.h"
#include "eval/ksg.h"
#include "eval/linear_probe.h"
#include "eval/mig.h"
#include "eval/mine.h"
#include "eval/modularity.h"
#include "eval/pictures.h"
#include "eval/plan.h"
#include "eval/report.h"
#include "model/device.h"           // ParseDeviceFlag, DeviceOf

namespace gdlam::eval {

namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {

// ---------------------------------------------------------------------------------------------
// Small pieces.

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

/// Gate maps [B, N, P] on the CPU of the pairs (x_t, x_t1), CPU frames computed on the model's
/// device: eval-mode code on the current frame's tokens.
torch::Tensor PairGates(model::GdlamModel& m, const torch::Tensor& x_t, const torch::Tensor& x_t1) {
  const torch::Device device = model::DeviceOf(*m);
  auto [e_t, e_t1] = m->EncodeFrames(x_t.to(device), x_t1.to(device));
  return m->Gates(e_t.c, m->grouped_encoder(e_t.c, e_t1.c).a).to(torch::kCPU);
}

/// Accumulates wall time per report step and logs each as it ends (progress on long steps).
class Clock {
 public:
  template <typename F>
  auto Time(const std::string& step, F&& f) {
    spdlog::info("eval: {} ...", step);
    const double t0 = Now();
    if constexpr (std::is_void_v<decltype(f())>) {
      f();
      Done(step, t0);
    } else {
      auto r = f();
      Done(step, t0);
      return r;
    }
  }
  json ToJson() const { return json(seconds_); }

 private:
  void Done(const std::string& step, double t0) {
    const double s = Now() - t0;
    seconds_[step] += s;
    spdlog::info("eval: {} done in {:.1f} s", step, s);
  }
  std::map<std::string, double> seconds_;
};

uint64_t Mix(uint64_t x) {  // splitmix64: independent streams from (seed, pair, slot)
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

std::vector<uint64_t> Seeds(const pb::EvalConfig& e) {
  std::vector<uint64_t> s;
  for (int i = 0; i < e.num_seeds(); ++i) s.push_back(e.seed() + uint64_t(i));
  return s;
}

void WriteCsv(const std::string& path, const std::vector<uint64_t>& v) {
  std::string text;
  for (uint64_t x : v) text += std::to_string(x) + "\n";
  WriteFileAtomic(path, text);
}

void WriteFloatsNpy(const std::string& path, const std::vector<float>& v) { WriteNpy(path, {int64_t(v.size())}, v.data()); }

/// Progress with an ETA of a trainable estimator run for at most `steps` steps (early stopping
/// may end it sooner, so the ETA is an upper bound).
ProgressFn Every(const std::string& what, int steps) {
  auto p = std::make_shared<Progress>("eval: " + what, steps, "steps (at most)");
  return [p](int step, double val) { p->Update(step, std::isnan(val) ? "" : fmt::format("validation {:.4f}", val)); };
}

/// `--set` may change how the evaluation runs, never the model a checkpoint was trained with.
void CheckEvalOverrides(const std::vector<std::string>& overrides) {
  for (const auto& o : overrides)
    GDLAM_CHECK(o.rfind("eval.", 0) == 0, "--set {}: only eval.* fields can be set here; the model and data settings "
                "are the checkpoint's own (train another model to change them)", o);
}

/// The eval section in effect: the checkpoint's, or --config's (whose model must be the same),
/// then --set. BA's learning rate defaults to the paper's 5e-5 (Table "Optimization
/// hyperparameters"), not the message default (MINE's 1e-4).
pb::Config ResolveConfig(pb::Config cfg, const std::string& from, const EvalArgs& args) {
  CheckEvalOverrides(args.overrides);
  if (!args.config_path.empty()) {
    const pb::Config other = config::Load(args.config_path);
    google::protobuf::util::MessageDifferencer diff;
    diff.set_message_field_comparison(google::protobuf::util::MessageDifferencer::EQUIVALENT);  // unset = default
    std::string report;
    diff.ReportDifferencesToString(&report);
    if (!diff.Compare(cfg.model(), other.model())) {
      const auto line = report.substr(0, report.find('\n'));
      throw UserError(fmt::format("--config {}: its model differs from the one checkpoint {} was trained with ({}); "
                                  "a checkpoint is evaluated with its own model config", args.config_path, from, line));
    }
    *cfg.mutable_eval() = other.eval();
  }
  cfg = config::LoadFromString(config::ToText(cfg), from + " (config)", args.overrides);
  if (!cfg.eval().ba().has_lr()) cfg.mutable_eval()->mutable_ba()->set_lr(5e-5);
  return cfg;
}

void SetThreads(const pb::EvalConfig& e, const Ranks& ranks) {
  ThreadChoice t = ChooseThreads(e.threads(), ranks.size);  // free cores over the ranks (common/threads.h)
  std::vector<double> root_choice = {double(t.threads)};
  BroadcastDoubles(ranks, &root_choice);  // every rank the same: rank 0's
  t.threads = int(root_choice[0]);
  torch::set_num_threads(t.threads);
  if (e.threads() == 0 && ranks.root())
    spdlog::info("eval: threads per rank: {} (eval.threads = 0: the free cores over {} rank(s))", t.Describe(),
                 ranks.size);
}

json Conventions() {
  return {
      "Histogram MI: 20 equal-frequency bins (eval.histogram_bins) for code units and for factors with more distinct "
      "values; factors with fewer are categories; plug-in estimate in nats, no bias correction.",
      "Modularity: a unit whose largest MI is 0 scores 0; the group-level score (Table 1) pools m_ik by summing over "
      "the group's units.",
      "MIG: normalised by each factor's histogram entropy; constant factors are skipped and listed.",
      "DCI: one XGBoost regressor per factor, importance = total gain normalised per factor; Disentanglement as "
      "Appendix A (Table 1 quotes the group-level D, rows of R pooled per group); Informativeness as test R^2 and NMSE.",
      "KSG: k = 5, max-norm, strict '<' neighbour counts, no clipping at 0, no jitter; per-dimension "
      "standardisation, then W ~ N(0, 1/256) seeded and re-standardisation when the code has more than 256 units.",
      "MINE / BA: Table 'Optimization hyperparameters' defaults (eval.mine, eval.ba); train / validation / test "
      "splits (eval.mi_train_fraction, eval.mi_val_fraction); early stopping on validation; test-split bound in bits.",
      "Linear probe: PCA to 128 components fitted on the train split (at most a quarter of the train pairs: fewer "
      "when the split is small, said in the notes), affine least squares; NMSE denominator = the test split's total "
      "variance; OOD uses the ID-fitted PCA and probe unchanged.",
      "Cross-R^2: MLP with two hidden layers of 128; R^2 averaged uniformly over the group's units, clipped at 0 per "
      "group, then averaged over groups.",
      "Response matrix: Gate^(i) of the unperturbed code; the perturbed group is renormalised onto the sphere; the "
      "re-encoded code a' is inferred from (z_t, predicted future tokens); noise sigma = per-group std (sqrt of the "
      "mean unit variance over the probing set).",
      "Monolithic (N = 1) codes: split into two halves of units, gates = fixed left / right halves of the token grid.",
      "Seeds: seed i of eval.num_seeds uses eval.seed + i for splits, projections, initialisations and noise; "
      "mean +- population std over seeds."};
}

/// The report directory is written under a temporary name and renamed into place at the end, so
/// a failed evaluation never leaves a half-written report (nor touches an earlier one).
class StagedDir {
 public:
  explicit StagedDir(std::string final_dir) : final_(std::move(final_dir)) {
    GDLAM_CHECK(!fs::exists(final_) || fs::is_directory(final_), "--out {}: exists and is not a directory", final_);
    const auto parent = fs::absolute(final_).parent_path();
    GDLAM_CHECK(fs::is_directory(parent), "--out {}: the directory {} does not exist", final_, parent.string());
    stage_ = final_ + fmt::format(".tmp-{}", ::getpid());
    std::error_code ec;
    fs::remove_all(stage_, ec);
    fs::create_directories(stage_, ec);
    GDLAM_CHECK(!ec, "--out {}: cannot create {} ({})", final_, stage_, ec.message());
  }
  ~StagedDir() {
    std::error_code ec;
    if (!committed_) fs::remove_all(stage_, ec);
  }
  const std::string& path() const { return stage_; }
  void Commit() {
    std::error_code ec;
    fs::remove_all(final_, ec);
    fs::rename(stage_, final_, ec);
    GDLAM_CHECK(!ec, "--out {}: cannot move the finished report into place ({})", final_, ec.message());
    FsyncPath(fs::absolute(final_).parent_path().string());
    committed_ = true;
  }

 private:
  std::string final_, stage_;
  bool committed_ = false;
};

// ---------------------------------------------------------------------------------------------
// Metrics that need no model: shared by both forms.

struct CodeSet {
  Matrix codes;                  // [n, C]
  std::vector<int> groups;       // sizes, sum C
  bool half_split = false;       // groups are the two halves of a monolithic code
};

/// Appendix A against one factor set: Modularity and MIG (deterministic) and DCI per seed.
json Disentanglement(const CodeSet& cs, const Matrix& factors, const std::vector<std::string>& names,
                     const std::string& title, const pb::EvalConfig& e, const std::string& out, const std::string& tag,
                     Clock* clock) {
  json j;
  j["title"] = title;
  j["factors"] = names;
  const int bins = e.histogram_bins();
  clock->Time("histogram MI, Modularity, MIG (" + tag + ")", [&] {
    const Matrix m = MutualInformationMatrix(cs.codes, factors, bins);
    const auto mod = Modularity(m, cs.groups);
    const auto mig = Mig(m, FactorEntropies(factors, bins));
    j["modularity_unit"] = SeedStat({mod.unit_score});
    j["modularity_group"] = SeedStat({mod.group_score});
    j["mig"] = SeedStat({mig.score});
    j["mig_skipped"] = mig.skipped;
    WriteMatrixNpy(out + "/mi_matrix_" + tag + ".npy", m);
  });
  std::vector<double> d_unit, d_group, c, r2, nmse;
  for (uint64_t seed : Seeds(e)) {
    clock->Time("DCI (" + tag + ")", [&] {
      DciOptions o;
      o.trees = e.dci().trees();
      o.max_depth = e.dci().max_depth();
      o.learning_rate = e.dci().learning_rate();
      o.train_fraction = e.dci().train_fraction();
      o.threads = e.dci().threads();
      o.seed = seed;
      Progress progress("eval: DCI (" + tag + ")", double(o.trees) * double(factors.cols()), "trees");
      o.progress = [&](int done, int) { progress.Update(done); };
      const auto r = Dci(cs.codes, factors, cs.groups, o);
      d_unit.push_back(r.disentanglement);
      d_group.push_back(r.group_disentanglement);
      c.push_back(r.completeness);
      r2.push_back(r.informativeness_r2);
      nmse.push_back(r.informativeness_nmse);
      if (seed == e.seed()) {
        WriteMatrixNpy(out + "/dci_importance_" + tag + ".npy", r.importance);
        const auto split = RandomSplit(int(cs.codes.rows()), o.train_fraction, 0, seed, "DCI");
        WriteFloatsNpy(out + "/dci_train_mask_" + tag + ".npy", Mask(int(cs.codes.rows()), split.train));
        if (!r.factors_without_splits.empty()) j["dci_factors_without_splits"] = r.factors_without_splits;
      }
    });
  }
  j["dci_d_unit"] = SeedStat(d_unit);
  j["dci_d_group"] = SeedStat(d_group);
  j["dci_c"] = SeedStat(c);
  j["dci_i_r2"] = SeedStat(r2);
  j["dci_i_nmse"] = SeedStat(nmse);
  return j;
}

/// Appendix B on the pooled code: KSG, MINE, BA with the shuffled control, code entropy, and the
/// linear probe (ID, and OOD when given).
json Information(const Matrix& z, const Matrix& a, const Matrix* z_ood, const Matrix* a_ood, const pb::EvalConfig& e,
                 const std::string& target, const std::string& out, Clock* clock) {
  json j;
  j["target"] = target;
  const int n = int(z.rows());
  const double tr = e.mi_train_fraction(), va = e.mi_val_fraction();
  GDLAM_CHECK(tr + va < 1, "eval.mi_train_fraction + eval.mi_val_fraction = {} leaves no test split", tr + va);
  std::vector<double> ksg, ksg_c, mine, mine_c, ba, ba_c, id, ood, gap, probe_c;
  int pca_components = 0;
  int64_t probe_train = 0;
  spdlog::info("eval: MINE {}x{}, {} steps; BA {}x{}, {} steps; {} seed(s), each with its shuffled control (the "
               "paper's 1024x4 / 8000 steps take hours per run on a CPU: configs/smoke.pbtxt has small settings)",
               e.mine().hidden(), e.mine().depth(), e.mine().steps(), e.ba().hidden(), e.ba().depth(), e.ba().steps(),
               e.num_seeds());
  for (uint64_t seed : Seeds(e)) {
    const bool first = seed == e.seed();
    const auto perm = Permutation(n, Mix(seed ^ 0x5348554646ull));  // the shuffled-pairing control
    const Matrix a_shuffled = Rows(a, perm);
    clock->Time("KSG", [&] {
      KsgOptions o;
      o.k = e.ksg_k();
      o.projection_dim = e.ksg_projection();
      o.seed = seed;
      const auto r = Ksg(z, a, o);
      ksg.push_back(r.mi_bits);
      ksg_c.push_back(Ksg(z, a_shuffled, o).mi_bits);
      if (first && r.inputs.projected) WriteMatrixNpy(out + "/ksg_projection.npy", r.inputs.projection);
    });
    clock->Time("MINE", [&] {
      mine.push_back(Mine(z, a, e.mine(), tr, va, seed, Every("MINE", e.mine().steps())).value);
      mine_c.push_back(MineShuffled(z, a, e.mine(), tr, va, seed, Every("MINE control", e.mine().steps())).value);
    });
    clock->Time("Barber-Agakov", [&] {
      ba.push_back(BarberAgakov(z, a, e.ba(), tr, va, seed, Every("BA", e.ba().steps())).value);
      ba_c.push_back(BarberAgakovShuffled(z, a, e.ba(), tr, va, seed, Every("BA control", e.ba().steps())).value);
    });
    if (first) {  // the split the neural estimators used with the first seed: 0 train, 1 validation, 2 test
      const auto s = RandomSplit(n, tr, va, seed, "MI estimators");
      std::vector<float> mask(size_t(n), 0.0f);
      for (int i : s.val) mask[size_t(i)] = 1;
      for (int i : s.test) mask[size_t(i)] = 2;
      WriteFloatsNpy(out + "/mi_split.npy", mask);
    }
    clock->Time("linear probe", [&] {
      const auto s = RandomSplit(n, e.probe_train_fraction(), 0, seed, "linear probe");
      const auto probe = LinearProbe::Fit(Rows(z, s.train), Rows(a, s.train), e.probe_pca());
      if (first) pca_components = probe.num_components(), probe_train = int64_t(s.train.size());
      id.push_back(Nmse(probe, Rows(z, s.test), Rows(a, s.test)));
      const auto probe_shuffled = LinearProbe::Fit(Rows(z, s.train), Rows(a_shuffled, s.train), e.probe_pca());
      probe_c.push_back(Nmse(probe_shuffled, Rows(z, s.test), Rows(a_shuffled, s.test)));
      if (z_ood) {
        ood.push_back(Nmse(probe, *z_ood, *a_ood));
        gap.push_back(ood.back() - id.back());
      }
      if (first) WriteFloatsNpy(out + "/probe_train_mask.npy", Mask(n, s.train));
    });
  }
  j["ksg"] = SeedStat(ksg);
  j["mine"] = SeedStat(mine);
  j["ba"] = SeedStat(ba);
  j["control"] = {{"ksg", SeedStat(ksg_c)}, {"mine", SeedStat(mine_c)}, {"ba", SeedStat(ba_c)}, {"probe_nmse", SeedStat(probe_c)}};
  j["probe_nmse_id"] = SeedStat(id);
  // Appendix B's PCA size, or the cap a small train split imposes (linear_probe.h).
  j["probe_pca_components"] = pca_components;
  if (pca_components < std::min<int64_t>(e.probe_pca(), z.cols()))
    j["probe_pca_note"] = fmt::format("PCA capped at {} components (a quarter of the {} train pairs) instead of "
                                      "eval.probe_pca = {}", pca_components, probe_train, e.probe_pca());
  if (z_ood) {
    j["probe_nmse_ood"] = SeedStat(ood);
    j["probe_gap"] = SeedStat(gap);
  }
  const auto h = clock->Time("code entropy", [&] { return CodeEntropy(z, e.histogram_bins()); });
  j["code_entropy"] = {{"mean_unit_bits", h.mean_unit_bits}, {"joint_bits", h.joint_bits},
                       {"joint_cap_bits", h.joint_cap_bits}, {"distinct_codes", h.distinct_codes}};
  return j;
}

json CrossR2Stat(const CodeSet& cs, const pb::EvalConfig& e, Clock* clock) {
  std::vector<double> v;
  for (uint64_t seed : Seeds(e))
    clock->Time("Cross-R^2", [&] { v.push_back(CrossR2(cs.codes, cs.groups, e.cross_r2(), seed, Every("Cross-R^2", int(cs.groups.size()) * e.cross_r2().steps())).estimate.value); });
  return SeedStat(v);
}

/// Every file in the report directory, by name (pictures, pair lists, masks, matrices).
json ListedFiles(const std::string& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

void ProbePicture(const json& info, const std::string& out, const std::string& name) {
  if (!info.contains("probe_nmse_ood")) return;
  Series s{name, {0, 1}, {info["probe_nmse_id"]["mean"].get<double>(), info["probe_nmse_ood"]["mean"].get<double>()}};
  Series c{"shuffled control (ID)", {0}, {info["control"]["probe_nmse"]["mean"].get<double>()}};
  WriteLinePlot(out + "/probe_id_ood.png", "linear probe NMSE, in-distribution vs OOD", "", "NMSE", {s, c}, false,
                {"ID", "OOD"});
}

// ---------------------------------------------------------------------------------------------
// The checkpoint form.

struct PairSets {
  std::vector<uint64_t> probe, mi, causal;
};

/// Disjoint probing (Appendix A), MI / probe (Appendix B) and causal (Appendix H) sets from a
/// seeded permutation of every pair; scaled down together when the data hold fewer pairs.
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

/// Codes of the pairs `ids` in the causal protocols' layout [B, N', U'].
torch::Tensor SubjectCodes(LoadedModel& m, const data::EpisodeStore& store, const data::PairIndex& index,
                           const std::vector<uint64_t>& ids, data::Batch* b) {
  data::FillPairs(store, index, m.cfg.data(), ids, b);
  const int64_t B = b->size, H = b->height, W = b->width;
  const torch::Device device = model::DeviceOf(*m.model);
  auto x_t = torch::from_blob(b->x_t.data(), {B, 3, H, W}, torch::kFloat).to(device);
  auto x_t1 = torch::from_blob(b->x_t1.data(), {B, 3, H, W}, torch::kFloat).to(device);
  return SubjectCode(m.model->Encode(x_t, x_t1).a);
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

struct CausalResult {
  std::vector<ResponseSums> noise, resample, swap;  // [seed]
  FidelitySums fidelity;
  double leak_sum = 0, leak_count = 0;
  std::vector<double> gate_mean, gate_coverage;    // [N] sums over pairs (GDLAM with N >= 2 only)
  double gate_distance = 0, gate_count = 0;
  std::vector<float> codes;                        // [n_local, N' * U'] for Cross-R^2
  std::vector<GateCell> frames;                    // first pairs' frames and gates (rank 0)
  std::vector<std::vector<float>> frame_gates;     // [frame][N * P]
};

CausalResult RunCausal(LoadedModel& m, const data::EpisodeStore& store, const std::vector<uint64_t>& causal,
                       const std::vector<double>& sigma, const pb::EvalConfig& e, const Ranks& ranks, bool with_masks) {
  const data::PairIndex index(store, m.cfg.data().stride());
  const auto seeds = Seeds(e);
  const int64_t R = int64_t(causal.size());
  const auto [begin, end] = ranks.BatchSlice(R, e.batch_size());
  const int N = m.cfg.model().num_groups() > 1 ? m.cfg.model().num_groups() : 2;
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
                      &r.fidelity.latent_cos, &r.fidelity.count, &r.leak_sum, &r.leak_count, &r.gate_distance,
                      &r.gate_count})
      one(*v);
    for (auto* set : {&r.gate_mean, &r.gate_coverage})
      for (auto& v : *set) one(v);
    return at;
  };
  CausalResult zero;
  zero.noise.assign(seeds.size(), ResponseSums(N));
  zero.resample = zero.swap = zero.noise;
  const int model_groups = m.cfg.model().num_groups();
  if (model_groups >= 2) zero.gate_mean = zero.gate_coverage = std::vector<double>(size_t(model_groups), 0.0);
  std::vector<double> per_batch;  // [local batches][accumulators]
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
    CausalResult acc = zero;  // this batch's sums
    data::FillPairs(store, index, m.cfg.data(), ids, &b);
    const int64_t B = b.size, H = b.height, W = b.width;
    auto x_t = torch::from_blob(b.x_t.data(), {B, 3, H, W}, torch::kFloat).clone().to(device);
    auto x_t1 = torch::from_blob(b.x_t1.data(), {B, 3, H, W}, torch::kFloat).clone().to(device);
    auto [e_t, e_t1] = m.model->EncodeFrames(x_t, x_t1);
    const auto lat = m.model->grouped_encoder(e_t.c, e_t1.c);
    const auto subject = GdlamSubject(m.model, e_t.c);
    const auto A = SubjectCode(lat.a);  // [B, N', U']
    const int64_t U = A.size(2);
    AccumulateFidelity(m.model, x_t1, e_t.c, e_t1.c, lat.a, &acc.fidelity);
    const auto gates = m.model->Gates(e_t.c, lat.a);  // [B, N, P]
    if (with_masks && bg_bit >= 0) {
      auto masks = torch::empty({B, H, W}, torch::kUInt8);
      for (int64_t i = 0; i < B; ++i) store.ReadMask(b.episode[size_t(i)], b.t[size_t(i)], masks[i].data_ptr<uint8_t>());
      const auto background = BackgroundPerToken(masks, bg_bit, G).to(device);
      const auto leak = GateLeakage(gates, background, m.cfg.model().static_group());
      acc.leak_sum += leak.sum().item<double>();
      acc.leak_count += double(B);
    }
    if (model_groups >= 2) {  // how the groups' gate maps differ (eval/gate_maps.h)
      const auto shapes = GateMapShapes(gates);
      const auto mean = shapes.mean.to(torch::kDouble).sum(0).to(torch::kCPU);
      const auto cover = shapes.coverage.to(torch::kDouble).sum(0).to(torch::kCPU);
      for (int k = 0; k < model_groups; ++k) {
        acc.gate_mean[size_t(k)] += mean[k].item<double>();
        acc.gate_coverage[size_t(k)] += cover[k].item<double>();
      }
      acc.gate_distance += shapes.distance.to(torch::kDouble).sum().item<double>();
      acc.gate_count += double(B);
    }
    {
      auto flat = A.reshape({B, -1}).to(torch::kCPU).contiguous();
      out.codes.insert(out.codes.end(), flat.data_ptr<float>(), flat.data_ptr<float>() + flat.numel());
    }
    for (size_t si = 0; si < seeds.size(); ++si) {
      const uint64_t seed = seeds[si];
      for (int j = 0; j < N; ++j) {
        // (1) noise with the group's standard deviation.
        std::vector<torch::Tensor> eps;
        for (int64_t i = 0; i < B; ++i) eps.push_back(Noise(seed, ids[size_t(i)], j, U));
        AccumulateResponse(subject, A, NoiseIntervention(subject, A, j, sigma[size_t(j)], torch::stack(eps).to(device)), j,
                           e.response_eps(), &acc.noise[si]);
        // (1') resampling from the group's marginal: group j of another held-out pair.
        const auto donors = Donors(causal, ids, seed ^ 0x52455341ull, uint64_t(j));
        AccumulateResponse(subject, A, SpliceGroup(A, SubjectCodes(m, store, index, donors, &donor_batch), j), j,
                           e.response_eps(), &acc.resample[si]);
      }
      // (3) group-swap sweep: for each partner clip, every group k spliced in turn.
      for (int p = 0; p < e.swap_partners(); ++p) {
        const auto donor = SubjectCodes(m, store, index, Donors(causal, ids, seed ^ 0x53574150ull, uint64_t(p)),
                                        &donor_batch);
        for (int k = 0; k < N; ++k) AccumulateResponse(subject, A, SpliceGroup(A, donor, k), k, e.response_eps(), &acc.swap[si]);
      }
    }
    pack(acc, &per_batch, false);
    if (ranks.root()) progress.Update(double(std::min<int64_t>(R, (stop - begin) * ranks.size)));
  }
  if (ranks.root() && R > 0) {  // the gate-map picture: the first held-out pairs, whichever rank had them
    const int64_t F = std::min<int64_t>(R, e.gate_frames());
    data::FillPairs(store, index, m.cfg.data(), std::vector<uint64_t>(causal.begin(), causal.begin() + F), &b);
    const int64_t H = b.height, W = b.width;
    const auto gates = PairGates(m.model, torch::from_blob(b.x_t.data(), {F, 3, H, W}, torch::kFloat),
                                 torch::from_blob(b.x_t1.data(), {F, 3, H, W}, torch::kFloat));  // [F, N, P]
    for (int64_t i = 0; i < F; ++i) {
      GateCell c;
      c.rgb.resize(size_t(H * W * 3));
      store.ReadFrame(b.episode[size_t(i)], b.t[size_t(i)], c.rgb.data());
      c.height = int(H), c.width = int(W), c.grid = int(G);
      out.frames.push_back(std::move(c));
      auto g = gates[i].contiguous();
      out.frame_gates.emplace_back(g.data_ptr<float>(), g.data_ptr<float>() + g.numel());
    }
  }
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
  return out;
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

/// Gate maps of the first held-out frames (rows groups, columns frames), and over the run's
/// checkpoints when the checkpoint argument is a run directory.
void GatePictures(const CausalResult& c, LoadedModel& m, const data::EpisodeStore& store, const std::vector<uint64_t>& causal,
                  const EvalArgs& args, const std::string& out) {
  if (c.frames.empty()) return;
  const int N = int(m.cfg.model().num_groups());
  const int P = c.frames[0].grid * c.frames[0].grid;
  std::vector<std::vector<GateCell>> cells(static_cast<size_t>(N));
  std::vector<std::string> rows, cols;
  for (int g = 0; g < N; ++g) rows.push_back("g" + std::to_string(g) + (g == m.cfg.model().static_group() ? " (s)" : ""));
  for (size_t f = 0; f < c.frames.size(); ++f) {
    cols.push_back("pair " + std::to_string(causal[f]));
    for (int g = 0; g < N; ++g) {
      GateCell cell = c.frames[f];
      cell.gate.assign(c.frame_gates[f].begin() + g * P, c.frame_gates[f].begin() + (g + 1) * P);
      cells[size_t(g)].push_back(std::move(cell));
    }
  }
  WriteGateGrid(out + "/gates.png", "spatial gates per group (rows) on held-out frames (columns)", cells, rows, cols);

  if (!fs::is_directory(args.checkpoint) || fs::exists(fs::path(args.checkpoint) / "manifest.pb")) return;
  // The run's good checkpoints up to the evaluated one (a damaged one is skipped with a warning).
  std::vector<checkpoints::Listed> list;
  for (const auto& ck : checkpoints::ListCheckpoints(args.checkpoint)) {
    pb::Manifest man;
    std::string problem;
    if (ck.step > m.manifest.step()) continue;
    if (!checkpoints::VerifyCheckpoint(ck.dir, &man, &problem)) {
      spdlog::warn("gate picture over training: {} skipped ({})", ck.dir, problem);
      continue;
    }
    list.push_back(ck);
  }
  if (list.size() < 2) return;
  const size_t keep = 8;  // at most 8 columns, evenly spaced, always including the last
  std::vector<checkpoints::Listed> chosen;
  for (size_t k = 0; k < std::min(keep, list.size()); ++k)
    chosen.push_back(list[(list.size() - 1) * k / std::max<size_t>(1, std::min(keep, list.size()) - 1)]);
  std::vector<std::vector<GateCell>> evo(static_cast<size_t>(N));
  std::vector<std::string> steps;
  const data::PairIndex index(store, m.cfg.data().stride());
  data::Batch b;
  for (const auto& ck : chosen) {
    LoadedModel mk = LoadCheckpointModel(ck.dir, args.weights, {});
    mk.model->to(model::DeviceOf(*m.model));
    torch::NoGradGuard no_grad;
    data::FillPairs(store, index, mk.cfg.data(), {causal[0]}, &b);
    auto gates = PairGates(mk.model, torch::from_blob(b.x_t.data(), {1, 3, b.height, b.width}, torch::kFloat),
                           torch::from_blob(b.x_t1.data(), {1, 3, b.height, b.width}, torch::kFloat))[0]
                     .contiguous();  // [N, P]
    steps.push_back("step " + std::to_string(ck.step));
    for (int g = 0; g < N; ++g) {
      GateCell cell = c.frames[0];
      cell.gate.assign(gates.data_ptr<float>() + g * P, gates.data_ptr<float>() + (g + 1) * P);
      evo[size_t(g)].push_back(std::move(cell));
    }
  }
  WriteGateGrid(out + "/gates_over_training.png", "spatial gates per group (rows) over training (columns)", evo, rows,
                steps);
}

/// The plan of a checkpoint evaluation: encoding and the causal protocols timed on one small
/// batch of the model itself, the estimators by PlanEstimators.
std::vector<PlanItem> PlanCheckpoint(LoadedModel& m, const data::EpisodeStore& store, const PairSets& sets,
                                     int64_t ood_pairs, const pb::EvalConfig& e) {
  const int N = int(m.cfg.model().num_groups()), S = m.cfg.data().image_size();
  const int64_t B = std::min<int64_t>(4, e.batch_size());
  torch::NoGradGuard no_grad;  // the model's part only: PlanEstimators trains
  const torch::Device device = model::DeviceOf(*m.model);
  const auto x = torch::randn({B, 3, S, S}).to(device), x1 = torch::randn({B, 3, S, S}).to(device);
  const auto lat = m.model->Encode(x, x1);
  const auto c = m.model->EncodeFrames(x, x1).first.c;
  const double encode = SecondsPerUnit([&](int k) { for (int i = 0; i < k; ++i) m.model->Encode(x, x1); }) / double(B);
  // A decode of the response matrix: the predictor, then the grouped encoder re-reads the result.
  const double decode = SecondsPerUnit([&](int k) {
    for (int i = 0; i < k; ++i) m.model->grouped_encoder(c, m.model->Predict(c, lat.a).z);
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
  shape.units = int(lat.a.size(1) * lat.a.size(2) * lat.a.size(3));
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

namespace {
// The stride of held-out store k of n for a run (issue 12): that of the training source with the
// same path, else of training source k when the run trained on n sources, else data.stride.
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
}  // namespace

int EvalCheckpoint(const EvalArgs& args, const Ranks& ranks) {
  const double t_start = Now();
  Clock clock;
  GDLAM_CHECK(!args.data.empty(), "gdlam eval --checkpoint needs --data (held-out episodes)");
  std::unique_ptr<StagedDir> stage;
  if (ranks.root()) stage = std::make_unique<StagedDir>(args.out);  // bad --out fails before any work
  LoadedModel m = LoadCheckpointModel(args.checkpoint, args.weights, {});
  m.model->to(model::ParseDeviceFlag(args.device, ranks.local_rank));  // loaded on the CPU; every step follows the model
  m.cfg = ResolveConfig(m.cfg, m.dir, args);
  const pb::DataConfig trained = m.cfg.data();  // before the stride is set for args.data
  if (args.stride > 0) {
    m.cfg.mutable_data()->set_stride(args.stride);
  } else if (m.cfg.data().sources_size() > 0) {  // a run on a mixture: the stride of the source it belongs to
    std::string from;
    m.cfg.mutable_data()->set_stride(StrideFor(m.cfg.data(), args.data, 0, 1, &from));
    if (ranks.root()) spdlog::info("eval: {} at stride {} ({})", args.data, m.cfg.data().stride(), from);
  }
  const pb::EvalConfig& e = m.cfg.eval();
  SetThreads(e, ranks);
  const auto store = data::EpisodeStore::Open(args.data);
  CheckDataMatchesModel(*store, m);
  const data::PairIndex index(*store, m.cfg.data().stride());
  json report, notes = json::array(), skipped = json::array();
  const PairSets sets = ChoosePairs(index.size(), e, &notes);
  GDLAM_CHECK(sets.probe.size() >= 10 && sets.causal.size() >= 4,
              "{}: {} pair(s) at stride {} are too few to evaluate (need at least 10 probing and 4 causal pairs)",
              args.data, index.size(), m.cfg.data().stride());
  std::unique_ptr<data::EpisodeStore> ood_store;
  if (!args.ood.empty()) {  // checked before the long steps
    ood_store = data::EpisodeStore::Open(args.ood);
    CheckDataMatchesModel(*ood_store, m);
  }
  std::vector<uint64_t> probe_and_mi = sets.probe;
  probe_and_mi.insert(probe_and_mi.end(), sets.mi.begin(), sets.mi.end());
  if (ranks.root()) AnnouncePlan(PlanCheckpoint(m, *store, sets, ood_store ? int64_t(e.mi_pairs()) : 0, e));
  auto encoding = [](const std::string& what) -> Progress::Callback { return Progress::Counter("eval: " + what, "pairs"); };
  const EncodedPairs enc = clock.Time("encoding held-out pairs", [&] {
    return EncodePairs(m, *store, probe_and_mi, e.batch_size(), e.seed(), ranks, encoding("encoding held-out pairs"));
  });
  EncodedPairs ood;
  if (ood_store) {
    std::string from = "the ID data's stride";
    const int ood_stride = trained.sources_size() > 0 ? StrideFor(trained, args.ood, 0, 1, &from) : m.cfg.data().stride();
    if (ranks.root() && trained.sources_size() > 0) spdlog::info("eval: OOD {} at stride {} ({})", args.ood, ood_stride, from);
    const data::PairIndex ood_index(*ood_store, ood_stride);
    const auto perm = Permutation(int(ood_index.size()), Mix(e.seed() ^ 0x4F4F44ull));
    std::vector<uint64_t> ids;
    for (size_t i = 0; i < std::min<size_t>(perm.size(), size_t(e.mi_pairs())); ++i) ids.push_back(uint64_t(perm[i]));
    const int id_stride = m.cfg.data().stride();
    m.cfg.mutable_data()->set_stride(ood_stride);  // EncodePairs pairs frames at the config's stride
    ood = clock.Time("encoding OOD pairs", [&] {
      return EncodePairs(m, *ood_store, ids, e.batch_size(), e.seed(), ranks, encoding("encoding OOD pairs"));
    });
    m.cfg.mutable_data()->set_stride(id_stride);
    report["sets_ood_pairs"] = ids.size();
  }
  // Per-group sigma for the noise intervention, from the probing set (rank 0), sent to all.
  std::vector<double> sigma;
  if (ranks.root()) {
    const int64_t np = int64_t(sets.probe.size());
    auto codes = torch::from_blob(const_cast<float*>(enc.code.data()), {np, enc.groups, enc.units}, torch::kFloat);
    sigma = GroupStd(SubjectCode(codes.unsqueeze(2)));
  }
  BroadcastDoubles(ranks, &sigma);
  const bool masks = !store->mask_names().empty();  // the synthetic world's cause masks
  const CausalResult causal = clock.Time("causal protocols, fidelity, gate leakage", [&] {
    return RunCausal(m, *store, sets.causal, sigma, e, ranks, masks);
  });
  if (!ranks.root()) return 0;

  const std::string out = stage->path();
  const std::string name = args.name.empty() ? "GDLAM (ours)" : args.name;
  report["model_name"] = name;
  report["source"] = {{"checkpoint", m.dir}, {"step", m.manifest.step()}, {"checkpoint_hash", m.hash}, {"data", args.data}};
  if (!args.ood.empty()) report["source"]["ood"] = args.ood;
  report["seeds"] = Seeds(e);
  report["sets"] = {{"probe", sets.probe.size()}, {"mi", sets.mi.size()}, {"causal", sets.causal.size()}};
  if (!args.ood.empty()) report["sets"]["ood"] = ood.n;
  WriteCsv(out + "/pairs_probe.csv", sets.probe);
  WriteCsv(out + "/pairs_mi.csv", sets.mi);
  WriteCsv(out + "/pairs_causal.csv", sets.causal);

  // Split the encodings into the probing and MI sets (rows are in probe_and_mi order).
  const int64_t np = int64_t(sets.probe.size()), nm = int64_t(sets.mi.size());
  const CodeSet all = GroupedCodes(enc);
  CodeSet probe = all;
  probe.codes = all.codes.topRows(np);
  const Matrix z_mi = all.codes.bottomRows(nm);
  const Matrix actions = enc.Actions(), factors = enc.Factors();

  report["disentanglement"] = json::object();
  if (enc.action_dim > 0) {
    std::vector<std::string> names = {"dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"};
    if (enc.action_dim != 7) {
      names.clear();
      for (int k = 0; k < enc.action_dim; ++k) names.push_back("a" + std::to_string(k));
    }
    report["disentanglement"]["net_action"] = Disentanglement(probe, actions.topRows(np), names,
                                                              "the net relative action (Appendix B)", e, out, "net_action", &clock);
  } else {
    skipped.push_back({{"metric", "Modularity, MIG, DCI against the action; MI (KSG, MINE, BA); linear probe"},
                       {"reason", args.data + " holds no actions"}});
  }
  if (enc.num_factors > 0) {
    report["disentanglement"]["synthetic_factors"] = Disentanglement(
        probe, factors.topRows(np), store->factor_names(), "the synthetic world's ground-truth factors", e, out,
        "synthetic_factors", &clock);
  }
  if (enc.action_dim > 0) {
    if (nm < 10) {
      skipped.push_back({{"metric", "MI estimators and linear probe"}, {"reason", fmt::format("only {} MI pairs", nm)}});
    } else {
      Matrix z_ood, a_ood;
      const bool with_ood = !args.ood.empty() && ood.action_dim == enc.action_dim && ood.n > 0;
      if (!args.ood.empty() && !with_ood)
        skipped.push_back({{"metric", "OOD linear probe"}, {"reason", args.ood + " holds no matching actions"}});
      if (with_ood) z_ood = ood.Pooled(), a_ood = ood.Actions();
      report["information"] = Information(z_mi, actions.bottomRows(nm), with_ood ? &z_ood : nullptr,
                                          with_ood ? &a_ood : nullptr, e, "net relative action (Appendix B)", out, &clock);
      ProbePicture(report["information"], out, name);
    }
  } else if (!args.ood.empty()) {
    skipped.push_back({{"metric", "OOD linear probe"}, {"reason", args.data + " holds no actions"}});
  }

  // Causal protocols.
  json c;
  c["half_split"] = m.cfg.model().num_groups() == 1;
  c["noise"] = ResponseJson(causal.noise);
  c["resample"] = ResponseJson(causal.resample);
  c["swap"] = ResponseJson(causal.swap);
  const auto Mn = MatrixOf(c["noise"]), Ms = MatrixOf(c["swap"]);
  double max_diff = 0;
  for (size_t i = 0; i < Mn.size(); ++i) max_diff = std::max(max_diff, std::fabs(Mn[i] - Ms[i]));
  c["swap_max_diff"] = max_diff;
  {
    const int Ng = causal.noise.front().groups;
    const int64_t rows = int64_t(sets.causal.size());
    CodeSet cs;
    cs.codes = Matrix(rows, int64_t(causal.codes.size()) / rows);
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t j = 0; j < cs.codes.cols(); ++j) cs.codes(i, j) = causal.codes[size_t(i * cs.codes.cols() + j)];
    cs.groups.assign(size_t(Ng), int(cs.codes.cols()) / Ng);
    c["cross_r2"] = CrossR2Stat(cs, e, &clock);
  }
  report["causal"] = c;
  WriteMatrixHeatmap(out + "/response_matrix.png", "response matrix M (noise; Appendix H)", Mn, causal.noise.front().groups,
                     "row i: responding group", "column j: intervened group");
  WriteMatrixHeatmap(out + "/swap_matrix.png", "group-swap sweep matrix (Appendix H)", Ms, causal.swap.front().groups,
                     "row i: responding group", "column k: swapped group");
  const auto& f = causal.fidelity;
  report["fidelity"] = {{"tokenizer_mse", f.tokenizer_mse / f.count}, {"tokenizer_cos", f.tokenizer_cos / f.count},
                        {"latent_mse", f.latent_mse / f.count}, {"latent_cos", f.latent_cos / f.count},
                        {"pairs", f.count}};
  if (causal.gate_count > 0) {
    json mean = json::array(), cover = json::array();
    for (size_t k = 0; k < causal.gate_mean.size(); ++k) {
      mean.push_back(causal.gate_mean[k] / causal.gate_count);
      cover.push_back(causal.gate_coverage[k] / causal.gate_count);
    }
    report["gate_maps"] = {{"mean", mean}, {"coverage", cover}, {"distance", causal.gate_distance / causal.gate_count},
                           {"pairs", causal.gate_count}};
  }
  if (causal.leak_count > 0) {
    report["gate_leakage"] = causal.leak_sum / causal.leak_count;
  } else {
    skipped.push_back({{"metric", "gate leakage (Table \"Sensitivity\")"},
                       {"reason", args.data + " has no background masks (only the synthetic world has them)"}});
  }
  clock.Time("pictures", [&] {
    GatePictures(causal, m, *store, sets.causal, args, out);
    const fs::path run = fs::path(m.dir).parent_path() / "metrics.jsonl";
    WriteLossCurves(out + "/loss_curves.png", run.string());
  });
  report["skipped"] = skipped;
  if (report.contains("information") && report["information"].contains("probe_pca_note"))
    notes.push_back(report["information"]["probe_pca_note"]);
  report["notes"] = notes;
  report["conventions"] = Conventions();
  report["timings_s"] = clock.ToJson();
  report["timings_s"]["total"] = Now() - t_start;
  report["files"] = ListedFiles(out);
  report["config"] = config::ToText(m.cfg);
  WriteReport(out, report);
  stage->Commit();
  std::fputs(RenderMarkdown(report).c_str(), stdout);
  std::printf("\neval: report written to %s/report.md (and report.json) in %.1f s\n", args.out.c_str(), Now() - t_start);
  return 0;
}

// ---------------------------------------------------------------------------------------------
// The codes form.

int EvalCodes(const EvalArgs& args) {
  const double t_start = Now();
  Clock clock;
  GDLAM_CHECK(!args.factors.empty(), "gdlam eval --codes needs --factors (the factors or actions [N, K] to score against)");
  const pb::Config cfg = args.config_path.empty() ? config::LoadFromString("", "(defaults)", args.overrides)
                                                  : config::Load(args.config_path, args.overrides);
  pb::EvalConfig e = cfg.eval();
  if (!e.ba().has_lr()) e.mutable_ba()->set_lr(5e-5);
  SetThreads(e, Ranks{});
  CodeSet cs;
  cs.codes = ReadMatrix(args.codes, args.codes_key, "--codes");
  const Matrix factors = ReadMatrix(args.factors, args.factors_key, "--factors");
  GDLAM_CHECK(cs.codes.rows() == factors.rows(), "--codes {} has {} rows but --factors {} has {}: row i of both must be "
              "the same sample", args.codes, cs.codes.rows(), args.factors, factors.rows());
  GDLAM_CHECK(cs.codes.rows() >= 10, "--codes {}: {} samples are too few to evaluate (need at least 10)", args.codes,
              cs.codes.rows());
  try {
    cs.groups = ParseGroups(args.groups, int(cs.codes.cols()));
  } catch (const UserError& e) {
    throw UserError(fmt::format("--groups: {}", e.what()));
  }
  StagedDir stage(args.out);
  {
    EvalShape shape;
    shape.probe_pairs = shape.mi_pairs = shape.cross_pairs = cs.codes.rows();
    shape.units = int(cs.codes.cols());
    shape.cross_groups = std::max<int>(2, int(cs.groups.size()));
    shape.action_dim = int(factors.cols());
    shape.factor_sets = {int(factors.cols())};
    AnnouncePlan(PlanEstimators(e, shape));
  }
  const std::string out = stage.path();
  const std::string name = args.name.empty() ? fs::path(args.codes).stem().string() : args.name;
  json report, skipped = json::array();
  report["model_name"] = name;
  report["source"] = {{"codes", args.codes}, {"factors", args.factors}, {"groups", cs.groups}};
  report["seeds"] = Seeds(e);
  report["sets"] = {{"probe", cs.codes.rows()}, {"mi", cs.codes.rows()}};
  std::vector<std::string> names;
  for (int k = 0; k < factors.cols(); ++k) names.push_back("f" + std::to_string(k));
  report["disentanglement"] = {{"factors", Disentanglement(cs, factors, names, "given factors", e, out, "factors", &clock)}};
  report["information"] = Information(cs.codes, factors, nullptr, nullptr, e, "the given factors", out, &clock);
  CodeSet cross = cs;
  if (cs.groups.size() == 1) {  // Appendix H: a monolithic code is split in half
    GDLAM_CHECK(cs.codes.cols() >= 2, "--codes {}: one unit cannot be split into halves for Cross-R^2", args.codes);
    cross.groups = {int(cs.codes.cols()) / 2, int(cs.codes.cols()) - int(cs.codes.cols()) / 2};
  }
  report["causal"] = {{"cross_r2", CrossR2Stat(cross, e, &clock)}, {"half_split", cs.groups.size() == 1}};
  skipped.push_back({{"metric", "response matrix, group-swap sweep, next-frame fidelity, gate maps and leakage"},
                     {"reason", "they intervene on a model; a codes file has none (use --checkpoint)"}});
  skipped.push_back({{"metric", "OOD linear probe"}, {"reason", "needs a model to encode OOD data"}});
  report["skipped"] = skipped;
  report["notes"] = json::array();
  if (report.contains("information") && report["information"].contains("probe_pca_note"))
    report["notes"].push_back(report["information"]["probe_pca_note"]);
  report["conventions"] = Conventions();
  report["timings_s"] = clock.ToJson();
  report["timings_s"]["total"] = Now() - t_start;
  report["files"] = ListedFiles(out);
  WriteReport(out, report);
  stage.Commit();
  std::fputs(RenderMarkdown(report).c_str(), stdout);
  std::printf("\neval: report written to %s/report.md (and report.json) in %.1f s\n", args.out.c_str(), Now() - t_start);
  return 0;
}

/// Runs `body` on every rank; a UserError on any rank is printed (by that rank) and, under MPI
/// with several ranks, ends the whole job, since its peers may wait in a collective.
int Guarded(const Ranks& ranks, const std::function<int()>& body) {
  int code = 0;
  try {
    code = body();
  } catch (const UserError& e) {
    std::fprintf(stderr, "gdlam: error: %s\n", e.what());
    if (ranks.mpi && ranks.size > 1) MPI_Abort(MPI_COMM_WORLD, 1);
    code = 1;
  }
  FinalizeRanks(ranks);
  return code;
}

}  // namespace

namespace {
// Every number of a report, keyed by its path ("causal.cross_r2.mean"), bookkeeping left out.
void Flatten(const json& j, const std::string& prefix, std::map<std::string, double>* out) {
  static const std::set<std::string> skip = {"timings_s", "files", "config", "seeds", "sets", "conventions",
                                             "notes", "skipped", "source", "model_name"};
  if (j.is_number()) {
    (*out)[prefix] = j.get<double>();
  } else if (j.is_object()) {
    for (auto it = j.begin(); it != j.end(); ++it)
      if (prefix.empty() ? !skip.count(it.key()) : true) Flatten(it.value(), prefix.empty() ? it.key() : prefix + "." + it.key(), out);
  }
}

int EvalSources(const EvalArgs& args, const Ranks& ranks) {
  pb::Manifest manifest;
  std::string why;
  const std::string dir = ResolveCheckpointDir(args.checkpoint);
  GDLAM_CHECK(checkpoints::VerifyCheckpoint(dir, &manifest, &why), "{}: {}", dir, why);
  const pb::Config run = config::LoadFromString(manifest.config_text(), dir + "/manifest.pb (config)", {});
  if (ranks.root()) {
    std::error_code ec;
    fs::create_directories(args.out, ec);
    GDLAM_CHECK(fs::is_directory(args.out), "--out {}: cannot create the directory: {}", args.out, ec.message());
  }
  std::vector<std::string> labels;
  std::vector<int> strides;
  std::vector<std::map<std::string, double>> numbers;
  for (size_t k = 0; k < args.sources.size(); ++k) {
    EvalArgs a = args;
    a.sources.clear();
    a.data = args.sources[k];
    std::string from;
    a.stride = StrideFor(run.data(), a.data, k, args.sources.size(), &from);
    labels.push_back(fmt::format("{}_{}", k, fs::path(a.data).lexically_normal().filename().string()));
    a.out = (fs::path(args.out) / labels.back()).string();
    strides.push_back(a.stride);
    if (ranks.root()) spdlog::info("eval source {} of {}: {} at stride {} ({}) into {}", k + 1, args.sources.size(), a.data,
                                   a.stride, from, a.out);
    const int rc = EvalCheckpoint(a, ranks);
    if (rc != 0) return rc;
    if (ranks.root()) {
      const auto path = fs::path(a.out) / "report.json";
      std::ifstream in(path);
      std::map<std::string, double> flat;
      try {
        Flatten(json::parse(in), "", &flat);
      } catch (const json::exception& e) {
        throw UserError(fmt::format("{}: cannot read the report just written: {}", path.string(), e.what()));
      }
      numbers.push_back(std::move(flat));
    }
  }
  if (!ranks.root()) return 0;
  json out = json::object();
  std::set<std::string> keys;
  for (size_t k = 0; k < labels.size(); ++k) {
    out[labels[k]] = {{"data", args.sources[k]}, {"stride", strides[k]}, {"report", labels[k] + "/report.json"},
                      {"numbers", numbers[k]}};
    for (const auto& [key, v] : numbers[k]) keys.insert(key);
  }
  std::string md = "# Evaluation per source\n\nOne whole evaluation per held-out store (`gdlam eval --data` given "
                   "several times); each directory holds its report.md.\n\n| number |";
  for (const auto& l : labels) md += " " + l + " |";
  md += "\n|---|";
  for (size_t k = 0; k < labels.size(); ++k) md += "---|";
  md += "\n| stride |";
  for (int s : strides) md += fmt::format(" {} |", s);
  for (const auto& key : keys) {
    md += "\n| " + key + " |";
    for (const auto& n : numbers) md += n.count(key) ? fmt::format(" {:.4g} |", n.at(key)) : " |";
  }
  md += "\n";
  WriteFileAtomic((fs::path(args.out) / "sources.json").string(), out.dump(2) + "\n");
  WriteFileAtomic((fs::path(args.out) / "sources.md").string(), md);
  std::printf("eval: %zu sources evaluated; side by side in %s/sources.md\n", labels.size(), args.out.c_str());
  return 0;
}
}  // namespace

int RunEval(const EvalArgs& args) {
  GDLAM_CHECK(args.checkpoint.empty() != args.codes.empty(), "gdlam eval takes exactly one of --checkpoint and --codes");
  GDLAM_CHECK(!args.out.empty(), "gdlam eval needs --out (the report directory)");
  const Ranks ranks = InitRanks();
  if (!ranks.root()) spdlog::set_level(spdlog::level::warn);  // rank 0 reports progress
  return Guarded(ranks, [&] {
    if (!args.codes.empty()) return ranks.root() ? EvalCodes(args) : 0;
    if (!args.sources.empty()) return EvalSources(args, ranks);
    return EvalCheckpoint(args, ranks);
  });
}

int RunEncode(const EncodeArgs& args) {
  const Ranks ranks = InitRanks();
  if (!ranks.root()) spdlog::set_level(spdlog::level::warn);
  return Guarded(ranks, [&] {
    const double t0 = Now();
    CheckEvalOverrides(args.overrides);
    const auto parent = fs::absolute(args.out).parent_path();
    GDLAM_CHECK(fs::is_directory(parent), "--out {}: the directory {} does not exist", args.out, parent.string());
    GDLAM_CHECK(!fs::is_directory(args.out), "--out {}: is a directory (expected an .h5 file name)", args.out);
    LoadedModel m = LoadCheckpointModel(args.checkpoint, args.weights, args.overrides);
    SetThreads(m.cfg.eval(), ranks);
    m.model->to(model::ParseDeviceFlag(args.device, ranks.local_rank));  // loaded on the CPU; EncodePairs follows the model
    if (m.cfg.data().sources_size() > 0) {  // a run on a mixture: the stride of the source it belongs to
      std::string from;
      m.cfg.mutable_data()->set_stride(StrideFor(m.cfg.data(), args.data, 0, 1, &from));
      if (ranks.root()) spdlog::info("encode: {} at stride {} ({})", args.data, m.cfg.data().stride(), from);
    }
    const auto store = data::EpisodeStore::Open(args.data);
    CheckDataMatchesModel(*store, m);
    const data::PairIndex index(*store, m.cfg.data().stride());
    GDLAM_CHECK(index.size() > 0, "{}: no pairs at stride {} (episodes shorter than the stride?)", args.data,
                m.cfg.data().stride());
    std::vector<uint64_t> ids(index.size());
    for (uint64_t i = 0; i < index.size(); ++i) ids[i] = i;  // every pair, episode by episode
    const int batch = args.batch_size > 0 ? args.batch_size : m.cfg.eval().batch_size();
    const auto enc = EncodePairs(m, *store, ids, batch, m.cfg.eval().seed(), ranks, Progress::Counter("encode", "pairs"));
    if (!ranks.root()) return 0;
    WriteEncodeFile(args.out, enc, m, args.data);
    std::printf("encode: %lld pairs of %zu episodes, %d groups x %d units, written to %s in %.1f s\n", (long long)enc.n,
                store->episodes().size(), enc.groups, enc.units, args.out.c_str(), Now() - t0);
    return 0;
  });
}

}  // namespace gdlam::eval
