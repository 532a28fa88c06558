#include "config/config.h"

#include <google/protobuf/descriptor.h>   // Descriptor, FieldDescriptor
#include <google/protobuf/io/tokenizer.h> // io::ErrorCollector
#include <google/protobuf/stubs/strutil.h> // CEscape
#include <google/protobuf/text_format.h>  // TextFormat::Parser, ParseInfoTree

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include <nlohmann/json.hpp>  // the tokenizer's config.json
#include <spdlog/spdlog.h>

#include "common/error.h"     // GDLAM_CHECK, UserError
#include "proto/options.pb.h" // pb::min, pb::max, pb::gt, pb::nonempty

namespace gdlam::config {

namespace gp = google::protobuf;

namespace {

// Where each field path ("model.num_groups") was last set: "configs/smoke.pbtxt:12" or "--set ...".
using Origins = std::map<std::string, std::string>;

class FirstError : public gp::io::ErrorCollector {
 public:
  void AddError(int line, gp::io::ColumnNumber column, const std::string& message) override {
    if (message_.empty()) message_ = fmt::format("{}:{}: {}", line + 1, column + 1, message);
  }
  void AddWarning(int, gp::io::ColumnNumber, const std::string&) override {}
  const std::string& message() const { return message_; }

 private:
  std::string message_;
};

std::string Join(const std::string& prefix, const std::string& name) {
  return prefix.empty() ? name : prefix + "." + name;
}

// Records the line of every field present in the parsed text.
void CollectOrigins(const gp::Message& msg, const gp::TextFormat::ParseInfoTree* tree, const std::string& file,
                    const std::string& prefix, Origins* origins) {
  const gp::Descriptor* d = msg.GetDescriptor();
  const gp::Reflection* r = msg.GetReflection();
  for (int i = 0; i < d->field_count(); ++i) {
    const gp::FieldDescriptor* f = d->field(i);
    if (f->is_repeated() && f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE) {
      for (int k = 0; k < r->FieldSize(msg, f); ++k) {
        const std::string path = fmt::format("{}[{}]", Join(prefix, f->name()), k);
        const auto loc = tree->GetLocation(f, k);
        if (loc.line >= 0) (*origins)[path] = fmt::format("{}:{}", file, loc.line + 1);
        CollectOrigins(r->GetRepeatedMessage(msg, f, k), tree->GetTreeForNested(f, k), file, path, origins);
      }
      continue;
    }
    if (f->is_repeated() || !r->HasField(msg, f)) continue;
    const auto loc = tree->GetLocation(f, -1);
    const std::string path = Join(prefix, f->name());
    if (loc.line >= 0) (*origins)[path] = fmt::format("{}:{}", file, loc.line + 1);
    if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE)
      CollectOrigins(r->GetMessage(msg, f), tree->GetTreeForNested(f, -1), file, path, origins);
  }
}

void ParseInto(const std::string& text, const std::string& name, int depth, pb::Config* cfg, Origins* origins);

void LoadFileInto(const std::string& path, int depth, pb::Config* cfg, Origins* origins) {
  GDLAM_CHECK(depth < 16, "{}: `base:` chain is deeper than 16 files (a cycle?)", path);
  std::error_code ec;
  GDLAM_CHECK(std::filesystem::is_regular_file(path, ec), "{}: cannot open config file (missing, or not a file)", path);
  std::ifstream in(path);
  GDLAM_CHECK(in.good(), "{}: cannot open config file", path);
  std::stringstream ss;
  ss << in.rdbuf();
  GDLAM_CHECK(!in.bad(), "{}: read error", path);
  ParseInto(ss.str(), path, depth, cfg, origins);
}

void ParseInto(const std::string& text, const std::string& name, int depth, pb::Config* cfg, Origins* origins) {
  pb::Config layer;
  gp::TextFormat::Parser parser;
  FirstError errors;
  gp::TextFormat::ParseInfoTree tree;
  parser.RecordErrorsTo(&errors);
  parser.WriteLocationsTo(&tree);
  if (!parser.ParseFromString(text, &layer)) throw UserError(fmt::format("{}:{}", name, errors.message()));
  if (layer.has_base()) {
    // A base path is relative to the file that names it.
    auto base = (std::filesystem::path(name).parent_path() / layer.base()).lexically_normal().string();
    std::error_code ec;
    GDLAM_CHECK(std::filesystem::is_regular_file(base, ec), "{}:{}: base \"{}\": no such config file ({})", name,
                tree.GetLocation(layer.GetDescriptor()->FindFieldByName("base"), -1).line + 1, layer.base(), base);
    LoadFileInto(base, depth + 1, cfg, origins);
  }
  CollectOrigins(layer, &tree, name, "", origins);
  cfg->MergeFrom(layer);
  cfg->clear_base();
}

void ApplyOverride(const std::string& assignment, pb::Config* cfg, Origins* origins) {
  const std::string where = "--set " + assignment;
  const auto eq = assignment.find('=');
  GDLAM_CHECK(eq != std::string::npos && eq > 0, "{}: expected FIELD=VALUE, e.g. model.num_groups=8", where);
  const std::string path = assignment.substr(0, eq);
  const std::string value = assignment.substr(eq + 1);
  gp::Message* msg = cfg;
  std::string done;
  size_t start = 0;
  while (true) {
    const size_t dot = path.find('.', start);
    const std::string part = path.substr(start, dot == std::string::npos ? std::string::npos : dot - start);
    const gp::FieldDescriptor* f = msg->GetDescriptor()->FindFieldByName(part);
    GDLAM_CHECK(f != nullptr, "{}: {} has no field '{}'", where,
                done.empty() ? std::string("the config") : "'" + done + "'", part);
    done = Join(done, part);
    GDLAM_CHECK(!f->is_repeated(), "{}: '{}' is a list and cannot be set from the command line", where, done);
    if (dot == std::string::npos) {
      GDLAM_CHECK(f->cpp_type() != gp::FieldDescriptor::CPPTYPE_MESSAGE, "{}: '{}' is a section; set one of its fields",
                  where, done);
      // Strings may be given bare on the command line: --set data.path=/tmp/x.
      std::string text = value;
      if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_STRING && (value.empty() || value.front() != '"'))
        text = "\"" + gp::CEscape(value) + "\"";
      gp::TextFormat::Parser parser;
      FirstError errors;
      parser.RecordErrorsTo(&errors);
      GDLAM_CHECK(parser.ParseFieldValueFromString(text, f, msg) && errors.message().empty(),
                  "{}: '{}' expects a {} value, got '{}'", where, done, f->type_name(), value);
      (*origins)[done] = where;
      return;
    }
    GDLAM_CHECK(f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE, "{}: '{}' is a {} field, not a section", where,
                done, f->type_name());
    msg = msg->GetReflection()->MutableMessage(msg, f);
    start = dot + 1;
  }
}

