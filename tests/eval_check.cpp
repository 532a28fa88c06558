// Checks for the integration tests of `gdlam eval` and `gdlam encode` (tests/eval_tests.sh).
// No h5dump on the test machines, so the HDF5 and JSON checks live here:
//   eval_check encode FILE DATA            layout of an export (README "Exporting latent actions")
//                                          against the episode store DATA it encodes
//   eval_check attr FILE NAME              prints a root attribute of an HDF5 file
//   eval_check same-h5 A B TOL             the same datasets (names, types, shapes); values equal
//                                          within TOL (0: bitwise)
//   eval_check stat REPORT PATH...         each dotted PATH is a seed statistic {mean, std, values}
//   eval_check has REPORT PATH...          each dotted PATH exists (a.b.0.c: index 0 of array b)
//   eval_check range REPORT PATH LO HI     the number at PATH lies in [LO, HI]
//   eval_check matrix REPORT PATH N        PATH is an N x N array of finite numbers
//   eval_check get REPORT PATH             prints the JSON at PATH
//   eval_check same REPORT_A REPORT_B TOL PATH...  every number under each PATH equal within TOL
//   eval_check skipped REPORT WORD...      a "skipped" entry's metric names every WORD; prints it
//   eval_check npy FILE LEN MAX            a 1-D .npy of LEN integer values in [0, MAX]
#include <fmt/format.h>
#include <hdf5.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <stdexcept>

#include "common/npy.h"            // ReadNpy
#include "config/config.h"         // LoadFromString
#include "data/episode_store.h"    // EpisodeStore
#include "common/hdf5_util.h"        // h5::Handle, h5::Quiet, h5::LinkNames, h5::ReadAttr*

using json = nlohmann::json;
using namespace gdlam;

