#include "data/episode_store.h"

#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <thread>

#include "common/atomic_file.h"  // AtomicFile
#include "common/error.h"        // GDLAM_CHECK, GDLAM_ASSERT
#include "common/hdf5_util.h"      // h5::Handle, h5::WriteDataset, h5::ReadAttr*

namespace gdlam::data {

namespace fs = std::filesystem;

namespace {
constexpr char kFormat[] = "gdlam-episodes";
constexpr int64_t kVersion = 1;
const std::string kMetaPrefix = "meta_";  // Episode::attributes
}  // namespace

std::string EpisodeFileName(const std::string& prefix, int index) { return fmt::format("{}-{:06d}.h5", prefix, index); }

// ---------------------------------------------------------------------------------------------
// Writer

struct EpisodeFileWriter::State {
  explicit State(const std::string& path) : file(path) {}
  AtomicFile file;
  WriterOptions options;
  h5::Handle fid, episodes;
  int count = 0;
  int action_dim = -1;
  int64_t action_count = 0;
  std::vector<double> action_sum, action_sumsq;  // [A]
};

EpisodeFileWriter::EpisodeFileWriter(const std::string& path, WriterOptions options) : s_(new State(path)) {
  h5::Quiet();
  s_->options = options;
  s_->fid = h5::Handle(H5Fcreate(s_->file.temp_path().c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT));
  GDLAM_CHECK(s_->fid.valid(), "{}: cannot create HDF5 file (directory missing or not writable?)", path);
  s_->episodes = h5::Handle(H5Gcreate2(s_->fid.get(), "episodes", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
  GDLAM_CHECK(s_->episodes.valid(), "{}: cannot create group 'episodes'", path);
}

EpisodeFileWriter::~EpisodeFileWriter() {
  // Close HDF5 handles before AtomicFile removes an uncommitted temporary.
  if (s_) {
    s_->episodes.Reset();
    s_->fid.Reset();
  }
}

int EpisodeFileWriter::num_episodes() const { return s_->count; }

void EpisodeFileWriter::Add(const Episode& ep) {
  const std::string where = fmt::format("{}: episode {}", s_->file.final_path(), s_->count);
  const hsize_t T = hsize_t(ep.num_frames), H = hsize_t(ep.height), W = hsize_t(ep.width);
  GDLAM_ASSERT(ep.frames.size() == T * H * W * 3, "{}: frames hold {} bytes, expected {}", where, ep.frames.size(), T * H * W * 3);
  GDLAM_ASSERT(ep.actions.size() == T * hsize_t(ep.action_dim), "{}: actions size", where);
  GDLAM_ASSERT(ep.factors.size() == T * ep.factor_names.size(), "{}: factors size", where);
  GDLAM_ASSERT(ep.mask_names.size() <= 8 && (ep.mask_names.empty() || ep.masks.size() == T * H * W), "{}: masks", where);
  GDLAM_CHECK(s_->action_dim < 0 || s_->action_dim == ep.action_dim,
              "{}: has {} action columns but earlier episodes in this file have {}", where, ep.action_dim, s_->action_dim);
  s_->action_dim = ep.action_dim;

  const std::string name = fmt::format("{:06d}", s_->count);
  h5::Handle g(H5Gcreate2(s_->episodes.get(), name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
  GDLAM_CHECK(g.valid(), "{}: cannot create group", where);
  const hsize_t cf = std::min<hsize_t>(hsize_t(s_->options.chunk_frames), std::max<hsize_t>(T, 1));
  const int level = s_->options.compression_level;
  if (cf == 1 && level > 0)  // the default layout: compress outside HDF5's lock, on up to 4 threads
    h5::WriteDeflatedFrames(g.get(), "frames", {T, H, W, 3}, ep.frames.data(), level,
                            int(std::clamp(std::thread::hardware_concurrency(), 1u, 4u)), where);
  else
    h5::WriteDataset(g.get(), "frames", H5T_NATIVE_UINT8, {T, H, W, 3}, ep.frames.data(), {cf, H, W, 3}, level, where);
  if (ep.action_dim > 0)
    h5::WriteDataset(g.get(), "actions", H5T_NATIVE_FLOAT, {T, hsize_t(ep.action_dim)}, ep.actions.data(), {}, 0, where);
  if (!ep.factor_names.empty()) {
    h5::WriteDataset(g.get(), "factors", H5T_NATIVE_FLOAT, {T, hsize_t(ep.factor_names.size())}, ep.factors.data(), {}, 0,
                     where);
    h5::Handle d(H5Dopen2(g.get(), "factors", H5P_DEFAULT));
    h5::WriteAttr(d.get(), "names", ep.factor_names, where);
    std::vector<std::string> reduce = ep.factor_reduce;
    if (reduce.empty()) reduce.assign(ep.factor_names.size(), "sum");
    GDLAM_ASSERT(reduce.size() == ep.factor_names.size(), "{}: factor_reduce size", where);
    h5::WriteAttr(d.get(), "reduce", reduce, where);
  }
  if (!ep.mask_names.empty()) {
    h5::WriteDataset(g.get(), "masks", H5T_NATIVE_UINT8, {T, H, W}, ep.masks.data(), {cf, H, W}, std::max(level, 1), where);
    h5::Handle d(H5Dopen2(g.get(), "masks", H5P_DEFAULT));
    h5::WriteAttr(d.get(), "names", ep.mask_names, where);
  }
  h5::WriteAttr(g.get(), "fps", std::vector<double>{ep.fps}, where);
  h5::WriteAttr(g.get(), "source", ep.source, where);
  h5::WriteAttr(g.get(), "split", ep.split, where);
  for (const auto& [key, value] : ep.attributes) h5::WriteAttr(g.get(), kMetaPrefix + key, value, where);

  // Per-file action moments; the reader pools them into dataset statistics (Appendix B).
  if (ep.action_dim > 0) {
    s_->action_sum.resize(size_t(ep.action_dim), 0.0);
    s_->action_sumsq.resize(size_t(ep.action_dim), 0.0);
    for (hsize_t t = 0; t < T; ++t)
      for (int a = 0; a < ep.action_dim; ++a) {
        const double v = ep.actions[t * hsize_t(ep.action_dim) + hsize_t(a)];
        s_->action_sum[size_t(a)] += v;
        s_->action_sumsq[size_t(a)] += v * v;
      }
    s_->action_count += int64_t(T);
  }
  ++s_->count;
}

void EpisodeFileWriter::Commit() {
  const std::string where = s_->file.final_path();
  GDLAM_ASSERT(s_->count > 0, "{}: committing a file with no episodes", where);
  hid_t root = s_->fid.get();
  h5::WriteAttr(root, "gdlam_format", std::string(kFormat), where);
  h5::WriteAttr(root, "format_version", kVersion, where);
  h5::WriteAttr(root, "action_count", s_->action_count, where);
  if (s_->action_count > 0) {  // HDF5 cannot hold an empty attribute: no actions, no moments
    h5::WriteAttr(root, "action_sum", s_->action_sum, where);
    h5::WriteAttr(root, "action_sumsq", s_->action_sumsq, where);
  }
  s_->episodes.Reset();
  GDLAM_CHECK(H5Fclose(s_->fid.get()) >= 0, "{}: closing the HDF5 file failed (disk full?)", where);
  s_->fid = h5::Handle();  // already closed
  s_->file.Commit();
}

// ---------------------------------------------------------------------------------------------
// Reader

namespace {
struct EpisodeData {
  h5::Handle frames, masks;
  bool raw_chunks = false;  // one frame per chunk, deflate or no filter: read chunks directly
  bool deflated = false;
  std::vector<float> actions, factors;
};
}  // namespace

struct EpisodeStore::Impl {
  std::string path;
  std::vector<h5::Handle> files;       // [file]
  std::vector<EpisodeInfo> info;       // [episode]
  std::vector<EpisodeData> data;       // [episode]
  int height = -1, width = -1, action_dim = -1;
  std::vector<std::string> factor_names, factor_reduce, mask_names;
  ActionStats stats;
  int64_t total_frames = 0;
  bool have_masks = false;

  void OpenFile(const std::string& file, std::vector<double>* sum, std::vector<double>* sumsq);
  void OpenEpisode(hid_t group, const std::string& file, const std::string& name);
};

namespace {
// Raw-chunk reads let several loader threads decompress in parallel: HDF5's thread-safe build
// serialises every call behind one lock, so only the chunk fetch stays inside it.
void InspectFilters(hid_t dset, const std::vector<hsize_t>& dims, EpisodeData* d) {
  h5::Handle dcpl(H5Dget_create_plist(dset));
  if (!dcpl.valid() || H5Pget_layout(dcpl.get()) != H5D_CHUNKED) return;
  std::vector<hsize_t> chunk(dims.size());
  if (H5Pget_chunk(dcpl.get(), int(chunk.size()), chunk.data()) != int(dims.size())) return;
  if (chunk[0] != 1) return;
  for (size_t i = 1; i < dims.size(); ++i)
    if (chunk[i] != dims[i]) return;
  const int nfilters = H5Pget_nfilters(dcpl.get());
  if (nfilters == 0) {
    d->raw_chunks = true;
  } else if (nfilters == 1) {
    unsigned flags = 0;
    size_t nelems = 0;
    unsigned values[4];
    if (H5Pget_filter2(dcpl.get(), 0, &flags, &nelems, values, 0, nullptr, nullptr) == H5Z_FILTER_DEFLATE) {
      d->raw_chunks = true;
      d->deflated = true;
    }
  }
}
}  // namespace

void EpisodeStore::Impl::OpenEpisode(hid_t group, const std::string& file, const std::string& name) {
  const std::string where = fmt::format("{}: {}", file, name);
  EpisodeData d;
  EpisodeInfo info_e;
  info_e.file = file;
  info_e.name = name;

  GDLAM_CHECK(H5Lexists(group, "frames", H5P_DEFAULT) > 0, "{}: missing dataset 'frames'", where);
  d.frames = h5::Handle(H5Dopen2(group, "frames", H5P_DEFAULT));
  GDLAM_CHECK(d.frames.valid(), "{}: cannot open dataset 'frames'", where);
  const auto fd = h5::DatasetDims(d.frames.get(), H5T_INTEGER, 1, true, where + "/frames");
  GDLAM_CHECK(fd.size() == 4 && fd[3] == 3 && fd[0] > 0 && fd[1] > 0 && fd[2] > 0,
              "{}/frames: expected shape [T, H, W, 3] with T, H, W > 0", where);
  const int64_t T = int64_t(fd[0]);
  if (height < 0) {
    height = int(fd[1]);
    width = int(fd[2]);
  }
  GDLAM_CHECK(int(fd[1]) == height && int(fd[2]) == width, "{}/frames: {}x{} frames, but the dataset's first episode has {}x{}",
              where, fd[1], fd[2], height, width);
  InspectFilters(d.frames.get(), fd, &d);

  const bool has_actions = H5Lexists(group, "actions", H5P_DEFAULT) > 0;
  int adim = 0;
  if (has_actions) {
    h5::Handle ds(H5Dopen2(group, "actions", H5P_DEFAULT));
    GDLAM_CHECK(ds.valid(), "{}: cannot open dataset 'actions'", where);
    const auto ad = h5::DatasetDims(ds.get(), H5T_FLOAT, 4, false, where + "/actions");
    GDLAM_CHECK(ad.size() == 2 && int64_t(ad[0]) == T && ad[1] > 0, "{}/actions: expected shape [{}, A], found rank {} [{}, ...]",
                where, T, ad.size(), ad.empty() ? 0 : ad[0]);
    adim = int(ad[1]);
    d.actions = h5::ReadFloats(ds.get(), size_t(T) * ad[1], where + "/actions");
    for (size_t i = 0; i < d.actions.size(); ++i)
      GDLAM_CHECK(std::isfinite(d.actions[i]), "{}/actions: non-finite value at frame {}, column {}", where, i / ad[1],
                  i % ad[1]);
  }
  if (action_dim < 0) action_dim = adim;
  GDLAM_CHECK(adim == action_dim, "{}: has {} action columns, the dataset's first episode has {}", where, adim, action_dim);

  if (H5Lexists(group, "factors", H5P_DEFAULT) > 0) {
    h5::Handle ds(H5Dopen2(group, "factors", H5P_DEFAULT));
    GDLAM_CHECK(ds.valid(), "{}: cannot open dataset 'factors'", where);
    const auto kd = h5::DatasetDims(ds.get(), H5T_FLOAT, 4, false, where + "/factors");
    auto names = h5::ReadAttrStrings(ds.get(), "names", where + "/factors");
    GDLAM_CHECK(kd.size() == 2 && int64_t(kd[0]) == T && kd[1] == names.size(),
                "{}/factors: expected shape [{}, {}] (one column per name)", where, T, names.size());
    std::vector<std::string> reduce(names.size(), "sum");
    if (h5::HasAttr(ds.get(), "reduce")) reduce = h5::ReadAttrStrings(ds.get(), "reduce", where + "/factors");
    GDLAM_CHECK(reduce.size() == names.size(), "{}/factors: attribute 'reduce' has {} entries for {} names", where,
                reduce.size(), names.size());
    for (const auto& r : reduce)
      GDLAM_CHECK(r == "sum" || r == "last", "{}/factors: attribute 'reduce' holds '{}', expected 'sum' or 'last'", where, r);
    if (info.empty()) {
      factor_names = names;
      factor_reduce = reduce;
    }
    GDLAM_CHECK(names == factor_names && reduce == factor_reduce,
                "{}/factors: factor names differ from the dataset's first episode", where);
    d.factors = h5::ReadFloats(ds.get(), size_t(T) * kd[1], where + "/factors");
  } else {
    GDLAM_CHECK(info.empty() || factor_names.empty(), "{}: has no 'factors' but the dataset's first episode has", where);
  }

  if (H5Lexists(group, "masks", H5P_DEFAULT) > 0) {
    d.masks = h5::Handle(H5Dopen2(group, "masks", H5P_DEFAULT));
    GDLAM_CHECK(d.masks.valid(), "{}: cannot open dataset 'masks'", where);
    const auto md = h5::DatasetDims(d.masks.get(), H5T_INTEGER, 1, true, where + "/masks");
    auto names = h5::ReadAttrStrings(d.masks.get(), "names", where + "/masks");
    GDLAM_CHECK(md.size() == 3 && int64_t(md[0]) == T && int(md[1]) == height && int(md[2]) == width,
                "{}/masks: expected shape [{}, {}, {}]", where, T, height, width);
    GDLAM_CHECK(!names.empty() && names.size() <= 8, "{}/masks: expected 1 to 8 mask names, found {}", where, names.size());
    if (info.empty()) mask_names = names;
    GDLAM_CHECK(names == mask_names, "{}/masks: mask names differ from the dataset's first episode", where);
  } else {
    GDLAM_CHECK(info.empty() || mask_names.empty(), "{}: has no 'masks' but the dataset's first episode has", where);
  }

  info_e.num_frames = T;
  const auto fps = h5::ReadAttrDoubles(group, "fps", where);
  GDLAM_CHECK(fps.size() == 1 && fps[0] > 0, "{}: attribute 'fps' must be one positive number", where);
  info_e.fps = fps[0];
  info_e.source = h5::ReadAttrString(group, "source", where);
  info_e.split = h5::ReadAttrString(group, "split", where);
  for (const auto& a : h5::AttrNames(group, where))
    if (a.compare(0, kMetaPrefix.size(), kMetaPrefix) == 0)
      info_e.attributes.emplace_back(a.substr(kMetaPrefix.size()), h5::ReadAttrString(group, a, where));
  total_frames += T;
  info.push_back(std::move(info_e));
  data.push_back(std::move(d));
}

void EpisodeStore::Impl::OpenFile(const std::string& file, std::vector<double>* sum, std::vector<double>* sumsq) {
  GDLAM_CHECK(H5Fis_hdf5(file.c_str()) > 0, "{}: not an HDF5 file (or its header is damaged)", file);
  h5::Handle fid(H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
  GDLAM_CHECK(fid.valid(), "{}: HDF5 cannot open it (damaged file?)", file);
  // A file cut short (copy interrupted, disk full) is shorter than HDF5's end-of-allocation.
  haddr_t eoa = 0;
  hsize_t size = 0;
  if (H5Fget_eoa(fid.get(), &eoa) >= 0 && H5Fget_filesize(fid.get(), &size) >= 0)
    GDLAM_CHECK(size >= eoa, "{}: truncated: the file has {} bytes, its HDF5 metadata expects {}", file, size, eoa);
  hid_t root = fid.get();
  GDLAM_CHECK(h5::HasAttr(root, "gdlam_format") && h5::ReadAttrString(root, "gdlam_format", file) == kFormat,
              "{}: not a gdlam episode file (no gdlam_format attribute; write it with gdlam synth or gdlam ingest)", file);
  const int64_t version = h5::ReadAttrInt(root, "format_version", file);
  GDLAM_CHECK(version == kVersion, "{}: episode format version {}, this build reads version {}", file, version, kVersion);
  GDLAM_CHECK(H5Lexists(root, "episodes", H5P_DEFAULT) > 0, "{}: missing group 'episodes'", file);
  h5::Handle eps(H5Gopen2(root, "episodes", H5P_DEFAULT));
  GDLAM_CHECK(eps.valid(), "{}: cannot open group 'episodes'", file);
  const auto names = h5::LinkNames(eps.get(), file + ": episodes");
  GDLAM_CHECK(!names.empty(), "{}: holds no episodes", file);
  for (const auto& name : names) {
    h5::Handle g(H5Gopen2(eps.get(), name.c_str(), H5P_DEFAULT));
    GDLAM_CHECK(g.valid(), "{}: episodes/{} is not a group", file, name);
    OpenEpisode(g.get(), file, std::string("episodes/") + name);
  }
  const int64_t count = h5::ReadAttrInt(root, "action_count", file);
  GDLAM_CHECK(count >= 0, "{}: negative action_count", file);
  const auto s = count > 0 ? h5::ReadAttrDoubles(root, "action_sum", file) : std::vector<double>();
  const auto s2 = count > 0 ? h5::ReadAttrDoubles(root, "action_sumsq", file) : std::vector<double>();
  GDLAM_CHECK(s.size() == s2.size() && (count == 0 || int(s.size()) == action_dim),
              "{}: action statistics have {} columns, the actions {}", file, s.size(), action_dim);
  if (count > 0) {
    sum->resize(s.size(), 0.0);
    sumsq->resize(s.size(), 0.0);
    for (size_t a = 0; a < s.size(); ++a) {
      (*sum)[a] += s[a];
      (*sumsq)[a] += s2[a];
    }
    stats.count += count;
  }
  files.push_back(std::move(fid));
}

std::unique_ptr<EpisodeStore> EpisodeStore::Open(const std::string& path) {
  h5::Quiet();
  auto impl = std::make_unique<Impl>();
  impl->path = path;
  std::vector<std::string> files;
  std::error_code ec;
  GDLAM_CHECK(fs::exists(path, ec), "{}: no such dataset (run gdlam synth or gdlam ingest first)", path);
  if (fs::is_directory(path, ec)) {
    for (const auto& entry : fs::directory_iterator(path, ec))
      if (entry.is_regular_file() && entry.path().extension() == ".h5") files.push_back(entry.path().string());
    std::sort(files.begin(), files.end());
    GDLAM_CHECK(!files.empty(), "{}: directory holds no .h5 episode files", path);
  } else {
    files.push_back(path);
  }
  std::vector<double> sum, sumsq;
  for (const auto& f : files) impl->OpenFile(f, &sum, &sumsq);
  auto& st = impl->stats;
  if (st.count > 0) {
    for (size_t a = 0; a < sum.size(); ++a) {
      const double m = sum[a] / double(st.count);
      st.mean.push_back(m);
      st.std.push_back(std::sqrt(std::max(0.0, sumsq[a] / double(st.count) - m * m)));
    }
  }
  return std::unique_ptr<EpisodeStore>(new EpisodeStore(std::move(impl)));
}

EpisodeStore::EpisodeStore(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
EpisodeStore::~EpisodeStore() = default;

const std::string& EpisodeStore::path() const { return impl_->path; }
const std::vector<EpisodeInfo>& EpisodeStore::episodes() const { return impl_->info; }
int EpisodeStore::height() const { return impl_->height; }
int EpisodeStore::width() const { return impl_->width; }
int EpisodeStore::action_dim() const { return impl_->action_dim; }
const std::vector<std::string>& EpisodeStore::factor_names() const { return impl_->factor_names; }
const std::vector<std::string>& EpisodeStore::factor_reduce() const { return impl_->factor_reduce; }
const std::vector<std::string>& EpisodeStore::mask_names() const { return impl_->mask_names; }
const ActionStats& EpisodeStore::action_stats() const { return impl_->stats; }
int64_t EpisodeStore::total_frames() const { return impl_->total_frames; }
const std::vector<float>& EpisodeStore::actions(int e) const { return impl_->data.at(size_t(e)).actions; }
const std::vector<float>& EpisodeStore::factors(int e) const { return impl_->data.at(size_t(e)).factors; }

namespace {
void ReadPlane(hid_t dset, bool raw_chunks, bool deflated, int64_t t, size_t plane, int rank, uint8_t* dst,
               const std::string& where) {
  h5::Quiet();
  hsize_t offset[4] = {hsize_t(t), 0, 0, 0};
  if (raw_chunks) {
    hsize_t nbytes = 0;
    if (H5Dget_chunk_storage_size(dset, offset, &nbytes) >= 0 && nbytes > 0 && nbytes < (hsize_t(1) << 31)) {
      thread_local std::vector<uint8_t> buf;
      buf.resize(size_t(nbytes));
      uint32_t filter_mask = 0;
      if (H5Dread_chunk(dset, H5P_DEFAULT, offset, &filter_mask, buf.data()) >= 0) {
        if (!deflated || (filter_mask & 1u)) {  // stored without the filter
          GDLAM_CHECK(nbytes == plane, "{}: frame {} chunk has {} bytes, expected {} (damaged file)", where, t, nbytes, plane);
          std::copy(buf.begin(), buf.end(), dst);
          return;
        }
        uLongf out_len = uLongf(plane);
        const int rc = uncompress(dst, &out_len, buf.data(), uLong(nbytes));
        GDLAM_CHECK(rc == Z_OK && out_len == plane, "{}: frame {} does not decompress (damaged file)", where, t);
        return;
      }
    }
    GDLAM_CHECK(false, "{}: frame {} cannot be read (damaged or truncated file)", where, t);
  }
  h5::Handle fspace(H5Dget_space(dset));
  hsize_t dims[4];
  H5Sget_simple_extent_dims(fspace.get(), dims, nullptr);
  hsize_t count[4] = {1, dims[1], dims[2], rank == 4 ? dims[3] : 1};
  H5Sselect_hyperslab(fspace.get(), H5S_SELECT_SET, offset, nullptr, count, nullptr);
  h5::Handle mspace(H5Screate_simple(rank, count, nullptr));
  GDLAM_CHECK(H5Dread(dset, H5T_NATIVE_UINT8, mspace.get(), fspace.get(), H5P_DEFAULT, dst) >= 0,
              "{}: frame {} cannot be read (damaged or truncated file)", where, t);
}
}  // namespace

void EpisodeStore::ReadFrame(int e, int64_t t, uint8_t* dst) const {
  GDLAM_ASSERT(e >= 0 && size_t(e) < impl_->data.size(), "episode {} out of range", e);
  const auto& info = impl_->info[size_t(e)];
  GDLAM_ASSERT(t >= 0 && t < info.num_frames, "frame {} of episode {} out of range", t, e);
  const auto& d = impl_->data[size_t(e)];
  ReadPlane(d.frames.get(), d.raw_chunks, d.deflated, t, size_t(impl_->height) * size_t(impl_->width) * 3, 4, dst,
            info.file + ": " + info.name + "/frames");
}

void EpisodeStore::ReadMask(int e, int64_t t, uint8_t* dst) const {
  GDLAM_ASSERT(e >= 0 && size_t(e) < impl_->data.size(), "episode {} out of range", e);
  const auto& info = impl_->info[size_t(e)];
  const auto& d = impl_->data[size_t(e)];
  GDLAM_CHECK(d.masks.valid(), "{}: {} has no masks", info.file, info.name);
  ReadPlane(d.masks.get(), false, false, t, size_t(impl_->height) * size_t(impl_->width), 3, dst,
            info.file + ": " + info.name + "/masks");
}

Episode EpisodeStore::ReadEpisode(int e) const {
  const auto& info = impl_->info.at(size_t(e));
  Episode ep;
  ep.num_frames = info.num_frames;
  ep.height = impl_->height;
  ep.width = impl_->width;
  const size_t plane = size_t(ep.height) * size_t(ep.width);
  ep.frames.resize(size_t(ep.num_frames) * plane * 3);
  for (int64_t t = 0; t < ep.num_frames; ++t) ReadFrame(e, t, ep.frames.data() + size_t(t) * plane * 3);
  ep.action_dim = impl_->action_dim;
  ep.actions = actions(e);
  ep.factor_names = impl_->factor_names;
  ep.factors = factors(e);
  ep.factor_reduce = impl_->factor_reduce;
  ep.mask_names = impl_->mask_names;
  if (!ep.mask_names.empty()) {
    ep.masks.resize(size_t(ep.num_frames) * plane);
    for (int64_t t = 0; t < ep.num_frames; ++t) ReadMask(e, t, ep.masks.data() + size_t(t) * plane);
  }
  ep.fps = info.fps;
  ep.source = info.source;
  ep.split = info.split;
  ep.attributes = info.attributes;
  return ep;
}

}  // namespace gdlam::data
