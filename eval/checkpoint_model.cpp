#include "eval/checkpoint_model.h"

#include <spdlog/spdlog.h>

#include <filesystem>
#include <fstream>

#include "checkpoints/checkpoint.h"  // VerifyCheckpoint, FindLatestGood, ReadTensors, LoadInto
#include "common/error.h"            // GDLAM_CHECK
#include "config/config.h"           // LoadFromString
#include "model/family.h"            // BuildModel

namespace gdlam::eval {

namespace fs = std::filesystem;

std::string ResolveCheckpointDir(const std::string& path) {
  GDLAM_CHECK(fs::exists(path), "--checkpoint {}: no such file or directory", path);
  if (fs::is_regular_file(path)) {  // a run's `latest` file names its checkpoint directory
    std::ifstream in(path);
    std::string name;
    std::getline(in, name);
    GDLAM_CHECK(!name.empty(), "--checkpoint {}: empty file (expected a run's `latest`, naming a checkpoint)", path);
    return (fs::path(path).parent_path() / name).string();
  }
  if (fs::exists(fs::path(path) / "manifest.pb")) return path;
  std::vector<std::string> problems;
  const auto good = checkpoints::FindLatestGood(path, &problems);
  for (const auto& p : problems) spdlog::warn("{}", p);
  GDLAM_CHECK(good.has_value(), "--checkpoint {}: neither a checkpoint (no manifest.pb) nor a run directory with a "
              "good checkpoint", path);
  return good->first;
}

LoadedModel LoadCheckpointModel(const std::string& path, const std::string& weights,
                                const std::vector<std::string>& overrides) {
  LoadedModel out;
  out.dir = ResolveCheckpointDir(path);
  std::string problem;
  GDLAM_CHECK(checkpoints::VerifyCheckpoint(out.dir, &out.manifest, &problem), "checkpoint {}", problem);
  out.cfg = config::LoadFromString(out.manifest.config_text(), out.dir + "/manifest.pb (config)", overrides);
  for (const auto& f : out.manifest.files())
    if (f.name() == "model.h5") out.hash = fmt::format("crc32c:{:08x}", f.crc32c());
  GDLAM_CHECK(!out.hash.empty(), "checkpoint {}: the manifest lists no model.h5", out.dir);

  // The trainer seeds before building, so a random-weight tokenizer is rebuilt bit for bit.
  torch::manual_seed(int64_t(out.cfg.train().seed()));
  out.model = model::BuildModel(out.cfg, weights);
  out.model->eval();
  checkpoints::NamedTensors trainable;
  std::vector<torch::Tensor> frozen;
  for (auto& item : out.model->named_parameters()) {
    if (item.value().requires_grad()) trainable.emplace_back(item.key(), item.value());
    else frozen.push_back(item.value());
  }
  const uint32_t tok = checkpoints::TensorsCrc(frozen);
  GDLAM_CHECK(!out.manifest.has_tokenizer_crc32c() || out.manifest.tokenizer_crc32c() == tok,
              "checkpoint {}: the tokenizer weights differ from the ones the run trained with (crc {:08x}, run {:08x}); "
              "pass the same --weights as for training", out.dir, tok, out.manifest.tokenizer_crc32c());
  {
    torch::NoGradGuard no_grad;
    checkpoints::LoadInto(checkpoints::ReadTensors(out.dir + "/model.h5"), trainable, out.dir + "/model.h5");
  }
  for (auto& p : out.model->parameters()) p.set_requires_grad(false);
  return out;
}

}  // namespace gdlam::eval