namespace {

struct Failure : std::runtime_error {
  using std::runtime_error::runtime_error;
};

template <typename... Args>
void Require(bool ok, fmt::format_string<Args...> f, Args&&... args) {
  if (!ok) throw Failure(fmt::format(f, std::forward<Args>(args)...));
}

// ---------------------------------------------------------------------------------------------
// HDF5.

struct Dataset {
  std::vector<hsize_t> dims;
  H5T_class_t cls = H5T_NO_CLASS;
  size_t size = 0;               // bytes per element
  std::vector<unsigned char> raw;  // native layout
};

std::string Shape(const std::vector<hsize_t>& d) {
  std::string s = "[";
  for (size_t i = 0; i < d.size(); ++i) s += (i ? ", " : "") + std::to_string(d[i]);
  return s + "]";
}

/// Every dataset at the root of `path`, read whole.
std::map<std::string, Dataset> ReadAll(const std::string& path) {
  h5::Quiet();
  h5::Handle f(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
  Require(f.valid(), "{}: cannot open as HDF5", path);
  std::map<std::string, Dataset> out;
  for (const auto& name : h5::LinkNames(f.get(), path)) {
    h5::Handle d(H5Dopen2(f.get(), name.c_str(), H5P_DEFAULT));
    Require(d.valid(), "{}: '{}' is not a dataset", path, name);
    h5::Handle space(H5Dget_space(d.get())), ftype(H5Dget_type(d.get()));
    h5::Handle type(H5Tget_native_type(ftype.get(), H5T_DIR_ASCEND));
    Dataset ds;
    ds.dims.resize(size_t(H5Sget_simple_extent_ndims(space.get())));
    H5Sget_simple_extent_dims(space.get(), ds.dims.data(), nullptr);
    ds.cls = H5Tget_class(type.get());
    ds.size = H5Tget_size(type.get());
    ds.raw.resize(size_t(H5Sget_simple_extent_npoints(space.get())) * ds.size);
    Require(ds.raw.empty() || H5Dread(d.get(), type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, ds.raw.data()) >= 0,
            "{}: cannot read '{}'", path, name);
    out[name] = std::move(ds);
  }
  return out;
}

const Dataset& Get(const std::map<std::string, Dataset>& all, const std::string& name, H5T_class_t cls, size_t size,
                   const std::vector<hsize_t>& dims, const std::string& path) {
  auto it = all.find(name);
  Require(it != all.end(), "{}: no dataset '{}'", path, name);
  const Dataset& d = it->second;
  Require(d.cls == cls && d.size == size, "{} '{}': element type class {} of {} bytes, expected class {} of {}", path,
          name, int(d.cls), d.size, int(cls), size);
  Require(d.dims == dims, "{} '{}': shape {}, expected {}", path, name, Shape(d.dims), Shape(dims));
  return d;
}

template <typename T>
const T* As(const Dataset& d) {
  return reinterpret_cast<const T*>(d.raw.data());
}

std::string AttrText(hid_t f, const std::string& name, const std::string& path) {
  h5::Handle a(H5Aopen(f, name.c_str(), H5P_DEFAULT));
  Require(a.valid(), "{}: no attribute '{}'", path, name);
  h5::Handle t(H5Aget_type(a.get()));
  if (H5Tget_class(t.get()) == H5T_STRING) return h5::ReadAttrString(f, name, path);
  if (H5Tget_class(t.get()) == H5T_INTEGER) return std::to_string(h5::ReadAttrInt(f, name, path));
  auto v = h5::ReadAttrDoubles(f, name, path);
  Require(v.size() == 1, "{}: attribute '{}' holds {} numbers", path, name, v.size());
  return fmt::format("{}", v[0]);
}

int Attr(const std::string& path, const std::string& name) {
  h5::Quiet();
  h5::Handle f(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
  Require(f.valid(), "{}: cannot open as HDF5", path);
  std::printf("%s\n", AttrText(f.get(), name, path).c_str());
  return 0;
}

/// Largest |renorm(x) - y| and largest |(||y|| - 1)| over chunks of d values.
void UnitNorm(const float* y, int64_t chunks, int64_t d, const std::string& what, const float* x = nullptr) {
  double worst_norm = 0, worst_renorm = 0;
  for (int64_t c = 0; c < chunks; ++c) {
    double ny = 0, nx = 0;
    for (int64_t i = 0; i < d; ++i) ny += double(y[c * d + i]) * y[c * d + i];
    worst_norm = std::max(worst_norm, std::fabs(std::sqrt(ny) - 1));
    if (x) {
      for (int64_t i = 0; i < d; ++i) nx += double(x[c * d + i]) * x[c * d + i];
      nx = std::max(std::sqrt(nx), 1e-6);
      for (int64_t i = 0; i < d; ++i) worst_renorm = std::max(worst_renorm, std::fabs(x[c * d + i] / nx - y[c * d + i]));
    }
  }
  Require(worst_norm < 1e-4, "{}: a token's norm is off 1 by {}", what, worst_norm);
  Require(worst_renorm < 1e-5, "{}: differs from renorm(latent_mean) by {}", what, worst_renorm);
}

int Encode(const std::string& path, const std::string& data_dir) {
  h5::Quiet();
  const auto store = data::EpisodeStore::Open(data_dir);
  std::string config_text, format;
  int64_t version, stride, G, U, step_attr;
  {
    h5::Handle f(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
    Require(f.valid(), "{}: cannot open as HDF5", path);
    format = h5::ReadAttrString(f.get(), "format", path);
    version = h5::ReadAttrInt(f.get(), "version", path);
    config_text = h5::ReadAttrString(f.get(), "config", path);
    stride = h5::ReadAttrInt(f.get(), "stride", path);
    G = h5::ReadAttrInt(f.get(), "num_groups", path);
    U = h5::ReadAttrInt(f.get(), "units_per_group", path);
    step_attr = h5::ReadAttrInt(f.get(), "checkpoint_step", path);
    Require(!h5::ReadAttrString(f.get(), "checkpoint", path).empty(), "{}: empty checkpoint attribute", path);
    const auto hash = h5::ReadAttrString(f.get(), "checkpoint_hash", path);
    Require(hash.rfind("crc32c:", 0) == 0 && hash.size() == 15, "{}: checkpoint_hash '{}', expected crc32c:XXXXXXXX",
            path, hash);
    h5::ReadAttrString(f.get(), "data", path);
    h5::ReadAttrInt(f.get(), "static_group", path);
  }
  Require(format == "gdlam-latents" && version == 1, "{}: format '{}' version {}, expected gdlam-latents 1", path,
          format, version);
  const pb::Config cfg = config::LoadFromString(config_text, path + " (config attribute)");
  const int64_t d = cfg.model().latent_dim(), tau = cfg.model().tokens_per_group();
  Require(stride == cfg.data().stride() && G == cfg.model().num_groups() && U == tau * d,
          "{}: attributes stride {}, num_groups {}, units_per_group {} disagree with its config ({}, {}, {} x {})",
          path, stride, G, U, cfg.data().stride(), cfg.model().num_groups(), tau, d);

  // Expected rows: every pair (t, t + stride) of every episode, in (episode, step) order.
  std::vector<std::pair<int64_t, int64_t>> want;
  for (size_t e = 0; e < store->episodes().size(); ++e)
    for (int64_t t = 0; t + stride < store->episodes()[e].num_frames; ++t) want.emplace_back(int64_t(e), t);
  const auto n = hsize_t(want.size());
  const auto all = ReadAll(path);
  const auto& mean = Get(all, "latent_mean", H5T_FLOAT, 4, {n, hsize_t(G), hsize_t(U)}, path);
  const auto& code = Get(all, "latent_code", H5T_FLOAT, 4, {n, hsize_t(G), hsize_t(U)}, path);
  const auto& sample = Get(all, "latent_sample", H5T_FLOAT, 4, {n, hsize_t(G), hsize_t(U)}, path);
  const auto& logvar = Get(all, "logvar", H5T_FLOAT, 4, {n, hsize_t(G), hsize_t(U)}, path);
  const auto& pooled = Get(all, "pooled", H5T_FLOAT, 4, {n, hsize_t(G * U)}, path);
  const auto& episode = Get(all, "episode", H5T_INTEGER, 8, {n}, path);
  const auto& step = Get(all, "step", H5T_INTEGER, 8, {n}, path);
  const int A = store->action_dim();
  if (A > 0) Get(all, "net_action", H5T_FLOAT, 4, {n, hsize_t(A)}, path);
  else Require(!all.count("net_action"), "{}: net_action written for a dataset without actions", path);
  for (int64_t i = 0; i < int64_t(n); ++i) {
    const auto got = std::make_pair(As<int64_t>(episode)[i], As<int64_t>(step)[i]);
    Require(got == want[size_t(i)], "{}: row {} is (episode {}, step {}), expected ({}, {})", path, i, got.first,
            got.second, want[size_t(i)].first, want[size_t(i)].second);
  }
  // episode_ids / episode_offsets: episode k is rows [offsets[k], offsets[k + 1]).
  std::vector<int64_t> ids, offsets;
  for (int64_t i = 0; i < int64_t(n); ++i)
    if (i == 0 || want[size_t(i)].first != want[size_t(i - 1)].first) ids.push_back(want[size_t(i)].first), offsets.push_back(i);
  offsets.push_back(int64_t(n));
  const auto& gid = Get(all, "episode_ids", H5T_INTEGER, 8, {hsize_t(ids.size())}, path);
  const auto& goff = Get(all, "episode_offsets", H5T_INTEGER, 8, {hsize_t(offsets.size())}, path);
  Require(std::equal(ids.begin(), ids.end(), As<int64_t>(gid)), "{}: episode_ids differ from the episodes' order", path);
  Require(std::equal(offsets.begin(), offsets.end(), As<int64_t>(goff)), "{}: episode_offsets are wrong", path);

  Require(pooled.raw == code.raw, "{}: pooled is not latent_code flattened per row", path);
  UnitNorm(As<float>(code), int64_t(n) * G * tau, d, path + " latent_code", As<float>(mean));
  UnitNorm(As<float>(sample), int64_t(n) * G * tau, d, path + " latent_sample");
  for (const Dataset* ds : {&mean, &logvar})
    for (size_t i = 0; i < ds->raw.size() / 4; ++i) Require(std::isfinite(As<float>(*ds)[i]), "{}: a non-finite value", path);
  std::printf("encode: %s holds %llu pairs of %zu episodes, %lld groups x %lld units, actions %d, checkpoint step %lld\n",
              path.c_str(), (unsigned long long)n, ids.size(), (long long)G, (long long)U, A, (long long)step_attr);
  return 0;
}

int SameH5(const std::string& a, const std::string& b, double tol) {
  const auto da = ReadAll(a), db = ReadAll(b);
  Require(da.size() == db.size(), "{} holds {} datasets, {} holds {}", a, da.size(), b, db.size());
  double worst = 0;
  std::string where = "-";
  for (const auto& [name, x] : da) {
    auto it = db.find(name);
    Require(it != db.end(), "{} has no dataset '{}'", b, name);
    const Dataset& y = it->second;
    Require(x.cls == y.cls && x.size == y.size && x.dims == y.dims, "'{}': type or shape {} vs {}", name,
            Shape(x.dims), Shape(y.dims));
    if (x.raw == y.raw) continue;
    Require(tol > 0 && x.cls == H5T_FLOAT && x.size == 4, "'{}' differs (bitwise)", name);
    for (size_t i = 0; i < x.raw.size() / 4; ++i) {
      const double diff = std::fabs(double(As<float>(x)[i]) - As<float>(y)[i]);
      if (diff > worst) worst = diff, where = fmt::format("{} [{}]", name, i);
    }
  }
  std::printf("same-h5: %zu datasets, largest difference %.3g (%s)\n", da.size(), worst, where.c_str());
  Require(worst <= tol, "largest difference {} at {} above {}", worst, where, tol);
  return 0;
}

// ---------------------------------------------------------------------------------------------
// report.json.

json Load(const std::string& path) {
  std::ifstream in(path);
  Require(in.good(), "{}: cannot open", path);
  json j = json::parse(in, nullptr, false);
  Require(!j.is_discarded(), "{}: not valid JSON", path);
  return j;
}

const json& At(const json& root, const std::string& path, const std::string& file) {
  const json* j = &root;
  size_t start = 0;
  while (start <= path.size()) {
    const size_t dot = path.find('.', start);
    const std::string key = path.substr(start, dot == std::string::npos ? std::string::npos : dot - start);
    if (j->is_array()) {
      char* end = nullptr;
      const long i = std::strtol(key.c_str(), &end, 10);
      Require(!key.empty() && *end == 0 && i >= 0 && size_t(i) < j->size(), "{}: no {} (at '{}')", file, path, key);
      j = &(*j)[size_t(i)];
    } else {
      Require(j->is_object() && j->contains(key), "{}: no {} (at '{}')", file, path, key);
      j = &(*j)[key];
    }
    if (dot == std::string::npos) break;
    start = dot + 1;
  }
  return *j;
}

double Number(const json& j, const std::string& what) {
  Require(j.is_number(), "{} is {}, expected a number", what, j.dump());
  const double v = j.get<double>();
  Require(std::isfinite(v), "{} is {}, expected a finite number", what, v);
  return v;
}

void Stat(const json& r, const std::string& path, const std::string& file) {
  const json& s = At(r, path, file);
  const double mean = Number(At(s, "mean", file + " " + path), path + ".mean");
  Number(At(s, "std", file + " " + path), path + ".std");
  const json& v = At(s, "values", file + " " + path);
  Require(v.is_array() && !v.empty(), "{}.values is {}, expected a non-empty array", path, v.dump());
  double sum = 0;
  for (const auto& x : v) sum += Number(x, path + ".values[]");
  Require(std::fabs(sum / double(v.size()) - mean) <= 1e-9 * std::max(1.0, std::fabs(mean)), "{}: mean {} is not "
          "the mean of its values", path, mean);
}

/// Largest |a - b| over every number under both, which must have the same structure.
void Diff(const json& a, const json& b, const std::string& where, double* worst, std::string* at) {
  Require(a.type() == b.type() || (a.is_number() && b.is_number()), "{}: {} vs {}", where, a.dump(), b.dump());
  if (a.is_number()) {
    const double d = std::fabs(a.get<double>() - b.get<double>());
    if (!(d <= *worst)) *worst = d, *at = where;  // NaN counts as worst
  } else if (a.is_array()) {
    Require(a.size() == b.size(), "{}: {} vs {} entries", where, a.size(), b.size());
    for (size_t i = 0; i < a.size(); ++i) Diff(a[i], b[i], where + "." + std::to_string(i), worst, at);
  } else if (a.is_object()) {
    for (auto it = a.begin(); it != a.end(); ++it) {
      Require(b.contains(it.key()), "{}: no {} in the second report", where, it.key());
      Diff(it.value(), b[it.key()], where + "." + it.key(), worst, at);
    }
  } else {
    Require(a == b, "{}: {} vs {}", where, a.dump(), b.dump());
  }
}

int Main(const std::vector<std::string>& a) {
  const std::string& what = a[0];
  if (what == "encode" && a.size() == 3) return Encode(a[1], a[2]);
  if (what == "attr" && a.size() == 3) return Attr(a[1], a[2]);
  if (what == "same-h5" && a.size() == 4) return SameH5(a[1], a[2], std::atof(a[3].c_str()));
  if (what == "npy" && a.size() == 4) {
    const NpyArray n = ReadNpy(a[1]);
    const auto len = std::atoll(a[2].c_str());
    const double max = std::atof(a[3].c_str());
    Require(n.shape == std::vector<int64_t>{len}, "{}: shape of {} dims, expected [{}]", a[1], n.shape.size(), len);
    for (float v : n.data) Require(v >= 0 && v <= max && v == std::floor(v), "{}: value {} not in 0..{}", a[1], v, max);
    return 0;
  }
  if (a.size() < 3) return -1;
  const json r = Load(a[1]);
  if (what == "has") {
    for (size_t i = 2; i < a.size(); ++i) At(r, a[i], a[1]);
  } else if (what == "stat") {
    for (size_t i = 2; i < a.size(); ++i) Stat(r, a[i], a[1]);
  } else if (what == "get" && a.size() == 3) {
    std::printf("%s\n", At(r, a[2], a[1]).dump().c_str());
  } else if (what == "range" && a.size() == 5) {
    const double v = Number(At(r, a[2], a[1]), a[2]);
    Require(v >= std::atof(a[3].c_str()) && v <= std::atof(a[4].c_str()), "{} = {}, expected in [{}, {}]", a[2], v,
            a[3], a[4]);
  } else if (what == "matrix" && a.size() == 4) {
    const json& m = At(r, a[2], a[1]);
    const size_t n = size_t(std::atoi(a[3].c_str()));
    Require(m.is_array() && m.size() == n, "{}: {} rows, expected {}", a[2], m.size(), n);
    for (const auto& row : m) {
      Require(row.is_array() && row.size() == n, "{}: a row of {} entries, expected {}", a[2], row.size(), n);
      for (const auto& x : row) Number(x, a[2] + "[][]");
    }
  } else if (what == "same" && a.size() >= 5) {
    const json r2 = Load(a[2]);
    const double tol = std::atof(a[3].c_str());
    for (size_t i = 4; i < a.size(); ++i) {
      double worst = 0;
      std::string at = a[i];
      Diff(At(r, a[i], a[1]), At(r2, a[i], a[2]), a[i], &worst, &at);
      std::printf("same: %s: largest difference %.3g (%s)\n", a[i].c_str(), worst, at.c_str());
      Require(worst <= tol, "{}: difference {} at {} above {}", a[i], worst, at, tol);
    }
  } else if (what == "skipped") {
    const json& s = At(r, "skipped", a[1]);
    for (const auto& entry : s) {
      const std::string metric = entry.value("metric", ""), reason = entry.value("reason", "");
      bool all = !reason.empty();
      for (size_t i = 2; i < a.size(); ++i) all = all && metric.find(a[i]) != std::string::npos;
      if (all) {
        std::printf("skipped: %s: %s\n", metric.c_str(), reason.c_str());
        return 0;
      }
    }
    throw Failure(fmt::format("{}: no skipped entry names every word given; skipped = {}", a[1], s.dump()));
  } else {
    return -1;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  try {
    const int rc = args.empty() ? -1 : Main(args);
    if (rc >= 0) return rc;
    std::fprintf(stderr, "eval_check: bad arguments (see the header of tests/eval_check.cpp)\n");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "eval_check: FAIL: %s\n", e.what());
  }
  return 1;
}
