// .npy reader and writer: round trip and damaged files (never an out-of-bounds read).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "common/error.h"  // UserError
#include "common/npy.h"    // ReadNpy, WriteNpy

namespace gdlam {
namespace {

namespace fs = std::filesystem;

std::string Tmp(const std::string& name) { return (fs::temp_directory_path() / ("gdlam_npy_" + name)).string(); }

void WriteBytes(const std::string& path, const std::string& bytes) { std::ofstream(path, std::ios::binary) << bytes; }

std::string Header(const std::string& dict) {
  std::string h = dict;
  while ((10 + h.size() + 1) % 64) h.push_back(' ');
  h.push_back('\n');
  std::string out("\x93NUMPY\x01\x00", 8);
  out.push_back(char(h.size() & 0xff));
  out.push_back(char(h.size() >> 8));
  return out + h;
}

TEST(Npy, RoundTrip) {
  const std::vector<float> v = {1, 2, 3, 4, 5, 6.5f};
  WriteNpy(Tmp("rt.npy"), {2, 3}, v.data());
  const auto a = ReadNpy(Tmp("rt.npy"));
  EXPECT_EQ(a.shape, (std::vector<int64_t>{2, 3}));
  EXPECT_EQ(a.data, v);
}

TEST(Npy, ConvertsFloat64AndInts) {
  double d[2] = {1.5, -2};
  WriteBytes(Tmp("f8.npy"), Header("{'descr': '<f8', 'fortran_order': False, 'shape': (2,), }") +
                                std::string(reinterpret_cast<char*>(d), sizeof(d)));
  EXPECT_EQ(ReadNpy(Tmp("f8.npy")).data, (std::vector<float>{1.5f, -2.0f}));
  int32_t i[3] = {7, -1, 0};
  WriteBytes(Tmp("i4.npy"), Header("{'descr': '<i4', 'fortran_order': False, 'shape': (3,), }") +
                                std::string(reinterpret_cast<char*>(i), sizeof(i)));
  EXPECT_EQ(ReadNpy(Tmp("i4.npy")).data, (std::vector<float>{7, -1, 0}));
}

TEST(Npy, DamagedFilesAreUserErrors) {
  WriteBytes(Tmp("magic.npy"), "hello world, not numpy");
  EXPECT_THROW(ReadNpy(Tmp("magic.npy")), UserError);
  WriteBytes(Tmp("short.npy"), Header("{'descr': '<f4', 'fortran_order': False, 'shape': (100,), }") + "abcd");
  EXPECT_THROW(ReadNpy(Tmp("short.npy")), UserError);
  WriteBytes(Tmp("hlen.npy"), std::string("\x93NUMPY\x01\x00\xff\xff", 10) + "{}");
  EXPECT_THROW(ReadNpy(Tmp("hlen.npy")), UserError);
  WriteBytes(Tmp("fort.npy"), Header("{'descr': '<f4', 'fortran_order': True, 'shape': (1,), }") + "abcd");
  EXPECT_THROW(ReadNpy(Tmp("fort.npy")), UserError);
  WriteBytes(Tmp("be.npy"), Header("{'descr': '>f4', 'fortran_order': False, 'shape': (1,), }") + "abcd");
  EXPECT_THROW(ReadNpy(Tmp("be.npy")), UserError);
  WriteBytes(Tmp("c8.npy"), Header("{'descr': '<c8', 'fortran_order': False, 'shape': (1,), }") + "abcdabcd");
  EXPECT_THROW(ReadNpy(Tmp("c8.npy")), UserError);
  EXPECT_THROW(ReadNpy(Tmp("does_not_exist.npy")), UserError);
}

}  // namespace
}  // namespace gdlam
