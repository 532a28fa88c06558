#include "eval/encode.h"

#include <torch/torch.h>

#include <algorithm>

#include "common/atomic_file.h"  // AtomicFile
#include "common/error.h"        // GDLAM_CHECK
#include "config/config.h"       // ToText
#include "common/hdf5_util.h"      // h5::
#include "data/pair_loader.h"    // PairIndex, FillPairs
#include "eval/device_reads.h"   // DeviceReads
#include "model/device.h"        // DeviceOf

namespace gdlam::eval {


namespace {

Matrix ToMatrix(const std::vector<float>& v, int64_t rows, int64_t cols) {
  Matrix m(rows, cols);
  for (int64_t i = 0; i < rows; ++i)
    for (int64_t j = 0; j < cols; ++j) m(i, j) = double(v[size_t(i * cols + j)]);
  return m;
}

void Append(std::vector<float>* dst, const std::vector<float>& src) { dst->insert(dst->end(), src.begin(), src.end()); }

}  // namespace

Matrix EncodedPairs::Pooled() const { return ToMatrix(code, n, int64_t(groups) * units); }
Matrix EncodedPairs::Actions() const { return ToMatrix(net_action, n, action_dim); }
Matrix EncodedPairs::Factors() const { return ToMatrix(factors, n, num_factors); }

void CheckDataMatchesModel(const data::EpisodeStore& store, const LoadedModel& m) {
  const int S = m.cfg.data().image_size();
  GDLAM_CHECK(store.height() == S && store.width() == S,
              "{}: frames are {}x{} but checkpoint {} was trained on {}x{} (data.image_size); regenerate or re-ingest "
              "the data at {} px", store.path(), store.width(), store.height(), m.dir, S, S, S);
}

EncodedPairs EncodePairs(LoadedModel& m, const data::EpisodeStore& store, const std::vector<uint64_t>& pairs,
                         int batch_size, uint64_t seed, const Ranks& ranks, const gdlam::Progress::Callback& progress) {
  CheckDataMatchesModel(store, m);
  const data::PairIndex index(store, m.cfg.data().stride());
  const auto [begin, end] = ranks.BatchSlice(int64_t(pairs.size()), batch_size);
  EncodedPairs local;
  const auto shape = m.model->code_shape();
  local.groups = int(shape.groups);
  local.variational = m.model->variational();
  local.action_dim = store.action_dim();
  local.num_factors = int(store.factor_names().size());
  torch::NoGradGuard no_grad;
  const torch::Device device = model::DeviceOf(*m.model);  // --device moved it
  DeviceReads reads;  // the codes land in `local` at the one wait after the loop
  data::Batch b;
  for (int64_t s = begin; s < end; s += batch_size) {
    const int64_t e = std::min<int64_t>(end, s + batch_size);
    std::vector<uint64_t> ids(pairs.begin() + s, pairs.begin() + e);
    data::FillPairs(store, index, m.cfg.data(), ids, &b);
    const int64_t B = b.size, H = b.height, W = b.width;
    auto x_t = model::ToDevice(torch::from_blob(b.x_t.data(), {B, 3, H, W}, torch::kFloat), device);
    auto x_t1 = model::ToDevice(torch::from_blob(b.x_t1.data(), {B, 3, H, W}, torch::kFloat), device);
    const auto lat = m.model->EncodeCode(x_t, x_t1);  // [B, N, tau, d]
    local.units = int(lat.code.size(2) * lat.code.size(3));
    reads.AppendTo(&local.code, lat.code);
    if (local.variational) {  // a variational family: its posterior and samples of it too
      // Posterior samples keyed by pair index: the same pair gets the same eps on any rank or batch.
      std::vector<torch::Tensor> eps;
      for (int64_t i = 0; i < B; ++i) {
        auto gen = at::detail::createCPUGenerator(seed * 0x9E3779B97F4A7C15ull + ids[size_t(i)]);
        eps.push_back(at::normal(0.0, 1.0, lat.mu[i].sizes(), gen));
      }
      // Drawn on the CPU and copied: the same samples on any device.
      const auto sample = m.model->PosteriorSample(lat.mu, lat.logvar, model::ToDevice(torch::stack(eps), device));
      reads.AppendTo(&local.mu, lat.mu);
      reads.AppendTo(&local.logvar, lat.logvar);
      reads.AppendTo(&local.sample, sample);
    }
    Append(&local.net_action, b.net_action);
    Append(&local.factors, b.factors);
    for (int64_t i = 0; i < B; ++i) {
      local.pair.push_back(int64_t(ids[size_t(i)]));
      local.episode.push_back(b.episode[size_t(i)]);
      local.t.push_back(b.t[size_t(i)]);
    }
    reads.Flush();  // this batch's codes: one copy to the host, no wait
    if (progress && ranks.root()) progress(std::min<int64_t>(int64_t(pairs.size()), (e - begin) * ranks.size), int64_t(pairs.size()));
  }
  reads.Wait();
  if (local.units == 0) {  // this rank had no pairs: the unit count still has to be known
    local.units = int(shape.tokens * shape.dim);
  }
  EncodedPairs all = local;
  all.code = GatherFloats(ranks, local.code);
  all.mu = GatherFloats(ranks, local.mu);
  all.logvar = GatherFloats(ranks, local.logvar);
  all.sample = GatherFloats(ranks, local.sample);
  all.net_action = GatherFloats(ranks, local.net_action);
  all.factors = GatherFloats(ranks, local.factors);
  all.pair = GatherInts(ranks, local.pair);
  all.episode = GatherInts(ranks, local.episode);
  all.t = GatherInts(ranks, local.t);
  all.n = int64_t(all.pair.size());
  return all;
}

void WriteEncodeFile(const std::string& path, const EncodedPairs& e, const LoadedModel& m, const std::string& data_path) {
  h5::Quiet();
  AtomicFile file(path);
  {
    h5::Handle fid(H5Fcreate(file.temp_path().c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT));
    GDLAM_CHECK(fid.valid(), "{}: cannot create the export file", path);
    const hsize_t n = hsize_t(e.n), G = hsize_t(e.groups), U = hsize_t(e.units);
    const std::vector<hsize_t> chunk3 = {std::min<hsize_t>(n, 1024), G, U};
    auto write3 = [&](const char* name, const std::vector<float>& v) {
      h5::WriteDataset(fid.get(), name, H5T_NATIVE_FLOAT, {n, G, U}, v.data(), n ? chunk3 : std::vector<hsize_t>{}, 1, path);
    };
    write3("latent_code", e.code);
    if (e.variational) {  // the posterior of a variational family
      write3("latent_mean", e.mu);
      write3("latent_sample", e.sample);
      write3("logvar", e.logvar);
    }
    h5::WriteDataset(fid.get(), "pooled", H5T_NATIVE_FLOAT, {n, G * U}, e.code.data(), {}, 0, path);
    h5::WriteDataset(fid.get(), "episode", H5T_NATIVE_INT64, {n}, e.episode.data(), {}, 0, path);
    h5::WriteDataset(fid.get(), "step", H5T_NATIVE_INT64, {n}, e.t.data(), {}, 0, path);
    if (e.action_dim > 0)
      h5::WriteDataset(fid.get(), "net_action", H5T_NATIVE_FLOAT, {n, hsize_t(e.action_dim)}, e.net_action.data(), {}, 0, path);
    // Row range of each episode: rows are sorted by (episode, step), so episode k is rows
    // [episode_offsets[k], episode_offsets[k+1]) of the episodes listed in episode_ids.
    std::vector<int64_t> ids, offsets;
    for (int64_t i = 0; i < e.n; ++i)
      if (i == 0 || e.episode[size_t(i)] != e.episode[size_t(i - 1)]) ids.push_back(e.episode[size_t(i)]), offsets.push_back(i);
    offsets.push_back(e.n);
    h5::WriteDataset(fid.get(), "episode_ids", H5T_NATIVE_INT64, {hsize_t(ids.size())}, ids.data(), {}, 0, path);
    h5::WriteDataset(fid.get(), "episode_offsets", H5T_NATIVE_INT64, {hsize_t(offsets.size())}, offsets.data(), {}, 0, path);
    h5::WriteAttr(fid.get(), "format", std::string("gdlam-latents"), path);
    h5::WriteAttr(fid.get(), "version", int64_t(1), path);
    h5::WriteAttr(fid.get(), "config", config::ToText(m.cfg), path);
    h5::WriteAttr(fid.get(), "checkpoint", m.dir, path);
    h5::WriteAttr(fid.get(), "checkpoint_hash", m.hash, path);
    h5::WriteAttr(fid.get(), "checkpoint_step", int64_t(m.manifest.step()), path);
    h5::WriteAttr(fid.get(), "data", data_path, path);
    h5::WriteAttr(fid.get(), "stride", int64_t(m.cfg.data().stride()), path);
    h5::WriteAttr(fid.get(), "num_groups", int64_t(e.groups), path);
    h5::WriteAttr(fid.get(), "units_per_group", int64_t(e.units), path);
    h5::WriteAttr(fid.get(), "static_group", int64_t(m.model->static_group()), path);
    GDLAM_CHECK(H5Fclose(fid.get()) >= 0, "{}: closing failed (disk full?)", path);
    fid = h5::Handle();
  }
  file.Commit();
}

}  // namespace gdlam::eval
