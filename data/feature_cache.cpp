#include "data/feature_cache.h"

#include <fmt/format.h>

#include <cstring>
#include <filesystem>
#include <map>

#include "common/atomic_file.h"  // AtomicFile
#include "common/error.h"        // GDLAM_CHECK
#include "common/hdf5_util.h"      // h5::

namespace gdlam::data {

namespace fs = std::filesystem;

namespace {

constexpr const char* kFormat = "gdlam-feature-cache-1";

/// IEEE binary16 as an HDF5 float type (little endian): what h5py and numpy read as float16.
h5::Handle HalfType() {
  h5::Handle t(H5Tcopy(H5T_IEEE_F32LE));
  GDLAM_CHECK(t.valid() && H5Tset_fields(t.get(), 15, 10, 5, 0, 10) >= 0 && H5Tset_size(t.get(), 2) >= 0 &&
                  H5Tset_ebias(t.get(), 15) >= 0,
              "HDF5: cannot build the float16 type");
  return t;
}

/// The frames a shard holds: its store file's name and size, its episodes and their frame counts.
struct ShardContents {
  std::string source_file;
  int64_t source_bytes = 0;
  std::vector<std::string> episodes;
  std::vector<double> frames;
};

ShardContents ContentsOf(const EpisodeStore& store, const StoreFile& file) {
  ShardContents c;
  c.source_file = fs::path(file.path).filename().string();
  std::error_code ec;
  c.source_bytes = int64_t(fs::file_size(file.path, ec));
  GDLAM_CHECK(!ec, "{}: cannot read its size ({})", file.path, ec.message());
  for (int e : file.episodes) {
    c.episodes.push_back(store.episodes()[size_t(e)].name);
    c.frames.push_back(double(store.episodes()[size_t(e)].num_frames));
  }
  return c;
}

/// Every recorded field of an open shard against what it must be; UserError naming the first
/// difference and what to do about it.
void CheckShard(hid_t fid, const std::string& where, const FeatureIdentity& id, const ShardContents& c) {
  GDLAM_CHECK(h5::HasAttr(fid, "format") && h5::ReadAttrString(fid, "format", where) == kFormat,
              "{}: not a gdlam feature cache shard (no format attribute '{}')", where, kFormat);
  const auto text = [&](const char* name, const std::string& want, const char* what) {
    const std::string got = h5::ReadAttrString(fid, name, where);
    GDLAM_CHECK(got == want,
                "{}: {} is {} in the cache but {} here ({}): precompute it again into another directory "
                "(gdlam precompute --out)",
                where, name, got, want, what);
  };
  const auto number = [&](const char* name, int64_t want, const char* what) {
    const int64_t got = h5::ReadAttrInt(fid, name, where);
    GDLAM_CHECK(got == want, "{}: {} is {} in the cache but {} here ({}): precompute it again into another directory",
                where, name, got, want, what);
  };
  text("tokenizer_hash", id.tokenizer_hash, "another tokenizer or other weights");
  text("tokenizer_kind", id.tokenizer_kind, "model.tokenizer.kind");
  number("image_size", id.image_size, "data.image_size");
  text("normalize", id.normalize, "data.normalize");
  number("tokens", id.tokens, "patch tokens per frame");
  number("dim", id.dim, "tokenizer width");
  text("source_file", c.source_file, "another episode file");
  number("source_bytes", c.source_bytes, "the episode file changed since the cache was made");
  const auto names = h5::ReadAttrStrings(fid, "episodes", where);
  const auto frames = h5::ReadAttrDoubles(fid, "frames", where);
  GDLAM_CHECK(names == c.episodes && frames == c.frames,
              "{}: holds {} episode(s) that differ from the {} of {} (names or frame counts): the dataset changed "
              "since the cache was made",
              where, names.size(), c.episodes.size(), c.source_file);
}

std::string EpisodeKey(int k) { return fmt::format("tokens/{:06d}", k); }

}  // namespace

float HalfToFloat(uint16_t h) {
  const uint32_t sign = uint32_t(h & 0x8000u) << 16, exp = (h >> 10) & 0x1fu, mant = h & 0x3ffu;
  uint32_t bits;
  if (exp == 0x1f) {
    bits = sign | 0x7f800000u | (mant << 13);  // inf, nan
  } else if (exp != 0) {
    bits = sign | ((exp + 112) << 23) | (mant << 13);  // normal: rebias 15 -> 127
  } else if (mant == 0) {
    bits = sign;  // +-0
  } else {        // subnormal: mant * 2^-24, exactly representable as a normal float
    float v = float(mant) * (1.0f / 16777216.0f);
    std::memcpy(&bits, &v, 4);
    bits |= sign;
  }
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

std::string FeatureShardPath(const std::string& dir, const std::string& store_file) {
  return (fs::path(dir) / (fs::path(store_file).filename().string() + ".tokens.h5")).string();
}

std::vector<StoreFile> StoreFiles(const EpisodeStore& store) {
  std::vector<StoreFile> files;
  std::map<std::string, size_t> at;
  for (size_t e = 0; e < store.episodes().size(); ++e) {
    const auto& f = store.episodes()[e].file;
    auto it = at.find(f);
    if (it == at.end()) {
      it = at.emplace(f, files.size()).first;
      files.push_back({f, {}});
    }
    files[it->second].episodes.push_back(int(e));
  }
  return files;
}

struct FeatureShardWriter::State {
  explicit State(const std::string& path) : file(path) {}
  AtomicFile file;
  h5::Handle fid, tokens, half;
  const EpisodeStore* store = nullptr;
  StoreFile source;
  FeatureIdentity id;
  bool float32 = false;
  std::vector<bool> added;
};

FeatureShardWriter::FeatureShardWriter(const std::string& dir, const EpisodeStore& store, const StoreFile& file,
                                       const FeatureIdentity& id, bool float32)
    : s_(new State(FeatureShardPath(dir, file.path))) {
  h5::Quiet();
  s_->store = &store, s_->source = file, s_->id = id, s_->float32 = float32;
  s_->added.assign(file.episodes.size(), false);
  const std::string& where = s_->file.final_path();
  s_->fid = h5::Handle(H5Fcreate(s_->file.temp_path().c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT));
  GDLAM_CHECK(s_->fid.valid(), "{}: cannot create HDF5 file (directory missing or not writable?)", where);
  const auto c = ContentsOf(store, file);
  h5::WriteAttr(s_->fid.get(), "format", std::string(kFormat), where);
  h5::WriteAttr(s_->fid.get(), "tokenizer_hash", id.tokenizer_hash, where);
  h5::WriteAttr(s_->fid.get(), "tokenizer_kind", id.tokenizer_kind, where);
  h5::WriteAttr(s_->fid.get(), "image_size", int64_t(id.image_size), where);
  h5::WriteAttr(s_->fid.get(), "normalize", id.normalize, where);
  h5::WriteAttr(s_->fid.get(), "tokens", id.tokens, where);
  h5::WriteAttr(s_->fid.get(), "dim", id.dim, where);
  h5::WriteAttr(s_->fid.get(), "dtype", std::string(float32 ? "float32" : "float16"), where);
  h5::WriteAttr(s_->fid.get(), "source_file", c.source_file, where);
  h5::WriteAttr(s_->fid.get(), "source_bytes", c.source_bytes, where);
  h5::WriteAttr(s_->fid.get(), "episodes", c.episodes, where);
  h5::WriteAttr(s_->fid.get(), "frames", c.frames, where);
  h5::Handle gcpl(H5Pcreate(H5P_GROUP_CREATE));
  H5Pset_obj_track_times(gcpl.get(), 0);  // no timestamps (datasets have none either): reruns write the same bytes
  s_->tokens = h5::Handle(H5Gcreate2(s_->fid.get(), "tokens", H5P_DEFAULT, gcpl.get(), H5P_DEFAULT));
  GDLAM_CHECK(s_->tokens.valid(), "{}: cannot create group 'tokens'", where);
  if (!float32) s_->half = HalfType();
}

FeatureShardWriter::~FeatureShardWriter() {
  if (s_) {  // close HDF5 handles before AtomicFile removes an uncommitted temporary
    s_->tokens.Reset();
    s_->fid.Reset();
  }
}

void FeatureShardWriter::Add(int k, const float* f32, const uint16_t* f16) {
  const std::string where = fmt::format("{}: episode {}", s_->file.final_path(), k);
  GDLAM_ASSERT(k >= 0 && size_t(k) < s_->added.size() && !s_->added[size_t(k)], "{}: bad or repeated index", where);
  GDLAM_ASSERT((f32 != nullptr) == s_->float32 && (f16 != nullptr) == !s_->float32, "{}: dtype mismatch", where);
  const int e = s_->source.episodes[size_t(k)];
  const hsize_t T = hsize_t(s_->store->episodes()[size_t(e)].num_frames), P = hsize_t(s_->id.tokens),
                D = hsize_t(s_->id.dim);
  // One chunk per frame: the loader reads single frames at random.
  h5::WriteDataset(s_->fid.get(), EpisodeKey(k), s_->float32 ? H5T_NATIVE_FLOAT : s_->half.get(), {T, P, D},
                   s_->float32 ? static_cast<const void*>(f32) : static_cast<const void*>(f16), {1, P, D}, 0, where);
  s_->added[size_t(k)] = true;
}

void FeatureShardWriter::Commit() {
  for (size_t k = 0; k < s_->added.size(); ++k)
    GDLAM_ASSERT(s_->added[k], "{}: episode {} was never added", s_->file.final_path(), k);
  s_->tokens.Reset();
  GDLAM_CHECK(H5Fclose(s_->fid.get()) >= 0, "{}: cannot close HDF5 file", s_->file.final_path());
  s_->fid = h5::Handle();
  s_->file.Commit();
}

bool FeatureShardDone(const std::string& dir, const EpisodeStore& store, const StoreFile& file, const FeatureIdentity& id) {
  const std::string path = FeatureShardPath(dir, file.path);
  if (!fs::exists(path)) return false;
  h5::Quiet();
  h5::Handle fid(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
  GDLAM_CHECK(fid.valid(), "{}: not a readable HDF5 file (damaged? remove it and rerun gdlam precompute)", path);
  CheckShard(fid.get(), path, id, ContentsOf(store, file));
  return true;
}

struct FeatureCache::Impl {
  FeatureIdentity id;
  bool half = false;
  h5::Handle half_type;
  std::vector<h5::Handle> files;
  struct Where {
    h5::Handle dset;
    std::string name;  // "<shard>: tokens/000003" for messages
  };
  std::vector<Where> episodes;  // [store episode]
};

FeatureCache::FeatureCache(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
FeatureCache::~FeatureCache() = default;

std::unique_ptr<FeatureCache> FeatureCache::Open(const std::string& dir, const EpisodeStore& store,
                                                 const FeatureIdentity& id) {
  h5::Quiet();
  GDLAM_CHECK(fs::is_directory(dir), "data.feature_cache {}: no such directory (make it with gdlam precompute)", dir);
  auto impl = std::make_unique<Impl>();
  impl->id = id;
  impl->half_type = HalfType();
  impl->episodes.resize(store.episodes().size());
  bool first = true;
  for (const auto& file : StoreFiles(store)) {
    const std::string path = FeatureShardPath(dir, file.path);
    GDLAM_CHECK(fs::exists(path),
                "data.feature_cache {}: no shard for {} ({} missing): the cache is incomplete or of another dataset; "
                "run gdlam precompute again (finished shards are kept)",
                dir, file.path, fs::path(path).filename().string());
    h5::Handle fid(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
    GDLAM_CHECK(fid.valid(), "{}: not a readable HDF5 file (damaged?)", path);
    CheckShard(fid.get(), path, id, ContentsOf(store, file));
    const std::string dtype = h5::ReadAttrString(fid.get(), "dtype", path);
    GDLAM_CHECK(dtype == "float16" || dtype == "float32", "{}: dtype {} is neither float16 nor float32", path, dtype);
    GDLAM_CHECK(first || impl->half == (dtype == "float16"), "{}: dtype {} differs from the other shards'", path, dtype);
    impl->half = dtype == "float16", first = false;
    for (size_t k = 0; k < file.episodes.size(); ++k) {
      const int e = file.episodes[k];
      const std::string name = path + ": " + EpisodeKey(int(k));
      h5::Handle d(H5Dopen2(fid.get(), EpisodeKey(int(k)).c_str(), H5P_DEFAULT));
      GDLAM_CHECK(d.valid(), "{}: missing (damaged shard: remove it and rerun gdlam precompute)", name);
      const auto dims = h5::DatasetDims(d.get(), H5T_FLOAT, impl->half ? 2 : 4, false, name);
      GDLAM_CHECK(dims.size() == 3 && int64_t(dims[0]) == store.episodes()[size_t(e)].num_frames &&
                      int64_t(dims[1]) == id.tokens && int64_t(dims[2]) == id.dim,
                  "{}: shape does not match [{}, {}, {}] (damaged shard)", name, store.episodes()[size_t(e)].num_frames,
                  id.tokens, id.dim);
      impl->episodes[size_t(e)] = {std::move(d), name};
    }
    impl->files.push_back(std::move(fid));
  }
  return std::unique_ptr<FeatureCache>(new FeatureCache(std::move(impl)));
}

int64_t FeatureCache::tokens() const { return impl_->id.tokens; }
int64_t FeatureCache::dim() const { return impl_->id.dim; }
bool FeatureCache::float16() const { return impl_->half; }

namespace {
// The hyperslab of frame t of episode e, read into `dst` as `type`.
void ReadFrameTokens(const FeatureCache::Impl& impl, int e, int64_t t, hid_t type, void* dst);
}  // namespace

void FeatureCache::ReadTokens(int e, int64_t t, float* dst) const {
  if (!impl_->half) return ReadFrameTokens(*impl_, e, t, H5T_NATIVE_FLOAT, dst);
  thread_local std::vector<uint16_t> bits;
  bits.resize(size_t(impl_->id.tokens * impl_->id.dim));
  ReadTokenBits(e, t, bits.data());
  for (size_t i = 0; i < bits.size(); ++i) dst[i] = HalfToFloat(bits[i]);
}

void FeatureCache::ReadTokenBits(int e, int64_t t, uint16_t* dst) const {
  GDLAM_ASSERT(impl_->half, "ReadTokenBits on a float32 cache");
  ReadFrameTokens(*impl_, e, t, impl_->half_type.get(), dst);
}

namespace {
void ReadFrameTokens(const FeatureCache::Impl& impl, int e, int64_t t, hid_t type, void* dst) {
  GDLAM_ASSERT(e >= 0 && size_t(e) < impl.episodes.size(), "episode {} out of range", e);
  h5::Quiet();
  const auto& w = impl.episodes[size_t(e)];
  const hsize_t P = hsize_t(impl.id.tokens), D = hsize_t(impl.id.dim);
  h5::Handle fspace(H5Dget_space(w.dset.get()));
  hsize_t offset[3] = {hsize_t(t), 0, 0}, count[3] = {1, P, D};
  H5Sselect_hyperslab(fspace.get(), H5S_SELECT_SET, offset, nullptr, count, nullptr);
  h5::Handle mspace(H5Screate_simple(3, count, nullptr));
  GDLAM_CHECK(H5Dread(w.dset.get(), type, mspace.get(), fspace.get(), H5P_DEFAULT, dst) >= 0,
              "{}: frame {} cannot be read (damaged or truncated shard)", w.name, t);
}
}  // namespace

}  // namespace gdlam::data
