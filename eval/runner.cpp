#include "eval/runner.h"

#include <google/protobuf/util/message_differencer.h>
#include <mpi.h>
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>

#include "checkpoints/checkpoint.h"       // VerifyCheckpoint
#include "common/atomic_file.h"          // WriteFileAtomic
#include "common/error.h"                // UserError, GDLAM_CHECK
#include "common/progress.h"             // Progress
#include "common/threads.h"              // ChooseThreads
#include "config/config.h"               // Load, LoadFromString, ToText
#include "data/pair_loader.h"            // PairIndex
#include "eval/checkpoint_model.h"       // LoadCheckpointModel
#include "eval/codes_io.h"               // ReadMatrix, ParseGroups
#include "eval/distributed.h"            // Ranks
#include "eval/encode.h"                 // EncodePairs
#include "eval/causal.h"                 // GateKind
#include "eval/phase_causal.h"           // RunCausal, ReportCausal
#include "eval/phase_common.h"           // Clock, Seeds
#include "eval/phase_disentanglement.h"  // Disentanglement
#include "eval/phase_encoding.h"         // ChoosePairs, StrideFor, PlanCheckpoint
#include "eval/phase_information.h"      // Information, CrossR2Stat
#include "eval/phase_pictures.h"         // GatePictures, ProbePicture
#include "eval/phase_report.h"           // StagedDir
#include "eval/pictures.h"               // WriteLossCurves
#include "eval/plan.h"                   // AnnouncePlan
#include "eval/report.h"                 // WriteReport, RenderMarkdown
#include "eval/split.h"                  // Permutation
#include "model/device.h"                // ParseDeviceFlag

// The phases of an evaluation, in order, each in its own file: encoding (phase_encoding), the
// disentanglement and information metrics on the codes (phase_disentanglement,
// phase_information), the causal protocols on the model (phase_causal), pictures
// (phase_pictures) and the report directory (phase_report). This file reads the arguments,
// runs the phases and assembles the report.
namespace gdlam::eval {

namespace fs = std::filesystem;

namespace {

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
  const std::string name = args.name.empty() ? m.model->display_name() : args.name;
  report["model_name"] = name;
  report["source"] = {{"checkpoint", m.dir},     {"step", m.manifest.step()}, {"checkpoint_hash", m.hash},
                      {"data", args.data},     {"family", m.model->family()}};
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

  ReportCausal(causal, GateKind(*m.model), e, args.data, out, &clock, &report, &skipped);
  if (!m.model->has_gates())
    skipped.push_back({{"metric", "gate leakage and gate pictures"}, {"reason", m.model->family() + " has no gates"}});
  clock.Time("pictures", [&] {
    if (m.model->has_gates())
      GatePictures(CaptureGateFrames(m, *store, sets.causal, e), m, *store, args.checkpoint, args.weights, out);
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
