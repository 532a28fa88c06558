#include "eval/codes_io.h"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "common/error.h"    // GDLAM_CHECK
#include "common/npy.h"      // ReadNpy, WriteNpy
#include "common/hdf5_util.h"  // h5::Handle, h5::Quiet, h5::LinkNames

namespace gdlam::eval {

namespace {


std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return s;
}

std::string Trim(const std::string& s) {
  size_t b = 0, e = s.size();
  while (b < e && std::isspace(static_cast<unsigned char>(s[b]))) ++b;
  while (e > b && std::isspace(static_cast<unsigned char>(s[e - 1]))) --e;
  return s.substr(b, e - b);
}

std::string ShapeText(const std::vector<hsize_t>& dims) {
  std::string s = "[";
  for (size_t i = 0; i < dims.size(); ++i) s += (i ? ", " : "") + std::to_string(dims[i]);
  return s + "]";
}

// Arrays (npy, HDF5) name cells by 0-based row and column, like the code that reads them.
void CheckFinite(const Matrix& m, const std::string& where) {
  for (Eigen::Index r = 0; r < m.rows(); ++r)
    for (Eigen::Index c = 0; c < m.cols(); ++c)
      GDLAM_CHECK(std::isfinite(m(r, c)), "{}: row {}, column {} (0-based) is {}, expected a finite number", where, r,
                  c, m(r, c));
}

struct DatasetEntry {
  std::string name;  // path from the root, no leading '/'
  std::vector<hsize_t> dims;
};

// Every dataset in the file with its shape, for the "which key?" message. Depth-capped so a
// file with a hard-link cycle cannot recurse forever.
void ListDatasets(hid_t group, const std::string& prefix, int depth, const std::string& where,
                  std::vector<DatasetEntry>* out) {
  if (depth > 16) return;
  for (const auto& link : h5::LinkNames(group, where)) {
    h5::Handle obj(H5Oopen(group, link.c_str(), H5P_DEFAULT));
    if (!obj.valid()) continue;  // dangling soft or external link
    const std::string name = prefix.empty() ? link : prefix + "/" + link;
    const H5I_type_t type = H5Iget_type(obj.get());
    if (type == H5I_GROUP) {
      ListDatasets(obj.get(), name, depth + 1, where, out);
    } else if (type == H5I_DATASET) {
      h5::Handle space(H5Dget_space(obj.get()));
      const int rank = space.valid() ? H5Sget_simple_extent_ndims(space.get()) : -1;
      std::vector<hsize_t> dims(size_t(std::max(rank, 0)));
      if (rank > 0) H5Sget_simple_extent_dims(space.get(), dims.data(), nullptr);
      out->push_back({name, dims});
    }
  }
}

std::string DatasetListText(const std::vector<DatasetEntry>& all) {
  if (all.empty()) return "none";
  std::string s;
  for (const auto& d : all) s += (s.empty() ? "" : ", ") + d.name + " " + ShapeText(d.dims);
  return s;
}

Matrix ReadHdf5(const std::string& path, const std::string& key_in, const std::string& where) {
  h5::Quiet();
  h5::Handle file(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
  GDLAM_CHECK(file.valid(), "{}: cannot open as an HDF5 file (damaged, or not HDF5?)", where);
  std::vector<DatasetEntry> all;
  ListDatasets(file.get(), "", 0, where, &all);

  std::string key = key_in;
  while (!key.empty() && key.front() == '/') key.erase(key.begin());
  const DatasetEntry* chosen = nullptr;
  if (key.empty()) {
    std::vector<const DatasetEntry*> root_2d;
    for (const auto& d : all)
      if (d.name.find('/') == std::string::npos && d.dims.size() == 2) root_2d.push_back(&d);
    GDLAM_CHECK(root_2d.size() == 1,
                "{}: no dataset key given and the file holds {} 2-D datasets at its root, expected exactly one; name "
                "one of its datasets: {}",
                where, root_2d.size(), DatasetListText(all));
    chosen = root_2d[0];
  } else {
    for (const auto& d : all)
      if (d.name == key) chosen = &d;
    GDLAM_CHECK(chosen != nullptr, "{}: no dataset '{}'; the file holds: {}", where, key, DatasetListText(all));
  }

  const std::string dwhere = fmt::format("{} dataset '{}'", where, chosen->name);
  GDLAM_CHECK(chosen->dims.size() == 1 || chosen->dims.size() == 2, "{}: shape {} is not 1-D or 2-D", dwhere,
              ShapeText(chosen->dims));
  h5::Handle dset(H5Dopen2(file.get(), chosen->name.c_str(), H5P_DEFAULT));
  GDLAM_CHECK(dset.valid(), "{}: cannot open", dwhere);
  h5::Handle type(H5Dget_type(dset.get()));
  const H5T_class_t cls = type.valid() ? H5Tget_class(type.get()) : H5T_NO_CLASS;
  GDLAM_CHECK(cls == H5T_FLOAT || cls == H5T_INTEGER, "{}: expected a float or integer dataset, found another type",
              dwhere);
  const auto rows = Eigen::Index(chosen->dims[0]);
  const auto cols = chosen->dims.size() == 2 ? Eigen::Index(chosen->dims[1]) : Eigen::Index(1);
  GDLAM_CHECK(rows > 0 && cols > 0, "{}: shape {} holds no values", dwhere, ShapeText(chosen->dims));
  // HDF5 converts any integer or float type to native double on read.
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> buf(rows, cols);
  GDLAM_CHECK(H5Dread(dset.get(), H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, buf.data()) >= 0,
              "{}: cannot read (damaged file?)", dwhere);
  Matrix m = buf;
  CheckFinite(m, dwhere);
  return m;
}

Matrix ReadNpyMatrix(const std::string& path, const std::string& where) {
  const NpyArray a = ReadNpy(path);  // float32: .npy float64 inputs lose precision beyond 1e-7
  GDLAM_CHECK(a.shape.size() == 1 || a.shape.size() == 2, "{}: expected a 1-D or 2-D array, found {} dimensions", where,
              a.shape.size());
  const auto rows = Eigen::Index(a.shape[0]);
  const auto cols = a.shape.size() == 2 ? Eigen::Index(a.shape[1]) : Eigen::Index(1);
  GDLAM_CHECK(rows > 0 && cols > 0, "{}: the array holds no values", where);
  Matrix m(rows, cols);
  for (Eigen::Index r = 0; r < rows; ++r)
    for (Eigen::Index c = 0; c < cols; ++c) m(r, c) = a.data[size_t(r * cols + c)];
  CheckFinite(m, where);
  return m;
}

// Headerless CSV. Blank lines are skipped; lines and columns in messages are 1-based, as an editor
// shows them.
Matrix ReadCsv(const std::string& path, const std::string& where) {
  std::ifstream in(path);
  GDLAM_CHECK(in.good(), "{}: cannot open for reading", where);
  std::vector<std::vector<double>> rows;
  std::string line;
  int line_no = 0;
  size_t width = 0;
  int width_line = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (Trim(line).empty()) continue;
    std::vector<double> row;
    size_t start = 0;
    while (true) {
      const size_t comma = line.find(',', start);
      const std::string cell = Trim(line.substr(start, comma == std::string::npos ? std::string::npos : comma - start));
      const int col = int(row.size()) + 1;
      char* end = nullptr;
      // Overflow gives +-HUGE_VAL, caught as non-finite below; underflow to a denormal is fine.
      const double v = cell.empty() ? 0.0 : std::strtod(cell.c_str(), &end);
      GDLAM_CHECK(!cell.empty() && end == cell.c_str() + cell.size(), "{}: line {}, column {}: '{}' is not a number",
                  where, line_no, col, cell);
      GDLAM_CHECK(std::isfinite(v), "{}: line {}, column {} is {}, expected a finite number", where, line_no, col,
                  cell);
      row.push_back(v);
      if (comma == std::string::npos) break;
      start = comma + 1;
    }
    if (rows.empty()) {
      width = row.size();
      width_line = line_no;
    }
    GDLAM_CHECK(row.size() == width, "{}: line {} has {} columns, but line {} has {}", where, line_no, row.size(),
                width_line, width);
    rows.push_back(std::move(row));
  }
  GDLAM_CHECK(!rows.empty(), "{}: holds no rows", where);
  Matrix m(Eigen::Index(rows.size()), Eigen::Index(width));
  for (size_t r = 0; r < rows.size(); ++r)
    for (size_t c = 0; c < width; ++c) m(Eigen::Index(r), Eigen::Index(c)) = rows[r][c];
  return m;
}

}  // namespace

