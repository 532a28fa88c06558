// Checks for the MPI training tests (tests/train_tests.sh):
//   train_check metrics RUN_DIR STEPS     metrics.jsonl has STEPS parseable lines; the loss fell
//   train_check events RUN_DIR STEPS      the TensorBoard file's records, CRCs and Event protos
//   train_check compare CKPT_A CKPT_B TOL model and optimizer tensors equal within TOL (0: bitwise)
//   train_check verify RUN_DIR            every committed checkpoint verifies
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "checkpoints/checkpoint.h"   // ReadTensors, VerifyCheckpoint, ListCheckpoints
#include "common/tfrecord.h"          // TfRecordReader
#include "proto/event.pb.h"           // tb::Event

namespace fs = std::filesystem;
using namespace gdlam;

static int Fail(const std::string& why) {
  std::fprintf(stderr, "train_check: FAIL: %s\n", why.c_str());
  return 1;
}

static int Metrics(const std::string& dir, int steps) {
  std::ifstream in(fs::path(dir) / "metrics.jsonl");
  std::string line;
  std::vector<double> loss;
  while (std::getline(in, line)) {
    auto j = nlohmann::json::parse(line, nullptr, false);
    if (j.is_discarded()) return Fail("unparseable metrics line: " + line);
    loss.push_back(j.at("loss/total").get<double>());
  }
  if (int(loss.size()) != steps) return Fail(fmt::format("{} metrics lines, expected {}", loss.size(), steps));
  double first = 0, last = 0;
  for (int i = 0; i < 5; ++i) first += loss[size_t(i)] / 5, last += loss[loss.size() - 1 - size_t(i)] / 5;
  std::printf("metrics: %zu steps, mean loss of the first 5 %.4f, of the last 5 %.4f\n", loss.size(), first, last);
  return last < 0.9 * first ? 0 : Fail("the loss did not fall clearly");
}

static int Events(const std::string& dir, int steps) {
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.path().filename().string().rfind("events.out.tfevents.", 0) != 0) continue;
    TfRecordReader reader(e.path().string());
    int records = 0, scalars = 0;
    std::string data;
    for (TfRecordReader::Status st; (st = reader.Next(&data)) != TfRecordReader::Status::kEnd;) {
      if (st != TfRecordReader::Status::kOk) return Fail(TfRecordStatusText(st));
      tb::Event ev;
      if (!ev.ParseFromString(data)) return Fail("record is not an Event");
      if (records == 0 && ev.file_version() != "brain.Event:2") return Fail("first record lacks file_version");
      for (const auto& v : ev.summary().value()) scalars += v.tag() == "loss/total";
      ++records;
    }
    std::printf("events: %d records, %d loss/total scalars in %s\n", records, scalars, e.path().filename().c_str());
    return scalars == steps ? 0 : Fail(fmt::format("{} loss scalars, expected {}", scalars, steps));
  }
  return Fail("no events.out.tfevents.* file");
}

static int Compare(const std::string& a, const std::string& b, double tol) {
  double worst = 0;
  std::string where;
  for (const char* file : {"model.h5", "optimizer.h5"}) {
    std::map<std::string, int64_t> sa = {{"adamw_step", 0}}, sb = {{"adamw_step", 0}};
    const auto ta = checkpoints::ReadTensors(a + "/" + file, std::string(file) == "optimizer.h5" ? &sa : nullptr);
    const auto tb = checkpoints::ReadTensors(b + "/" + file, std::string(file) == "optimizer.h5" ? &sb : nullptr);
    if (ta.size() != tb.size() || sa != sb) return Fail(std::string(file) + ": different tensors or step counts");
    for (const auto& [name, t] : ta) {
      const auto& u = tb.at(name);
      if (tol == 0 && !torch::equal(t, u)) return Fail(fmt::format("{} {} differs (bitwise)", file, name));
      const double d = (t - u).abs().max().item<double>();
      if (d > worst) worst = d, where = name;
    }
  }
  std::printf("compare: largest difference %.3g (%s)\n", worst, where.c_str());
  return worst <= tol ? 0 : Fail(fmt::format("largest difference {} above {}", worst, tol));
}

static int Verify(const std::string& run) {
  const auto list = checkpoints::ListCheckpoints(run);
  for (const auto& c : list) {
    pb::Manifest m;
    std::string why;
    if (!checkpoints::VerifyCheckpoint(c.dir, &m, &why)) return Fail(why);
  }
  std::printf("verify: %zu checkpoint(s) complete and intact\n", list.size());
  return list.empty() ? Fail("no checkpoint") : 0;
}

int main(int argc, char** argv) {
  if (argc < 3) return Fail("usage: train_check metrics|events|compare|verify ...");
  const std::string what = argv[1];
  try {
    if (what == "metrics" && argc == 4) return Metrics(argv[2], std::atoi(argv[3]));
    if (what == "events" && argc == 4) return Events(argv[2], std::atoi(argv[3]));
    if (what == "compare" && argc == 5) return Compare(argv[2], argv[3], std::atof(argv[4]));
    if (what == "verify" && argc == 3) return Verify(argv[2]);
  } catch (const std::exception& e) {
    return Fail(e.what());
  }
  return Fail("bad arguments");
}
