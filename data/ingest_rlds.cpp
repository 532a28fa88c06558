#include "data/ingest_rlds.h"

#include <opencv2/imgcodecs.hpp>  // cv::imdecode

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <stdexcept>
#include <utility>
#include <vector>

#include "common/error.h"          // GDLAM_CHECK, UserError
#include "common/progress.h"       // Progress
#include "common/tfrecord.h"       // TfRecordReader, WriteTfRecord
#include "proto/tf_example.pb.h"   // tfex::Example

namespace gdlam::data {

namespace fs = std::filesystem;
using json = nlohmann::ordered_json;  // keeps the file's order: "the first image listed"

namespace {

// A leaf of the TFDS feature tree, keyed by its flattened name ("steps/observation/image_0").
struct Leaf {
  std::string kind;             // "image", "tensor", "text", or the class name of anything else
  std::vector<int64_t> dims;    // per step for features under steps/
  std::string dtype, encoding;
};

json ReadJson(const fs::path& path) {
  std::ifstream in(path);
  GDLAM_CHECK(in.good(), "{}: cannot open (an RLDS dataset directory holds features.json and dataset_info.json)",
              path.string());
  try {
    return json::parse(in);
  } catch (const json::exception& e) {
    throw UserError(fmt::format("{}: not valid JSON: {}", path.string(), e.what()));
  }
}

std::vector<int64_t> Dims(const json& shape) {
  std::vector<int64_t> out;
  if (shape.is_object() && shape.contains("dimensions"))
    for (const auto& d : shape.at("dimensions")) out.push_back(d.is_string() ? std::stoll(d.get<std::string>()) : d.get<int64_t>());
  return out;
}

// Walks a FeaturesDict node. A Dataset/Sequence ("steps") holds its per-step dict under
// sequence.feature (TFDS) or feature.
using Leaves = std::vector<std::pair<std::string, Leaf>>;  // in the file's order

const Leaf* Find(const Leaves& leaves, const std::string& key) {
  for (const auto& [k, l] : leaves)
    if (k == key) return &l;
  return nullptr;
}

// Throws json::exception on a malformed tree (the caller names the file).
void Walk(const json& node, const std::string& prefix, Leaves* leaves) {
  if (!node.is_object()) return;
  if (node.contains("featuresDict")) {
    const auto& f = node.at("featuresDict").at("features");
    for (auto it = f.begin(); it != f.end(); ++it) Walk(it.value(), prefix.empty() ? it.key() : prefix + "/" + it.key(), leaves);
    return;
  }
  if (node.contains("sequence")) return Walk(node.at("sequence").at("feature"), prefix, leaves);
  if (node.contains("feature") && node.at("feature").is_object()) {
    json inner = node.at("feature");
    if (!inner.contains("featuresDict") && !inner.contains("image") && !inner.contains("tensor"))
      inner = json{{"featuresDict", {{"features", inner}}}};
    return Walk(inner, prefix, leaves);
  }
  Leaf leaf;
  if (node.contains("image")) {
    leaf.kind = "image";
    leaf.dims = Dims(node.at("image").value("shape", json::object()));
    leaf.dtype = node.at("image").value("dtype", "uint8");
    leaf.encoding = node.at("image").value("encodingFormat", "png");
  } else if (node.contains("tensor")) {
    leaf.kind = "tensor";
    leaf.dims = Dims(node.at("tensor").value("shape", json::object()));
    leaf.dtype = node.at("tensor").value("dtype", "float32");
    leaf.encoding = node.at("tensor").value("encoding", "none");
  } else if (node.contains("text")) {
    leaf.kind = "text";
  } else {
    leaf.kind = node.value("pythonClassName", "unknown");
  }
  leaves->emplace_back(prefix, leaf);
}

// Shards of `split` in the directory, in shard order, and how many the names announce.
std::vector<fs::path> Shards(const fs::path& dir, const std::string& name, const std::string& split, int64_t* announced) {
  const std::string prefix = name + "-" + split + ".tfrecord-";
  std::vector<fs::path> out;
  *announced = -1;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    const std::string f = e.path().filename().string();
    if (f.rfind(prefix, 0) != 0) continue;
    out.push_back(e.path());
    const auto of = f.rfind("-of-");
    if (of != std::string::npos) *announced = std::max<int64_t>(*announced, std::atoll(f.c_str() + of + 4));
  }
  std::sort(out.begin(), out.end());
  return out;
}

class DatasetReader {
 public:
  DatasetReader(const fs::path& dir, const RldsOptions& format, IngestSink* sink, IngestReport* report)
      : dir_(dir), format_(format), sink_(sink), report_(report) {
    try {
      ReadMetadata(dir, format, sink);
    } catch (const json::exception& e) {  // a field of the wrong type or shape
      throw UserError(fmt::format("{}: dataset_info.json or features.json is malformed: {}", dir.string(), e.what()));
    } catch (const std::logic_error& e) {  // std::stoll of a dimension that is not a number
      throw UserError(fmt::format("{}: features.json holds a shape that is not a number: {}", dir.string(), e.what()));
    }
  }