double NumericValue(const gp::Message& msg, const gp::FieldDescriptor* f) {
  const gp::Reflection* r = msg.GetReflection();
  switch (f->cpp_type()) {
    case gp::FieldDescriptor::CPPTYPE_INT32: return r->GetInt32(msg, f);
    case gp::FieldDescriptor::CPPTYPE_INT64: return static_cast<double>(r->GetInt64(msg, f));
    case gp::FieldDescriptor::CPPTYPE_UINT32: return r->GetUInt32(msg, f);
    case gp::FieldDescriptor::CPPTYPE_UINT64: return static_cast<double>(r->GetUInt64(msg, f));
    case gp::FieldDescriptor::CPPTYPE_FLOAT: return r->GetFloat(msg, f);
    case gp::FieldDescriptor::CPPTYPE_DOUBLE: return r->GetDouble(msg, f);
    default: return 0;
  }
}

std::string Origin(const Origins& origins, const std::string& path) {
  auto it = origins.find(path);
  return it == origins.end() ? std::string("(default)") : it->second;
}

// Checks the (min)/(max)/(gt)/(nonempty) options of every field, set or defaulted.
void ValidateRanges(const gp::Message& msg, const std::string& prefix, const Origins& origins) {
  const gp::Descriptor* d = msg.GetDescriptor();
  const gp::Reflection* r = msg.GetReflection();
  for (int i = 0; i < d->field_count(); ++i) {
    const gp::FieldDescriptor* f = d->field(i);
    const std::string path = Join(prefix, f->name());
    if (f->is_repeated()) {
      if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE)
        for (int k = 0; k < r->FieldSize(msg, f); ++k)
          ValidateRanges(r->GetRepeatedMessage(msg, f, k), fmt::format("{}[{}]", path, k), origins);
      continue;
    }
    if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE) {
      ValidateRanges(r->GetMessage(msg, f), path, origins);
      continue;
    }
    const gp::FieldOptions& o = f->options();
    if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_STRING) {
      GDLAM_CHECK(!o.GetExtension(pb::nonempty) || !r->GetString(msg, f).empty(), "{}: {} must not be empty",
                  Origin(origins, path), path);
      continue;
    }
    const double v = NumericValue(msg, f);
    GDLAM_CHECK(std::isfinite(v), "{}: {} = {}, expected a finite number", Origin(origins, path), path, v);
    const std::string shown = fmt::format("{} = {}", path, v);
    if (o.HasExtension(pb::min))
      GDLAM_CHECK(v >= o.GetExtension(pb::min), "{}: {}, expected >= {}", Origin(origins, path), shown, o.GetExtension(pb::min));
    if (o.HasExtension(pb::max))
      GDLAM_CHECK(v <= o.GetExtension(pb::max), "{}: {}, expected <= {}", Origin(origins, path), shown, o.GetExtension(pb::max));
    if (o.HasExtension(pb::gt))
      GDLAM_CHECK(v > o.GetExtension(pb::gt), "{}: {}, expected > {}", Origin(origins, path), shown, o.GetExtension(pb::gt));
  }
}

