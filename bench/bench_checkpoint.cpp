// Checkpoint write and verify time for a config's model (issue 4): model + AdamW moments to HDF5,
// commit (checksums, manifest, fsync, rename), then verify every checksum. Prints seconds and bytes.
// Usage: bench_checkpoint [--config configs/smoke.pbtxt]
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>

#include <unistd.h>  // fsync

#include "checkpoints/checkpoint.h"  // WriteTensors, CommitCheckpoint, VerifyCheckpoint
#include "config/config.h"           // config::Load
#include "model/gdlam_model.h"       // GdlamModel
#include "worker/adamw.h"            // AdamW

using namespace gdlam;
using Clock = std::chrono::steady_clock;
static double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

int main(int argc, char** argv) {
  std::string path = "configs/smoke.pbtxt";
  for (int i = 1; i + 1 < argc; i += 2)
    if (!std::strcmp(argv[i], "--config")) path = argv[i + 1];
  const auto cfg = config::Load(path);
  model::GdlamModel m(cfg);
  std::vector<std::pair<std::string, torch::Tensor>> params;
  for (auto& item : m->named_parameters())
    if (item.value().requires_grad()) params.emplace_back(item.key(), item.value());
  worker::AdamW opt(params, 0.9, 0.999, 1e-8, 0.01);
  const auto run = (std::filesystem::temp_directory_path() / "gdlam_bench_ckpt").string();
  std::filesystem::remove_all(run);
  std::filesystem::create_directories(run);
  double write = 1e30, verify = 1e30;
  uint64_t bytes = 0;
  for (int rep = 0; rep < 3; ++rep) {
    auto t0 = Clock::now();
    const auto tmp = checkpoints::BeginCheckpoint(run, rep + 1);
    checkpoints::WriteTensors(tmp + "/model.h5", params);
    checkpoints::NamedTensors mom;
    for (size_t i = 0; i < params.size(); ++i) {
      mom.emplace_back("exp_avg:" + params[i].first, opt.exp_avg()[i]);
      mom.emplace_back("exp_avg_sq:" + params[i].first, opt.exp_avg_sq()[i]);
    }
    checkpoints::WriteTensors(tmp + "/optimizer.h5", mom, {{"adamw_step", 0}});
    pb::Manifest man;
    man.set_step(rep + 1);
    const auto dir = checkpoints::CommitCheckpoint(run, tmp, man);
    write = std::min(write, Since(t0));
    t0 = Clock::now();
    pb::Manifest back;
    std::string why;
    if (!checkpoints::VerifyCheckpoint(dir, &back, &why)) return std::fprintf(stderr, "%s\n", why.c_str()), 1;
    verify = std::min(verify, Since(t0));
    bytes = 0;
    for (const auto& f : back.files()) bytes += f.bytes();
  }
  // The same bytes written plainly: one sequential fwrite of every tensor and one fsync (the
  // checkpoint also fsyncs), best of 3; the ratio is the checkpoint format's cost.
  double plain = 1e30;
  const auto plain_path = run + "/plain.bin";
  for (int rep = 0; rep < 3; ++rep) {
    auto t0 = Clock::now();
    FILE* f = std::fopen(plain_path.c_str(), "wb");
    if (!f) return std::fprintf(stderr, "cannot write %s\n", plain_path.c_str()), 1;
    for (const auto& [name, p] : params) std::fwrite(p.data_ptr<float>(), sizeof(float), size_t(p.numel()), f);
    for (int k = 0; k < 2; ++k)
      for (size_t i = 0; i < params.size(); ++i) {
        const auto& t = k == 0 ? opt.exp_avg()[i] : opt.exp_avg_sq()[i];
        std::fwrite(t.data_ptr<float>(), sizeof(float), size_t(t.numel()), f);
      }
    std::fflush(f);
    ::fsync(fileno(f));
    std::fclose(f);
    plain = std::min(plain, Since(t0));
  }
  const double plain_bytes = double(std::filesystem::file_size(plain_path));
  std::filesystem::remove_all(run);
  std::printf("checkpoint %s: %.2f MB, write+commit %.1f ms (%.0f MB/s), verify %.1f ms (%.0f MB/s)\n", path.c_str(),
              bytes / 1e6, write * 1e3, bytes / 1e6 / write, verify * 1e3, bytes / 1e6 / verify);
  std::printf("plain write of the tensor bytes: %.2f MB, %.1f ms (%.0f MB/s); checkpoint / plain write = %.3f\n",
              plain_bytes / 1e6, plain * 1e3, plain_bytes / 1e6 / plain, (bytes / write) / (plain_bytes / plain));
  return 0;
}