  void ReadMetadata(const fs::path& dir, const RldsOptions& format, IngestSink* sink) {
    const json info = ReadJson(dir / "dataset_info.json");
    name_ = info.value("name", "");
    GDLAM_CHECK(!name_.empty(), "{}: no dataset name", (dir / "dataset_info.json").string());
    if (info.contains("splits"))
      for (const auto& s : info["splits"])
        if (s.value("name", "") == format.split && s.contains("shardLengths"))
          for (const auto& n : s["shardLengths"]) lengths_.push_back(n.is_string() ? std::stoll(n.get<std::string>()) : n.get<int64_t>());
    Leaves leaves;
    Walk(ReadJson(dir / "features.json"), "", &leaves);
    const std::string features = (dir / "features.json").string();
    image_key_ = format.image_key;
    if (image_key_.empty()) {
      std::string all;
      for (const auto& [k, l] : leaves)
        if (l.kind == "image" && k.rfind("steps/", 0) == 0) {
          if (image_key_.empty()) image_key_ = k;
          all += (all.empty() ? "" : ", ") + k;
        }
      GDLAM_CHECK(!image_key_.empty(), "{}: no image feature under steps/", features);
      spdlog::info("rlds {}: reading image '{}' (images: {}; --image-key chooses)", name_, image_key_, all);
    }
    const Leaf* image = Find(leaves, image_key_);
    GDLAM_CHECK(image && image->kind == "image", "{}: '{}' is not an image feature", features, image_key_);
    action_key_ = format.action_key;
    const Leaf* standard = Find(leaves, "steps/action");
    if (action_key_.empty() && standard && standard->kind == "tensor") action_key_ = "steps/action";
    if (!action_key_.empty()) {
      const Leaf* action = Find(leaves, action_key_);
      GDLAM_CHECK(action && action->kind == "tensor",
                  "{}: '{}' is not a tensor feature (--action-key names one, e.g. steps/action)", features, action_key_);
      int64_t dim = 1;
      for (int64_t d : action->dims) dim = d > 0 && dim <= (int64_t(1) << 20) ? dim * d : -1;
      GDLAM_CHECK(dim > 0 && dim <= (int64_t(1) << 20), "{}: '{}' has no fixed shape", features, action_key_);
      action_dim_ = int(dim);
      spdlog::info("rlds {}: actions '{}' ({}-D)", name_, action_key_, action_dim_);
    } else {
      spdlog::info("rlds {}: no steps/action tensor; ingesting without actions (--action-key names one)", name_);
    }
    int64_t announced = 0;
    shards_ = Shards(dir, name_, format.split, &announced);
    GDLAM_CHECK(!shards_.empty(), "{}: no shard {}-{}.tfrecord-* (is the split '{}' right?)", dir.string(), name_,
                format.split, format.split);
    if (announced > int64_t(shards_.size()))
      sink->Problem("missing shard", fmt::format("{}: {} of {} shards of split '{}' are present", dir.string(),
                                                 shards_.size(), announced, format.split));
  }

  const std::vector<fs::path>& shards() const { return shards_; }

  void ReadShard(size_t k, const std::function<void(uint64_t)>& progress) {
    const std::string shard = shards_[k].string();
    ++report_->sources;
    std::unique_ptr<TfRecordReader> opened;
    try {
      opened = std::make_unique<TfRecordReader>(shard);
    } catch (const UserError& e) {
      ++report_->sources_skipped;
      sink_->Problem("unreadable shard", std::string(e.what()) + "; shard skipped");
      return;
    }
    TfRecordReader& reader = *opened;
    std::string bytes;
    int64_t records = 0;
    while (true) {
      const auto st = reader.Next(&bytes);
      if (st == TfRecordReader::Status::kEnd) break;
      if (st != TfRecordReader::Status::kOk) {
        ++report_->items;
        ++report_->items_skipped;
        const bool fatal = st != TfRecordReader::Status::kBadData;
        sink_->Problem(st == TfRecordReader::Status::kTruncated ? "truncated shard" : "bad CRC",
                       fmt::format("{}: record {} at byte {}: {}; skipped", shard, reader.index(), reader.offset(),
                                   TfRecordStatusText(st)));
        if (fatal) break;
        continue;
      }
      ++records;
      Episode(shard, reader.index(), bytes);
      progress(reader.bytes_read());
    }
    progress(reader.file_size());
    // The file names count records per shard: fewer means records were lost.
    const std::string base = shards_[k].filename().string();
    const auto dash = base.rfind("-of-");
    const int64_t index = dash == std::string::npos ? -1 : std::atoll(base.c_str() + base.rfind('-', dash - 1) + 1);
    if (index >= 0 && size_t(index) < lengths_.size() && records != lengths_[size_t(index)] &&
        reader.index() + 1 == records)  // damage above is already reported
      sink_->Problem("shard length", fmt::format("{}: {} records, dataset_info.json announces {}", shard, records,
                                                 lengths_[size_t(index)]));
  }