void CheckDivides(const Origins& origins, const std::string& width_path, int64_t width, const std::string& heads_path,
                  int64_t heads) {
  GDLAM_CHECK(width % heads == 0, "{}: {} = {} is not divisible by {} = {}", Origin(origins, heads_path), width_path,
              width, heads_path, heads);
}

// Relations between fields that a per-field range cannot express.
void ValidateRelations(const pb::Config& c, const Origins& o) {
  const auto& m = c.model();
  GDLAM_CHECK(m.static_group() < m.num_groups(), "{}: model.static_group = {}, expected -1 or below model.num_groups = {}",
              Origin(o, "model.static_group"), m.static_group(), m.num_groups());
  GDLAM_CHECK(m.grouped_encoder().logvar_min() < m.grouped_encoder().logvar_max(),
              "{}: model.grouped_encoder.logvar_min = {} must be below logvar_max = {}",
              Origin(o, "model.grouped_encoder.logvar_min"), m.grouped_encoder().logvar_min(),
              m.grouped_encoder().logvar_max());
  GDLAM_CHECK(c.data().image_size() % m.tokenizer().patch_size() == 0,
              "{}: data.image_size = {} is not a multiple of model.tokenizer.patch_size = {} (from {})",
              Origin(o, "data.image_size"), c.data().image_size(), m.tokenizer().patch_size(),
              Origin(o, "model.tokenizer.patch_size"));
  CheckDivides(o, "model.tokenizer.hidden_size", m.tokenizer().hidden_size(), "model.tokenizer.num_heads",
               m.tokenizer().num_heads());
  CheckDivides(o, "model.tokenizer.hidden_size", m.tokenizer().hidden_size(), "model.delta_encoder.num_heads",
               m.delta_encoder().num_heads());
  CheckDivides(o, "model.grouped_encoder.width", m.grouped_encoder().width(), "model.grouped_encoder.num_heads",
               m.grouped_encoder().num_heads());
  CheckDivides(o, "model.predictor.width", m.predictor().width(), "model.predictor.num_heads", m.predictor().num_heads());
  CheckDivides(o, "model.univla.width", m.univla().width(), "model.univla.num_heads", m.univla().num_heads());
  CheckDivides(o, "model.dreamdojo.width", m.dreamdojo().width(), "model.dreamdojo.num_heads", m.dreamdojo().num_heads());
  CheckDivides(o, "model.moto.width", m.moto().width(), "model.moto.num_heads", m.moto().num_heads());
  CheckDivides(o, "model.moto.decoder_width", m.moto().decoder_width(), "model.moto.num_heads", m.moto().num_heads());
  if (m.family() == pb::ModelConfig::MOTO)
    GDLAM_CHECK(c.data().image_size() % m.moto().patch_size() == 0,
                "{}: model.moto.patch_size = {} does not divide data.image_size = {}", Origin(o, "model.moto.patch_size"),
                m.moto().patch_size(), c.data().image_size());
  CheckDivides(o, "model.lapa.width", m.lapa().width(), "model.lapa.num_heads", m.lapa().num_heads());
  if (m.family() == pb::ModelConfig::LAPA) {
    GDLAM_CHECK(c.data().image_size() % m.lapa().patch_size() == 0,
                "{}: model.lapa.patch_size = {} does not divide data.image_size = {}", Origin(o, "model.lapa.patch_size"),
                m.lapa().patch_size(), c.data().image_size());
    GDLAM_CHECK(c.data().image_size() / m.lapa().patch_size() >= 5,
                "{}: model.lapa.patch_size = {} leaves a {} x {} patch grid; pooling it to code tokens needs 5 x 5",
                Origin(o, "model.lapa.patch_size"), m.lapa().patch_size(), c.data().image_size() / m.lapa().patch_size(),
                c.data().image_size() / m.lapa().patch_size());
    GDLAM_CHECK(c.data().feature_cache().empty(), "{}: model.family = LAPA reads pixels; the feature cache serves "
                "the families that read the tokenizer's features", Origin(o, "data.feature_cache"));
  }
  if (m.family() == pb::ModelConfig::DREAMDOJO) {
    GDLAM_CHECK(c.data().image_size() % m.dreamdojo().patch_size() == 0,
                "{}: model.dreamdojo.patch_size = {} does not divide data.image_size = {}",
                Origin(o, "model.dreamdojo.patch_size"), m.dreamdojo().patch_size(), c.data().image_size());
    GDLAM_CHECK(c.data().feature_cache().empty(), "{}: model.family = DREAMDOJO reads pixels; the feature cache serves "
                "the families that read the tokenizer's features", Origin(o, "data.feature_cache"));
  }
  GDLAM_CHECK(m.family() == pb::ModelConfig::GDLAM || c.train().oracle_code() == pb::TrainConfig::OFF,
              "{}: train.oracle_code replaces GDLAM's code; model.family = {} has none to replace",
              Origin(o, "train.oracle_code"), pb::ModelConfig::Family_Name(m.family()));
  GDLAM_CHECK(c.train().grad_reduce() == pb::TrainConfig::FP32 ||
                  (c.train().nccl() && !c.train().optimizer_sharding() && c.train().device() != pb::TrainConfig::CPU),
              "{}: train.grad_reduce = BF16 is the NCCL all-reduce of CUDA workers with the replicated optimizer "
              "(here: device {}, nccl {}, optimizer_sharding {}); the MPI path and the sharded optimizer reduce in float32",
              Origin(o, "train.grad_reduce"), pb::TrainConfig::Device_Name(c.train().device()), c.train().nccl(),
              c.train().optimizer_sharding());
  GDLAM_CHECK(!(c.train().tf32() && c.train().deterministic()),
              "{}: train.tf32 = true with train.deterministic = true: deterministic runs keep TF32 off; drop one",
              Origin(o, "train.tf32"));
  const auto& l = c.loss();
  for (const auto* name : {"beta_kl", "lambda_mx", "lambda_gs", "lambda_ge", "lambda_orth"}) {
    const auto* f = l.GetDescriptor()->FindFieldByName(name);
    const auto& a = static_cast<const pb::Anneal&>(l.GetReflection()->GetMessage(l, f));
    GDLAM_CHECK(a.end_step() == 0 || a.end_step() >= a.begin_step(), "{}: loss.{}.end_step = {} is before begin_step = {}",
                Origin(o, fmt::format("loss.{}.end_step", name)), name, a.end_step(), a.begin_step());
  }
  const auto& d = c.data();
  if (d.sources_size() > 0) {
    GDLAM_CHECK(d.feature_cache().empty(), "{}: data.feature_cache serves one dataset; a mixture (data.sources) runs the "
                "tokenizer", Origin(o, "data.feature_cache"));
  }
  for (int k = 0; k < d.sources_size(); ++k) {
    const auto& s = d.sources(k);
    const std::string at = fmt::format("data.sources[{}]", k);
    GDLAM_CHECK(s.stride() == 0 || s.stride_seconds() == 0, "{}: {} sets both stride and stride_seconds; give one",
                Origin(o, at), at);
    GDLAM_CHECK(s.action_mean_size() == s.action_std_size(), "{}: {} has {} action_mean and {} action_std values; give "
                "both with one value per action dimension, or neither", Origin(o, at), at, s.action_mean_size(),
                s.action_std_size());
    for (int a = 0; a < s.action_std_size(); ++a)
      GDLAM_CHECK(std::isfinite(s.action_mean(a)) && std::isfinite(s.action_std(a)) && s.action_std(a) > 0,
                  "{}: {}.action_std[{}] = {} (mean {}); expected finite values and a positive std", Origin(o, at), at, a,
                  s.action_std(a), s.action_mean(a));
  }
}