Matrix ReadMatrix(const std::string& path, const std::string& hdf5_key, const std::string& what) {
  const std::string where = what + " " + path;
  GDLAM_CHECK(std::filesystem::is_regular_file(path), "{}: no such file", where);
  const std::string ext = Lower(std::filesystem::path(path).extension().string());
  if (ext == ".h5" || ext == ".hdf5") return ReadHdf5(path, hdf5_key, where);
  GDLAM_CHECK(hdf5_key.empty(), "{}: a dataset key '{}' was given, but only .h5 / .hdf5 files have datasets", where,
              hdf5_key);
  if (ext == ".npy") return ReadNpyMatrix(path, where);
  return ReadCsv(path, where);
}

std::vector<int> ParseGroups(const std::string& spec, int total_units) {
  GDLAM_CHECK(total_units > 0, "groups '{}': the code has C = {} units, expected at least one", spec, total_units);
  if (Trim(spec).empty()) return {total_units};
  std::vector<int> sizes;
  int64_t sum = 0;
  size_t start = 0;
  while (true) {
    const size_t comma = spec.find(',', start);
    const std::string tok = Trim(spec.substr(start, comma == std::string::npos ? std::string::npos : comma - start));
    char* end = nullptr;
    errno = 0;
    const long v = tok.empty() ? 0 : std::strtol(tok.c_str(), &end, 10);
    GDLAM_CHECK(!tok.empty() && end == tok.c_str() + tok.size() && errno != ERANGE && v > 0 && v <= (1 << 30),
                "groups '{}': group {} size '{}' is not a positive integer", spec, sizes.size(), tok);
    sizes.push_back(int(v));
    sum += v;
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  GDLAM_CHECK(sum == total_units, "groups '{}': the {} sizes sum to {}, but the code has C = {} units", spec,
              sizes.size(), sum, total_units);
  return sizes;
}

void WriteMatrixNpy(const std::string& path, const Matrix& m) {
  std::vector<float> buf(size_t(m.size()));
  for (Eigen::Index r = 0; r < m.rows(); ++r)
    for (Eigen::Index c = 0; c < m.cols(); ++c) buf[size_t(r * m.cols() + c)] = float(m(r, c));
  WriteNpy(path, {int64_t(m.rows()), int64_t(m.cols())}, buf.data());
}

}  // namespace gdlam::eval
