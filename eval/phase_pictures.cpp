#include "eval/phase_pictures.h"

#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <algorithm>
#include <filesystem>

#include "checkpoints/checkpoint.h"  // ListCheckpoints, VerifyCheckpoint
#include "data/pair_loader.h"        // PairIndex, FillPairs
#include "model/device.h"            // DeviceOf

namespace gdlam::eval {

namespace fs = std::filesystem;

namespace {

/// Gate maps [B, N, P] on the CPU of the pairs (x_t, x_t1), CPU frames computed on the model's
/// device: eval-mode code on the current frame's tokens.
torch::Tensor PairGates(model::LatentActionModel& m, const torch::Tensor& x_t, const torch::Tensor& x_t1) {
  const torch::Device device = model::DeviceOf(m);
  const auto pair = m.EncodePair(x_t.to(device), x_t1.to(device));
  return m.Gates(pair.frame, pair.code).to(torch::kCPU);
}

}  // namespace

GateFrames CaptureGateFrames(LoadedModel& m, const data::EpisodeStore& store, const std::vector<uint64_t>& pairs,
                             const pb::EvalConfig& e) {
  GateFrames out;
  const int64_t F = std::min<int64_t>(int64_t(pairs.size()), e.gate_frames());
  if (F == 0) return out;
  torch::NoGradGuard no_grad;
  const data::PairIndex index(store, m.cfg.data().stride());
  data::Batch b;
  out.pairs.assign(pairs.begin(), pairs.begin() + F);
  data::FillPairs(store, index, m.cfg.data(), out.pairs, &b);
  const int64_t H = b.height, W = b.width, G = m.model->grid();
  const auto gates = PairGates(*m.model, torch::from_blob(b.x_t.data(), {F, 3, H, W}, torch::kFloat),
                               torch::from_blob(b.x_t1.data(), {F, 3, H, W}, torch::kFloat));  // [F, N, P]
  for (int64_t i = 0; i < F; ++i) {
    GateCell c;
    c.rgb.resize(size_t(H * W * 3));
    store.ReadFrame(b.episode[size_t(i)], b.t[size_t(i)], c.rgb.data());
    c.height = int(H), c.width = int(W), c.grid = int(G);
    out.frames.push_back(std::move(c));
    auto g = gates[i].contiguous();
    out.gates.emplace_back(g.data_ptr<float>(), g.data_ptr<float>() + g.numel());
  }
  return out;
}

void GatePictures(const GateFrames& c, LoadedModel& m, const data::EpisodeStore& store, const std::string& checkpoint,
                  const std::string& weights, const std::string& out) {
  if (c.frames.empty()) return;
  const int N = int(m.model->code_shape().groups);
  const int P = c.frames[0].grid * c.frames[0].grid;
  std::vector<std::vector<GateCell>> cells(static_cast<size_t>(N));
  std::vector<std::string> rows, cols;
  for (int g = 0; g < N; ++g) rows.push_back("g" + std::to_string(g) + (g == m.model->static_group() ? " (s)" : ""));
  for (size_t f = 0; f < c.frames.size(); ++f) {
    cols.push_back("pair " + std::to_string(c.pairs[f]));
    for (int g = 0; g < N; ++g) {
      GateCell cell = c.frames[f];
      cell.gate.assign(c.gates[f].begin() + g * P, c.gates[f].begin() + (g + 1) * P);
      cells[size_t(g)].push_back(std::move(cell));
    }
  }
  WriteGateGrid(out + "/gates.png", "spatial gates per group (rows) on held-out frames (columns)", cells, rows, cols);

  if (!fs::is_directory(checkpoint) || fs::exists(fs::path(checkpoint) / "manifest.pb")) return;
  // The run's good checkpoints up to the evaluated one (a damaged one is skipped with a warning).
  std::vector<checkpoints::Listed> list;
  for (const auto& ck : checkpoints::ListCheckpoints(checkpoint)) {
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
    LoadedModel mk = LoadCheckpointModel(ck.dir, weights, {});
    mk.model->to(model::DeviceOf(*m.model));
    torch::NoGradGuard no_grad;
    data::FillPairs(store, index, mk.cfg.data(), {c.pairs[0]}, &b);
    auto gates = PairGates(*mk.model, torch::from_blob(b.x_t.data(), {1, 3, b.height, b.width}, torch::kFloat),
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

void ProbePicture(const json& info, const std::string& out, const std::string& name) {
  if (!info.contains("probe_nmse_ood")) return;
  Series s{name, {0, 1}, {info["probe_nmse_id"]["mean"].get<double>(), info["probe_nmse_ood"]["mean"].get<double>()}};
  Series c{"shuffled control (ID)", {0}, {info["control"]["probe_nmse"]["mean"].get<double>()}};
  WriteLinePlot(out + "/probe_id_ood.png", "linear probe NMSE, in-distribution vs OOD", "", "NMSE", {s, c}, false,
                {"ID", "OOD"});
}

}  // namespace gdlam::eval