 private:
  void Episode(const std::string& shard, int64_t record, const std::string& bytes) {
    ++report_->items;
    const std::string where = fmt::format("{}: record {}", shard, record);
    auto skip = [&](const std::string& reason, const std::string& why) {
      ++report_->items_skipped;
      sink_->Problem(reason, fmt::format("{}: {}; skipped", where, why));
    };
    tfex::Example ex;
    if (!ex.ParseFromString(bytes)) return skip("not an Example", "not a tf.train.Example");
    const auto& f = ex.features().feature();
    const auto img = f.find(image_key_);
    if (img == f.end() || !img->second.has_bytes_list()) return skip("missing key", fmt::format("no '{}' images", image_key_));
    const auto& images = img->second.bytes_list().value();
    const int64_t T = images.size();
    std::vector<float> actions;
    if (action_dim_ > 0) {
      const auto act = f.find(action_key_);
      if (act == f.end()) return skip("missing key", fmt::format("no '{}'", action_key_));
      if (act->second.has_float_list()) {
        actions.assign(act->second.float_list().value().begin(), act->second.float_list().value().end());
      } else if (act->second.has_int64_list()) {
        for (auto v : act->second.int64_list().value()) actions.push_back(float(v));
      } else {
        return skip("bad shape", fmt::format("'{}' holds no numbers", action_key_));
      }
      if (int64_t(actions.size()) != T * action_dim_)
        return skip("bad shape", fmt::format("'{}' holds {} values for {} steps of {}-D actions", action_key_, actions.size(),
                                             T, action_dim_));
      for (size_t i = 0; i < actions.size(); ++i)
        if (!std::isfinite(actions[i]))
          return skip("bad value", fmt::format("'{}' is not finite at step {}", action_key_, i / size_t(action_dim_)));
    }
    std::vector<std::pair<std::string, std::string>> attrs = {
        {"dataset", name_}, {"file", shard}, {"record", std::to_string(record)}, {"image_key", image_key_}};
    const auto path = f.find("episode_metadata/file_path");
    if (path != f.end() && path->second.has_bytes_list() && path->second.bytes_list().value_size() == 1)
      attrs.emplace_back("file_path", path->second.bytes_list().value(0));
    if (!sink_->Begin(where, action_dim_, format_.fps, std::move(attrs), T)) {
      ++report_->items_skipped;
      return;
    }
    for (int64_t t = 0; t < T; ++t) {
      const std::string& b = images[int(t)];
      cv::Mat bgr;
      try {
        bgr = cv::imdecode(cv::Mat(1, int(b.size()), CV_8UC1, const_cast<char*>(b.data())), cv::IMREAD_COLOR);
      } catch (const cv::Exception&) {
      }
      if (bgr.empty()) {
        ++report_->failed_frames;
        sink_->Problem("undecodable image", fmt::format("{}: step {} of '{}' does not decode; episode split there", where,
                                                        t, image_key_));
        sink_->Gap();
        continue;
      }
      sink_->Frame(t, bgr, false, action_dim_ > 0 ? actions.data() + size_t(t) * size_t(action_dim_) : nullptr);
    }
    sink_->End();
  }

  fs::path dir_;
  RldsOptions format_;
  IngestSink* sink_;
  IngestReport* report_;
  std::string name_, image_key_, action_key_;
  int action_dim_ = 0;
  std::vector<int64_t> lengths_;  // [shard] records, from dataset_info.json
  std::vector<fs::path> shards_;
};

uint64_t FileSize(const fs::path& p) {
  std::error_code ec;
  const auto n = fs::file_size(p, ec);
  return ec ? 0 : uint64_t(n);  // an unreadable shard is reported when it is read
}

}  // namespace