pb::Config Finish(pb::Config cfg, const Origins& origins_in, const std::vector<std::string>& overrides,
                  const std::string& weights) {
  Origins origins = origins_in;
  for (const auto& s : overrides) ApplyOverride(s, &cfg, &origins);
  // The weights' own description comes before any check that involves the tokenizer (issue 9:
  // a patch-14 checkpoint at 70 px was refused against the config's patch 8).
  std::vector<std::pair<std::string, std::string>> changed;
  ApplyTokenizerJson(weights.empty() ? cfg.model().tokenizer().weights() : weights,
                     cfg.mutable_model()->mutable_tokenizer(), &changed);
  for (const auto& [field, where] : changed) origins["model.tokenizer." + field] = where;
  ValidateRanges(cfg, "", origins);
  ValidateRelations(cfg, origins);
  return cfg;
}

}  // namespace

pb::Config Load(const std::string& path, const std::vector<std::string>& overrides, const std::string& weights) {
  pb::Config cfg;
  Origins origins;
  LoadFileInto(path, 0, &cfg, &origins);
  return Finish(std::move(cfg), origins, overrides, weights);
}

pb::Config LoadFromString(const std::string& text, const std::string& name, const std::vector<std::string>& overrides,
                          const std::string& weights) {
  pb::Config cfg;
  Origins origins;
  ParseInto(text, name, 0, &cfg, &origins);
  return Finish(std::move(cfg), origins, overrides, weights);
}

