// Safetensors reader (issue 3, tokenizer weights): round trip with Hugging Face names, each
// malformed-file case, and a fuzz-style sweep of truncations and bit flips that must only ever
// produce a UserError (this file also builds as test_safetensors_asan, under AddressSanitizer).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <random>

#include "common/error.h"        // UserError
#include "common/safetensors.h"  // SafetensorsFile, WriteSafetensors

namespace gdlam {
namespace {

namespace fs = std::filesystem;

std::string Tmp(const std::string& name) { return (fs::temp_directory_path() / ("gdlam_st_" + name)).string(); }

std::string FileBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

// A file in the layout of facebook/dinov2-with-registers-*, tiny.
std::string SmallFile() {
  std::map<std::string, TensorToWrite> t;
  t["embeddings.cls_token"] = {{1, 1, 4}, {1, 2, 3, 4}};
  t["embeddings.register_tokens"] = {{1, 2, 4}, {5, 6, 7, 8, 9, 10, 11, 12}};
  t["encoder.layer.0.layer_scale1.lambda1"] = {{4}, {0.5f, 0.25f, -1, 2}};
  WriteSafetensors(Tmp("small.safetensors"), t, {{"format", "pt"}});
  return FileBytes(Tmp("small.safetensors"));
}

std::string Handmade(const std::string& json, const std::string& data) {
  std::string out(8, '\0');
  for (int i = 0; i < 8; ++i) out[size_t(i)] = char((uint64_t(json.size()) >> (8 * i)) & 0xff);
  return out + json + data;
}

std::string ErrorOf(const std::string& bytes) {
  try {
    SafetensorsFile::FromBytes(bytes, "w.safetensors");
  } catch (const UserError& e) {
    return e.what();
  }
  return "";
}

TEST(Safetensors, RoundTripWithHuggingFaceNames) {
  SmallFile();
  auto f = SafetensorsFile::Open(Tmp("small.safetensors"));
  ASSERT_EQ(f->tensors().size(), 3u);
  const auto& reg = f->at("embeddings.register_tokens");
  EXPECT_EQ(reg.shape, (std::vector<int64_t>{1, 2, 4}));
  EXPECT_EQ(reg.dtype, StDtype::kF32);
  EXPECT_EQ(ToFloat32(reg, "reg"), (std::vector<float>{5, 6, 7, 8, 9, 10, 11, 12}));
  EXPECT_EQ(ToFloat32(f->at("encoder.layer.0.layer_scale1.lambda1"), "ls")[3], 2.0f);
  EXPECT_EQ(f->metadata().at("format"), "pt");
  EXPECT_THROW(f->at("embeddings.mask_token"), UserError);
}

TEST(Safetensors, HalfAndBfloat16Convert) {
  // F16 1.0 = 0x3c00, -2.0 = 0xc000, 2^-24 (smallest subnormal) = 0x0001; BF16 1.5 = 0x3fc0.
  const std::string f16("\x00\x3c\x00\xc0\x01\x00", 6), bf16("\xc0\x3f", 2);
  auto f = SafetensorsFile::FromBytes(
      Handmade("{\"a\":{\"dtype\":\"F16\",\"shape\":[3],\"data_offsets\":[0,6]},"
               "\"b\":{\"dtype\":\"BF16\",\"shape\":[1],\"data_offsets\":[6,8]}}",
               f16 + bf16),
      "h");
  const auto a = ToFloat32(f->at("a"), "a");
  EXPECT_EQ(a[0], 1.0f);
  EXPECT_EQ(a[1], -2.0f);
  EXPECT_EQ(a[2], 5.9604644775390625e-08f);
  EXPECT_EQ(ToFloat32(f->at("b"), "b")[0], 1.5f);
}

TEST(Safetensors, MalformedFilesNameTheProblem) {
  auto expect = [](const std::string& bytes, const std::string& what) {
    const std::string e = ErrorOf(bytes);
    EXPECT_NE(e.find(what), std::string::npos) << "got: '" << e << "', expected it to mention '" << what << "'";
    EXPECT_NE(e.find("w.safetensors"), std::string::npos) << e;
  };
  const std::string t1 = "{\"x\":{\"dtype\":\"F32\",\"shape\":[2],\"data_offsets\":[0,8]}}";
  expect("abc", "truncated");
  expect(std::string(8, '\xff'), "implausible");                           // bad header length
  expect(Handmade(t1, "").substr(0, 20), "truncated");                      // header cut short
  expect(Handmade(t1, "1234"), "outside");                                  // data cut short
  expect(Handmade("{not json", ""), "not valid JSON");
  expect(Handmade("[1,2]", ""), "not a JSON object");
  expect(Handmade("{\"x\":{\"dtype\":\"C64\",\"shape\":[1],\"data_offsets\":[0,8]}}", std::string(8, 'a')),
         "unsupported dtype 'C64'");
  expect(Handmade("{\"x\":{\"dtype\":\"F32\",\"shape\":[3],\"data_offsets\":[0,8]}}", std::string(8, 'a')),
         "12 bytes expected");
  expect(Handmade("{\"x\":{\"dtype\":\"F32\",\"shape\":[-1],\"data_offsets\":[0,8]}}", std::string(8, 'a')), "negative");
  expect(Handmade("{\"x\":{\"dtype\":\"F32\",\"shape\":[2],\"data_offsets\":[8,0]}}", std::string(8, 'a')), "outside");
  expect(Handmade("{\"x\":{\"dtype\":\"F32\",\"shape\":[2]}}", ""), "data_offsets");
  expect(Handmade("{\"x\":{\"dtype\":\"F32\",\"shape\":[2],\"data_offsets\":[0,8]},"
                  "\"y\":{\"dtype\":\"F32\",\"shape\":[1],\"data_offsets\":[4,8]}}",
                  std::string(8, 'a')),
         "overlap");
  expect(Handmade("{\"x\":{\"dtype\":\"F32\",\"shape\":[4294967296,4294967296],\"data_offsets\":[0,8]}}",
                  std::string(8, 'a')),
         "too large");
  EXPECT_THROW(SafetensorsFile::Open(Tmp("no_such_file")), UserError);
}

TEST(Safetensors, FuzzTruncationsAndBitFlipsNeverCrash) {
  const std::string good = SmallFile();
  int accepted = 0, rejected = 0;
  for (size_t len = 0; len < good.size(); ++len) {  // every truncation
    const std::string e = ErrorOf(good.substr(0, len));
    (e.empty() ? accepted : rejected)++;
  }
  EXPECT_EQ(accepted, 0) << "a truncated file was accepted";
  std::mt19937 rng(123);
  for (int i = 0; i < 3000; ++i) {  // random bit flips, mostly in the header
    std::string bad = good;
    const int flips = 1 + int(rng() % 4);
    for (int k = 0; k < flips; ++k) {
      const size_t pos = rng() % 2 ? rng() % std::min<size_t>(bad.size(), 200) : rng() % bad.size();
      bad[pos] = char(bad[pos] ^ (1 << (rng() % 8)));
    }
    try {
      auto f = SafetensorsFile::FromBytes(bad, "fuzz");
      for (const auto& [name, t] : f->tensors())
        if (t.dtype == StDtype::kF32 || t.dtype == StDtype::kF16 || t.dtype == StDtype::kBF16 || t.dtype == StDtype::kF64)
          ToFloat32(t, name);  // touches every byte the header claims
      ++accepted;
    } catch (const UserError&) {
      ++rejected;
    }
  }
  std::printf("fuzz: %d accepted, %d rejected with a UserError, no crash\n", accepted, rejected);
  EXPECT_GT(rejected, 100);
}

}  // namespace
}  // namespace gdlam
