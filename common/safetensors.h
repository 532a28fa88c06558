// The safetensors format (Hugging Face): an 8-byte little-endian header length N, N bytes of
// JSON {name: {dtype, shape, data_offsets: [begin, end]}, "__metadata__": {...}}, then the raw
// little-endian tensor bytes. Small and worth owning (issue 3: the DINOv2 tokenizer weights).
// Every malformed file is a UserError naming the file and the tensor; nothing reads out of bounds.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace gdlam {

enum class StDtype { kF64, kF32, kF16, kBF16, kI64, kI32, kI16, kI8, kU8, kBool };

/// Bytes per element of a dtype; its safetensors name ("F32", "BF16", ...).
size_t DtypeSize(StDtype d);
const char* DtypeName(StDtype d);

/// One tensor inside a mapped file: shape, dtype and its bytes (valid while the file lives).
struct TensorView {
  StDtype dtype;
  std::vector<int64_t> shape;
  const uint8_t* data = nullptr;
  size_t nbytes = 0;
  int64_t numel() const;
};

/// A safetensors file mapped read-only and checked when opened.
class SafetensorsFile {
 public:
  static std::unique_ptr<SafetensorsFile> Open(const std::string& path);
  /// Parses an in-memory copy (tests, fuzzing); `name` stands for the file in messages.
  static std::unique_ptr<SafetensorsFile> FromBytes(std::string bytes, const std::string& name);
  ~SafetensorsFile();

  const std::string& path() const { return path_; }
  const std::map<std::string, TensorView>& tensors() const { return tensors_; }
  const std::map<std::string, std::string>& metadata() const { return metadata_; }
  /// The tensor `name`; UserError naming the file when it is absent.
  const TensorView& at(const std::string& name) const;

 private:
  SafetensorsFile() = default;
  void Parse(const uint8_t* bytes, size_t size);
  std::string path_;
  std::string owned_;               // FromBytes storage
  void* map_ = nullptr;             // mmap of Open
  size_t map_size_ = 0;
  std::map<std::string, TensorView> tensors_;
  std::map<std::string, std::string> metadata_;
};

/// Values of a floating-point tensor (F64, F32, F16, BF16) as float32.
std::vector<float> ToFloat32(const TensorView& t, const std::string& where);

/// A tensor to write: dtype F32 only (what the project produces).
struct TensorToWrite {
  std::vector<int64_t> shape;
  std::vector<float> values;
};

/// Writes a F32 safetensors file atomically (temporary name, fsync, rename).
void WriteSafetensors(const std::string& path, const std::map<std::string, TensorToWrite>& tensors,
                      const std::map<std::string, std::string>& metadata = {});

}  // namespace gdlam