std::string ApplyTokenizerJson(const std::string& weights, pb::TokenizerConfig* tok,
                               std::vector<std::pair<std::string, std::string>>* changed) {
  namespace fs = std::filesystem;
  if (weights.empty() || tok->kind() != pb::TokenizerConfig::DINOV2) return "";
  const std::string path = (fs::path(weights).parent_path() / "config.json").string();
  std::error_code ec;
  if (!fs::exists(path, ec)) return "";
  nlohmann::json j;
  try {
    std::ifstream in(path);
    j = nlohmann::json::parse(in);
  } catch (const std::exception& e) {
    throw UserError(fmt::format("{}: not valid JSON ({})", path, e.what()));
  }
  GDLAM_CHECK(j.is_object(), "{}: not a JSON object", path);
  // Hugging Face's Dinov2WithRegistersConfig names -> model.tokenizer fields.
  const std::pair<const char*, const char*> names[] = {
      {"hidden_size", "hidden_size"}, {"num_hidden_layers", "num_layers"}, {"num_attention_heads", "num_heads"},
      {"patch_size", "patch_size"}, {"num_register_tokens", "num_register_tokens"}, {"mlp_ratio", "mlp_ratio"},
      {"use_swiglu_ffn", "use_swiglu"}, {"layer_norm_eps", "layer_norm_eps"}};
  const gp::Reflection* r = tok->GetReflection();
  auto set = [&](const char* key, const gp::FieldDescriptor* f, const nlohmann::json& v) {
    std::string before, after;
    gp::TextFormat::PrintFieldValueToString(*tok, f, -1, &before);
    try {
      switch (f->cpp_type()) {
        case gp::FieldDescriptor::CPPTYPE_INT32:
          GDLAM_CHECK(v.is_number_integer(), "{}: field '{}' is not an integer", path, key);
          r->SetInt32(tok, f, v.get<int32_t>());
          break;
        case gp::FieldDescriptor::CPPTYPE_DOUBLE:
          GDLAM_CHECK(v.is_number(), "{}: field '{}' is not a number", path, key);
          r->SetDouble(tok, f, v.get<double>());
          break;
        case gp::FieldDescriptor::CPPTYPE_BOOL:
          GDLAM_CHECK(v.is_boolean(), "{}: field '{}' is not true or false", path, key);
          r->SetBool(tok, f, v.get<bool>());
          break;
        default: GDLAM_ASSERT(false, "model.tokenizer.{}: unexpected type", f->name());
      }
    } catch (const nlohmann::json::exception&) {
      throw UserError(fmt::format("{}: field '{}' is out of range", path, key));
    }
    gp::TextFormat::PrintFieldValueToString(*tok, f, -1, &after);
    if (before != after)
      spdlog::warn("{}: {} = {} differs from model.tokenizer.{} = {}; using the weights' value", path, key, after,
                   f->name(), before);
    if (changed) changed->emplace_back(f->name(), fmt::format("{}: {}", path, key));
  };
  for (const auto& [key, field] : names) {
    if (!j.contains(key) || j[key].is_null()) continue;
    set(key, tok->GetDescriptor()->FindFieldByName(field), j[key]);
  }
  if (j.contains("image_size") && j["image_size"].is_number_integer()) {
    const int64_t side = j["image_size"].get<int64_t>();
    GDLAM_CHECK(tok->patch_size() > 0 && side > 0 && side % tok->patch_size() == 0,
                "{}: image_size {} is not a multiple of patch_size {}", path, side, tok->patch_size());
    set("image_size / patch_size", tok->GetDescriptor()->FindFieldByName("pretrained_grid"),
        nlohmann::json(side / tok->patch_size()));
  }
  if (j.contains("hidden_act") && j["hidden_act"].is_string())
    GDLAM_CHECK(j["hidden_act"].get<std::string>() == "gelu", "{}: hidden_act '{}' is not supported (gelu expected)",
                path, j["hidden_act"].get<std::string>());
  return path;
}

