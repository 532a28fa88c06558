// Small RAII and checking layer over the HDF5 C API for the episode store, checkpoints, the
// feature cache, the export and ingest. Every failure is a UserError naming the file and the
// object, never an HDF5 error-stack dump.
#pragma once

#include <hdf5.h>

#include <cstdint>
#include <string>
#include <vector>

namespace gdlam::h5 {

/// Turns off HDF5's automatic error printing for the calling thread (the stack is per thread).
void Quiet();

/// An owned hid_t closed with the matching H5*close.
class Handle {
 public:
  Handle() = default;
  explicit Handle(hid_t id) : id_(id) {}
  ~Handle() { Reset(); }
  Handle(Handle&& o) noexcept : id_(o.id_) { o.id_ = -1; }
  Handle& operator=(Handle&& o) noexcept { if (this != &o) { Reset(); id_ = o.id_; o.id_ = -1; } return *this; }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;
  hid_t get() const { return id_; }
  bool valid() const { return id_ >= 0; }
  void Reset();

 private:
  hid_t id_ = -1;
};

/// Writes a dataset of `type` with `dims`; chunk empty = contiguous; level > 0 adds deflate.
void WriteDataset(hid_t loc, const std::string& name, hid_t type, const std::vector<hsize_t>& dims,
                  const void* data, const std::vector<hsize_t>& chunk, int level, const std::string& where);

/// Writes uint8 frames [T, ...] as a dataset of one frame per chunk with deflate `level` > 0: the
/// frames are compressed with zlib on up to `threads` threads outside HDF5 (its thread-safe build
/// runs every call, filters included, behind one lock) and stored with H5Dwrite_chunk. The chunks
/// are what HDF5's own deflate filter writes (a zlib stream); any HDF5 reader reads them.
void WriteDeflatedFrames(hid_t loc, const std::string& name, const std::vector<hsize_t>& dims, const uint8_t* data,
                         int level, int threads, const std::string& where);

void WriteAttr(hid_t loc, const std::string& name, const std::string& value, const std::string& where);
void WriteAttr(hid_t loc, const std::string& name, const std::vector<std::string>& values, const std::string& where);
void WriteAttr(hid_t loc, const std::string& name, const std::vector<double>& values, const std::string& where);
void WriteAttr(hid_t loc, const std::string& name, int64_t value, const std::string& where);

bool HasAttr(hid_t loc, const std::string& name);
std::string ReadAttrString(hid_t loc, const std::string& name, const std::string& where);
std::vector<std::string> ReadAttrStrings(hid_t loc, const std::string& name, const std::string& where);
std::vector<double> ReadAttrDoubles(hid_t loc, const std::string& name, const std::string& where);
int64_t ReadAttrInt(hid_t loc, const std::string& name, const std::string& where);

/// Dims of a dataset; fails unless its element type is `expect_class` of `expect_size` bytes
/// (and unsigned when `expect_unsigned`).
std::vector<hsize_t> DatasetDims(hid_t dset, H5T_class_t expect_class, size_t expect_size, bool expect_unsigned,
                                 const std::string& where);

/// Names of the attributes of an object, in name order.
std::vector<std::string> AttrNames(hid_t loc, const std::string& where);
/// An attribute of any scalar type as text: strings as they are, numbers as printed.
std::string ReadAttrAsText(hid_t loc, const std::string& name, const std::string& where);
/// A 1-D dataset of fixed- or variable-length strings (robomimic's mask lists).
std::vector<std::string> ReadStrings(hid_t dset, const std::string& where);

/// Names of the links of a group, in name order; UserError naming `where` when it is damaged.
std::vector<std::string> LinkNames(hid_t group, const std::string& where);

/// Reads a whole float32 dataset.
std::vector<float> ReadFloats(hid_t dset, size_t count, const std::string& where);

}  // namespace gdlam::h5
