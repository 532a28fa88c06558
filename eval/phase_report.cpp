#include "eval/phase_report.h"

#include <unistd.h>

#include <algorithm>
#include <filesystem>

#include "common/atomic_file.h"  // WriteFileAtomic, FsyncPath
#include "common/error.h"        // GDLAM_CHECK
#include "common/npy.h"          // WriteNpy

namespace gdlam::eval {

namespace fs = std::filesystem;

StagedDir::StagedDir(std::string final_dir) : final_(std::move(final_dir)) {
  GDLAM_CHECK(!fs::exists(final_) || fs::is_directory(final_), "--out {}: exists and is not a directory", final_);
  const auto parent = fs::absolute(final_).parent_path();
  GDLAM_CHECK(fs::is_directory(parent), "--out {}: the directory {} does not exist", final_, parent.string());
  stage_ = final_ + fmt::format(".tmp-{}", ::getpid());
  std::error_code ec;
  fs::remove_all(stage_, ec);
  fs::create_directories(stage_, ec);
  GDLAM_CHECK(!ec, "--out {}: cannot create {} ({})", final_, stage_, ec.message());
}

StagedDir::~StagedDir() {
  std::error_code ec;
  if (!committed_) fs::remove_all(stage_, ec);
}

void StagedDir::Commit() {
  std::error_code ec;
  fs::remove_all(final_, ec);
  fs::rename(stage_, final_, ec);
  GDLAM_CHECK(!ec, "--out {}: cannot move the finished report into place ({})", final_, ec.message());
  FsyncPath(fs::absolute(final_).parent_path().string());
  committed_ = true;
}

void WriteCsv(const std::string& path, const std::vector<uint64_t>& v) {
  std::string text;
  for (uint64_t x : v) text += std::to_string(x) + "\n";
  WriteFileAtomic(path, text);
}

void WriteFloatsNpy(const std::string& path, const std::vector<float>& v) { WriteNpy(path, {int64_t(v.size())}, v.data()); }

json ListedFiles(const std::string& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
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

}  // namespace gdlam::eval