namespace {
// Sets every unset scalar to its default so the printed config shows what the run used.
void FillDefaults(gp::Message* msg) {
  const gp::Descriptor* d = msg->GetDescriptor();
  const gp::Reflection* r = msg->GetReflection();
  for (int i = 0; i < d->field_count(); ++i) {
    const gp::FieldDescriptor* f = d->field(i);
    if (f->is_repeated() && f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE) {
      for (int k = 0; k < r->FieldSize(*msg, f); ++k) FillDefaults(r->MutableRepeatedMessage(msg, f, k));
      continue;
    }
    if (f->is_repeated() || f->name() == "base") continue;
    if (f->cpp_type() == gp::FieldDescriptor::CPPTYPE_MESSAGE) {
      FillDefaults(r->MutableMessage(msg, f));
    } else if (!r->HasField(*msg, f)) {
      std::string text;
      gp::TextFormat::PrintFieldValueToString(*msg, f, -1, &text);
      gp::TextFormat::Parser parser;
      FirstError errors;
      parser.RecordErrorsTo(&errors);
      GDLAM_ASSERT(parser.ParseFieldValueFromString(text, f, msg), "default of {} does not parse", f->full_name());
    }
  }
}
}  // namespace

std::string ToText(const pb::Config& cfg) {
  pb::Config full = cfg;
  FillDefaults(&full);
  std::string out;
  gp::TextFormat::PrintToString(full, &out);
  return out;
}

}  // namespace gdlam::config