IngestReport IngestRlds(const std::vector<std::string>& dirs, const std::string& out_dir, const pb::Config& cfg,
                        const RldsOptions& format, const IngestOptions& options) {
  const auto start = std::chrono::steady_clock::now();
  IngestReport report;
  IngestSink sink(out_dir, cfg, options, &report);
  std::vector<std::unique_ptr<DatasetReader>> readers;
  uint64_t total = 0;
  for (const auto& d : dirs) {
    try {
      readers.push_back(std::make_unique<DatasetReader>(d, format, &sink, &report));
    } catch (const UserError& e) {  // its metadata are missing or damaged: the whole directory
      ++report.sources;
      ++report.sources_skipped;
      sink.Problem("damaged dataset", std::string(e.what()) + "; dataset skipped");
      continue;
    }
    for (const auto& s : readers.back()->shards()) total += FileSize(s);
  }
  Progress progress("ingest rlds", double(total) / 1e6, "MB");
  uint64_t before = 0;
  for (auto& r : readers)
    for (size_t k = 0; k < r->shards().size(); ++k) {
      r->ReadShard(k, [&](uint64_t bytes) { progress.Update(double(before + bytes) / 1e6, fmt::format("{} frames", report.frames)); });
      before += FileSize(r->shards()[k]);
    }
  sink.Commit();
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

void WriteRlds(const std::string& dir, const std::string& name, const std::vector<RldsEpisode>& episodes, int shards,
               const std::string& image_key, const std::string& encoding, int height, int width) {
  fs::create_directories(dir);
  const int A = episodes.empty() ? 0 : episodes[0].action_dim;
  auto tensor = [](std::vector<int64_t> dims, const std::string& dtype) {
    json d = json::array();
    for (auto x : dims) d.push_back(std::to_string(x));
    return json{{"pythonClassName", "tensorflow_datasets.core.features.tensor_feature.Tensor"},
                {"tensor", {{"shape", {{"dimensions", d}}}, {"dtype", dtype}, {"encoding", "none"}}}};
  };
  json obs = {{"pythonClassName", "tensorflow_datasets.core.features.features_dict.FeaturesDict"},
              {"featuresDict", {{"features", {{image_key, {{"pythonClassName", "tensorflow_datasets.core.features.image_feature.Image"},
                                                           {"image", {{"shape", {{"dimensions", {std::to_string(height), std::to_string(width), "3"}}}},
                                                                      {"dtype", "uint8"}, {"encodingFormat", encoding}}}}},
                                               {"state", tensor({7}, "float32")}}}}}};
  json step = {{"observation", obs}, {"action", tensor({A}, "float32")}, {"is_first", tensor({}, "bool")}};
  json features = {
      {"pythonClassName", "tensorflow_datasets.core.features.features_dict.FeaturesDict"},
      {"featuresDict",
       {{"features",
         {{"steps", {{"pythonClassName", "tensorflow_datasets.core.features.dataset_feature.Dataset"},
                     {"sequence", {{"feature", {{"pythonClassName", "tensorflow_datasets.core.features.features_dict.FeaturesDict"},
                                                {"featuresDict", {{"features", step}}}}},
                                   {"length", "-1"}}}}},
          {"episode_metadata", {{"pythonClassName", "tensorflow_datasets.core.features.features_dict.FeaturesDict"},
                                {"featuresDict", {{"features", {{"file_path", {{"text", json::object()}}}}}}}}}}}}}};
  json lengths = json::array();
  for (int s = 0; s < shards; ++s) {
    const std::string file = fmt::format("{}/{}-train.tfrecord-{:05d}-of-{:05d}", dir, name, s, shards);
    std::ofstream out(file, std::ios::binary | std::ios::trunc);
    GDLAM_CHECK(out.good(), "{}: cannot create", file);
    int64_t n = 0;
    for (size_t e = size_t(s); e < episodes.size(); e += size_t(shards)) {
      const auto& ep = episodes[e];
      tfex::Example ex;
      auto& f = *ex.mutable_features()->mutable_feature();
      auto* img = f["steps/observation/" + image_key].mutable_bytes_list();
      for (const auto& b : ep.images) img->add_value(b);
      auto* act = f["steps/action"].mutable_float_list();
      for (float v : ep.actions) act->add_value(v);
      auto* first = f["steps/is_first"].mutable_int64_list();
      for (size_t t = 0; t < ep.images.size(); ++t) first->add_value(t == 0);
      auto* state = f["steps/observation/state"].mutable_float_list();
      for (size_t t = 0; t < ep.images.size() * 7; ++t) state->add_value(0.f);
      f["episode_metadata/file_path"].mutable_bytes_list()->add_value(ep.file_path);
      WriteTfRecord(out, ex.SerializeAsString());
      ++n;
    }
    GDLAM_CHECK(out.good(), "{}: write failed", file);
    lengths.push_back(std::to_string(n));
  }
  json info = {{"name", name}, {"version", "1.0.0"}, {"moduleName", "gdlam.tests"},
               {"splits", json::array({{{"name", "train"}, {"filepathTemplate", "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}"},
                                        {"shardLengths", lengths}}})}};
  std::ofstream(fs::path(dir) / "features.json") << features.dump(2);
  std::ofstream(fs::path(dir) / "dataset_info.json") << info.dump(2);
}

}  // namespace gdlam::data
