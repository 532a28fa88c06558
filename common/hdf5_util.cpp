#include "common/hdf5_util.h"

#include <zlib.h>

#include <algorithm>
#include <cstring>
#include <thread>

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam::h5 {

void Quiet() {
  thread_local bool done = false;
  if (!done) {
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
    done = true;
  }
}

void Handle::Reset() {
  if (id_ < 0) return;
  switch (H5Iget_type(id_)) {
    case H5I_FILE: H5Fclose(id_); break;
    case H5I_GROUP: H5Gclose(id_); break;
    case H5I_DATASET: H5Dclose(id_); break;
    case H5I_DATASPACE: H5Sclose(id_); break;
    case H5I_DATATYPE: H5Tclose(id_); break;
    case H5I_ATTR: H5Aclose(id_); break;
    case H5I_GENPROP_LST: H5Pclose(id_); break;
    default: break;
  }
  id_ = -1;
}

namespace {
Handle Check(hid_t id, const std::string& what) {
  GDLAM_CHECK(id >= 0, "{}", what);
  return Handle(id);
}
void CheckStatus(herr_t rc, const std::string& what) { GDLAM_CHECK(rc >= 0, "{}", what); }

Handle OpenAttr(hid_t loc, const std::string& name, const std::string& where) {
  GDLAM_CHECK(H5Aexists(loc, name.c_str()) > 0, "{}: missing attribute '{}'", where, name);
  return Check(H5Aopen(loc, name.c_str(), H5P_DEFAULT), fmt::format("{}: cannot open attribute '{}'", where, name));
}

hssize_t AttrCount(hid_t attr) {
  Handle space(H5Aget_space(attr));
  return space.valid() ? H5Sget_simple_extent_npoints(space.get()) : -1;
}

void WriteAttrRaw(hid_t loc, const std::string& name, hid_t type, const std::vector<hsize_t>& dims, const void* data,
                  const std::string& where) {
  Handle space = Check(dims.empty() ? H5Screate(H5S_SCALAR) : H5Screate_simple(int(dims.size()), dims.data(), nullptr),
                       where + ": cannot create dataspace");
  Handle attr = Check(H5Acreate2(loc, name.c_str(), type, space.get(), H5P_DEFAULT, H5P_DEFAULT),
                      fmt::format("{}: cannot create attribute '{}'", where, name));
  CheckStatus(H5Awrite(attr.get(), type, data), fmt::format("{}: cannot write attribute '{}'", where, name));
}
}  // namespace

void WriteDataset(hid_t loc, const std::string& name, hid_t type, const std::vector<hsize_t>& dims, const void* data,
                  const std::vector<hsize_t>& chunk, int level, const std::string& where) {
  Handle space = Check(H5Screate_simple(int(dims.size()), dims.data(), nullptr), where + ": cannot create dataspace");
  Handle dcpl = Check(H5Pcreate(H5P_DATASET_CREATE), where + ": H5Pcreate failed");
  H5Pset_obj_track_times(dcpl.get(), 0);  // no timestamps: the same content gives the same bytes
  if (!chunk.empty()) {
    CheckStatus(H5Pset_chunk(dcpl.get(), int(chunk.size()), chunk.data()), where + ": cannot set chunking");
    if (level > 0) CheckStatus(H5Pset_deflate(dcpl.get(), unsigned(level)), where + ": cannot set deflate");
  }
  Handle dset = Check(H5Dcreate2(loc, name.c_str(), type, space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
                      fmt::format("{}: cannot create dataset '{}'", where, name));
  CheckStatus(H5Dwrite(dset.get(), type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data),
              fmt::format("{}: cannot write dataset '{}' (disk full?)", where, name));
}

void WriteDeflatedFrames(hid_t loc, const std::string& name, const std::vector<hsize_t>& dims, const uint8_t* data,
                         int level, int threads, const std::string& where) {
  GDLAM_ASSERT(!dims.empty() && level > 0 && threads > 0, "{}: WriteDeflatedFrames arguments", where);
  const size_t T = size_t(dims[0]);
  size_t frame = 1;
  for (size_t i = 1; i < dims.size(); ++i) frame *= size_t(dims[i]);
  std::vector<hsize_t> chunk = dims;
  chunk[0] = 1;
  Handle space = Check(H5Screate_simple(int(dims.size()), dims.data(), nullptr), where + ": cannot create dataspace");
  Handle dcpl = Check(H5Pcreate(H5P_DATASET_CREATE), where + ": H5Pcreate failed");
  H5Pset_obj_track_times(dcpl.get(), 0);
  CheckStatus(H5Pset_chunk(dcpl.get(), int(chunk.size()), chunk.data()), where + ": cannot set chunking");
  CheckStatus(H5Pset_deflate(dcpl.get(), unsigned(level)), where + ": cannot set deflate");
  Handle dset = Check(H5Dcreate2(loc, name.c_str(), H5T_NATIVE_UINT8, space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
                      fmt::format("{}: cannot create dataset '{}'", where, name));
  // Frames t = w, w + n, ... on thread w; each frame its own zlib stream, as the filter makes.
  std::vector<std::vector<uint8_t>> packed(T);
  std::vector<int> rc(T, Z_OK);
  auto work = [&](size_t w, size_t n) {
    for (size_t t = w; t < T; t += n) {
      uLongf len = compressBound(uLong(frame));
      packed[t].resize(size_t(len));
      rc[t] = compress2(packed[t].data(), &len, data + t * frame, uLong(frame), level);
      packed[t].resize(size_t(len));
    }
  };
  const size_t n = std::max<size_t>(1, std::min<size_t>(size_t(threads), T));
  std::vector<std::thread> pool;
  for (size_t w = 1; w < n; ++w) pool.emplace_back(work, w, n);
  work(0, n);
  for (auto& th : pool) th.join();
  for (size_t t = 0; t < T; ++t) {
    GDLAM_CHECK(rc[t] == Z_OK, "{}: zlib could not compress frame {}", where, t);
    std::vector<hsize_t> offset(dims.size(), 0);
    offset[0] = hsize_t(t);
    CheckStatus(H5Dwrite_chunk(dset.get(), H5P_DEFAULT, 0, offset.data(), packed[t].size(), packed[t].data()),
                fmt::format("{}: cannot write frame {} of '{}' (disk full?)", where, t, name));
  }
}

void WriteAttr(hid_t loc, const std::string& name, const std::string& value, const std::string& where) {
  Handle type(H5Tcopy(H5T_C_S1));
  H5Tset_size(type.get(), std::max<size_t>(1, value.size()));
  H5Tset_strpad(type.get(), H5T_STR_NULLPAD);
  std::string padded = value.empty() ? std::string(1, '\0') : value;
  WriteAttrRaw(loc, name, type.get(), {}, padded.data(), where);
}

void WriteAttr(hid_t loc, const std::string& name, const std::vector<std::string>& values, const std::string& where) {
  size_t width = 1;
  for (const auto& v : values) width = std::max(width, v.size());
  std::vector<char> buf(width * std::max<size_t>(1, values.size()), '\0');
  for (size_t i = 0; i < values.size(); ++i) std::memcpy(buf.data() + i * width, values[i].data(), values[i].size());
  Handle type(H5Tcopy(H5T_C_S1));
  H5Tset_size(type.get(), width);
  H5Tset_strpad(type.get(), H5T_STR_NULLPAD);
  WriteAttrRaw(loc, name, type.get(), {hsize_t(values.size())}, buf.data(), where);
}

void WriteAttr(hid_t loc, const std::string& name, const std::vector<double>& values, const std::string& where) {
  WriteAttrRaw(loc, name, H5T_NATIVE_DOUBLE, {hsize_t(values.size())}, values.data(), where);
}

void WriteAttr(hid_t loc, const std::string& name, int64_t value, const std::string& where) {
  WriteAttrRaw(loc, name, H5T_NATIVE_INT64, {}, &value, where);
}

bool HasAttr(hid_t loc, const std::string& name) { return H5Aexists(loc, name.c_str()) > 0; }

std::vector<std::string> ReadAttrStrings(hid_t loc, const std::string& name, const std::string& where) {
  Handle attr = OpenAttr(loc, name, where);
  Handle type(H5Aget_type(attr.get()));
  GDLAM_CHECK(type.valid() && H5Tget_class(type.get()) == H5T_STRING && H5Tis_variable_str(type.get()) == 0,
              "{}: attribute '{}' is not a fixed-length string", where, name);
  const size_t width = H5Tget_size(type.get());
  const hssize_t n = AttrCount(attr.get());
  GDLAM_CHECK(n >= 0 && width > 0 && width < (1u << 20), "{}: attribute '{}' is damaged", where, name);
  std::vector<char> buf(width * size_t(n) + 1, '\0');
  Handle mem(H5Tcopy(H5T_C_S1));
  H5Tset_size(mem.get(), width);
  H5Tset_strpad(mem.get(), H5T_STR_NULLPAD);
  CheckStatus(H5Aread(attr.get(), mem.get(), buf.data()), fmt::format("{}: cannot read attribute '{}'", where, name));
  std::vector<std::string> out;
  for (hssize_t i = 0; i < n; ++i) {
    const char* s = buf.data() + size_t(i) * width;
    out.emplace_back(s, strnlen(s, width));
  }
  return out;
}

std::string ReadAttrString(hid_t loc, const std::string& name, const std::string& where) {
  auto v = ReadAttrStrings(loc, name, where);
  GDLAM_CHECK(v.size() == 1, "{}: attribute '{}' should hold one string, holds {}", where, name, v.size());
  return v[0];
}

std::vector<double> ReadAttrDoubles(hid_t loc, const std::string& name, const std::string& where) {
  Handle attr = OpenAttr(loc, name, where);
  Handle type(H5Aget_type(attr.get()));
  GDLAM_CHECK(type.valid() && H5Tget_class(type.get()) == H5T_FLOAT, "{}: attribute '{}' is not floating point", where,
              name);
  const hssize_t n = AttrCount(attr.get());
  GDLAM_CHECK(n >= 0 && n < (1 << 24), "{}: attribute '{}' is damaged", where, name);
  std::vector<double> out(static_cast<size_t>(n));
  CheckStatus(H5Aread(attr.get(), H5T_NATIVE_DOUBLE, out.data()), fmt::format("{}: cannot read attribute '{}'", where, name));
  return out;
}

int64_t ReadAttrInt(hid_t loc, const std::string& name, const std::string& where) {
  Handle attr = OpenAttr(loc, name, where);
  Handle type(H5Aget_type(attr.get()));
  GDLAM_CHECK(type.valid() && H5Tget_class(type.get()) == H5T_INTEGER && AttrCount(attr.get()) == 1,
              "{}: attribute '{}' is not one integer", where, name);
  int64_t v = 0;
  CheckStatus(H5Aread(attr.get(), H5T_NATIVE_INT64, &v), fmt::format("{}: cannot read attribute '{}'", where, name));
  return v;
}

std::vector<hsize_t> DatasetDims(hid_t dset, H5T_class_t expect_class, size_t expect_size, bool expect_unsigned,
                                 const std::string& where) {
  Handle type(H5Dget_type(dset));
  GDLAM_CHECK(type.valid(), "{}: cannot read its datatype", where);
  const bool ok_class = H5Tget_class(type.get()) == expect_class && H5Tget_size(type.get()) == expect_size;
  const bool ok_sign = expect_class != H5T_INTEGER || (H5Tget_sign(type.get()) == H5T_SGN_NONE) == expect_unsigned;
  GDLAM_CHECK(ok_class && ok_sign, "{}: expected {} of {} byte(s), found another dtype", where,
              expect_class == H5T_FLOAT ? "float" : (expect_unsigned ? "unsigned integer" : "integer"), expect_size);
  Handle space(H5Dget_space(dset));
  const int rank = space.valid() ? H5Sget_simple_extent_ndims(space.get()) : -1;
  GDLAM_CHECK(rank >= 0 && rank <= 8, "{}: damaged dataspace", where);
  std::vector<hsize_t> dims(static_cast<size_t>(rank));
  H5Sget_simple_extent_dims(space.get(), dims.data(), nullptr);
  return dims;
}

namespace {
// Names 0 .. n-1 from an H5*get_name_by_idx call `get(i, buffer, size)` (length without buffer).
template <typename Get>
std::vector<std::string> NamesByIndex(hsize_t n, const Get& get, const std::string& what) {
  std::vector<std::string> names;
  for (hsize_t i = 0; i < n; ++i) {
    const ssize_t len = get(i, nullptr, 0);
    GDLAM_CHECK(len > 0 && len < (1 << 16), "{} {}", what, i);
    std::string name(size_t(len) + 1, '\0');
    GDLAM_CHECK(get(i, name.data(), name.size()) >= 0, "{} {}", what, i);
    name.resize(size_t(len));
    names.push_back(std::move(name));
  }
  return names;
}
}  // namespace

std::vector<std::string> AttrNames(hid_t loc, const std::string& where) {
#if H5_VERSION_GE(1, 12, 0)
  H5O_info2_t info;
  GDLAM_CHECK(H5Oget_info3(loc, &info, H5O_INFO_NUM_ATTRS) >= 0, "{}: damaged object header", where);
#else
  H5O_info_t info;
  GDLAM_CHECK(H5Oget_info2(loc, &info, H5O_INFO_NUM_ATTRS) >= 0, "{}: damaged object header", where);
#endif
  return NamesByIndex(info.num_attrs, [&](hsize_t i, char* buf, size_t size) {
    return H5Aget_name_by_idx(loc, ".", H5_INDEX_NAME, H5_ITER_INC, i, buf, size, H5P_DEFAULT);
  }, where + ": cannot list attribute");
}

namespace {
// Reads `n` strings of `type` (fixed or variable length) with `read(memtype, buffer)`.
template <typename Read>
std::vector<std::string> ReadStringValues(hid_t type, size_t n, const Read& read, const std::string& what) {
  std::vector<std::string> out;
  if (H5Tis_variable_str(type) > 0) {
    Handle mem(H5Tcopy(H5T_C_S1));
    H5Tset_size(mem.get(), H5T_VARIABLE);
    H5Tset_cset(mem.get(), H5Tget_cset(type));
    GDLAM_CHECK(n <= (size_t(1) << 26), "{} ({} strings: damaged?)", what, n);
    std::vector<char*> ptrs(n, nullptr);
    const herr_t rc = read(mem.get(), ptrs.data());
    if (rc < 0)
      for (char* p : ptrs) H5free_memory(p);  // what a failed read may have allocated
    CheckStatus(rc, what);
    for (char* p : ptrs) {
      out.emplace_back(p ? p : "");
      H5free_memory(p);
    }
    return out;
  }
  const size_t width = H5Tget_size(type);
  GDLAM_CHECK(width > 0 && width < (1u << 24) && width * n <= (size_t(1) << 30), "{} ({} strings of {} bytes: damaged?)",
              what, n, width);
  std::vector<char> buf(width * n + 1, '\0');
  Handle mem(H5Tcopy(H5T_C_S1));
  H5Tset_size(mem.get(), width);
  H5Tset_strpad(mem.get(), H5T_STR_NULLPAD);
  CheckStatus(read(mem.get(), buf.data()), what);
  for (size_t i = 0; i < n; ++i) {
    const char* p = buf.data() + i * width;
    out.emplace_back(p, strnlen(p, width));
  }
  return out;
}
}  // namespace

std::string ReadAttrAsText(hid_t loc, const std::string& name, const std::string& where) {
  Handle attr = OpenAttr(loc, name, where);
  Handle type(H5Aget_type(attr.get()));
  const hssize_t n = AttrCount(attr.get());
  GDLAM_CHECK(type.valid() && n >= 0 && n < (1 << 20), "{}: attribute '{}' is damaged", where, name);
  const std::string what = fmt::format("{}: cannot read attribute '{}'", where, name);
  std::vector<std::string> parts;
  switch (H5Tget_class(type.get())) {
    case H5T_STRING:
      parts = ReadStringValues(type.get(), size_t(n), [&](hid_t mem, void* buf) { return H5Aread(attr.get(), mem, buf); },
                               what);
      break;
    case H5T_INTEGER: {
      std::vector<int64_t> v(static_cast<size_t>(n));
      CheckStatus(H5Aread(attr.get(), H5T_NATIVE_INT64, v.data()), what);
      for (auto x : v) parts.push_back(std::to_string(x));
      break;
    }
    case H5T_FLOAT: {
      std::vector<double> v(static_cast<size_t>(n));
      CheckStatus(H5Aread(attr.get(), H5T_NATIVE_DOUBLE, v.data()), what);
      for (auto x : v) parts.push_back(fmt::format("{}", x));
      break;
    }
    default:
      GDLAM_CHECK(false, "{}: attribute '{}' is neither text nor a number", where, name);
  }
  std::string out;
  for (size_t i = 0; i < parts.size(); ++i) out += (i ? " " : "") + parts[i];
  return out;
}

std::vector<std::string> ReadStrings(hid_t dset, const std::string& where) {
  Handle type(H5Dget_type(dset));
  GDLAM_CHECK(type.valid() && H5Tget_class(type.get()) == H5T_STRING, "{}: expected a list of strings", where);
  Handle space(H5Dget_space(dset));
  const hssize_t n = space.valid() ? H5Sget_simple_extent_npoints(space.get()) : -1;
  GDLAM_CHECK(n >= 0 && n < (1 << 26), "{}: damaged dataspace", where);
  return ReadStringValues(type.get(), size_t(n),
                          [&](hid_t mem, void* buf) { return H5Dread(dset, mem, H5S_ALL, H5S_ALL, H5P_DEFAULT, buf); },
                          where + ": cannot read (damaged file?)");
}

std::vector<std::string> LinkNames(hid_t group, const std::string& where) {
  H5G_info_t info;
  GDLAM_CHECK(H5Gget_info(group, &info) >= 0, "{}: damaged group", where);
  return NamesByIndex(info.nlinks, [&](hsize_t i, char* buf, size_t size) {
    return H5Lget_name_by_idx(group, ".", H5_INDEX_NAME, H5_ITER_INC, i, buf, size, H5P_DEFAULT);
  }, where + ": cannot list member");
}

std::vector<float> ReadFloats(hid_t dset, size_t count, const std::string& where) {
  std::vector<float> out(count);
  if (count > 0)
    CheckStatus(H5Dread(dset, H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()),
                where + ": cannot read (damaged file?)");
  return out;
}

}  // namespace gdlam::h5
