// Ingest throughput per format (issue 12), as ratios measured side by side in one run: frames/s
// of `gdlam ingest --format F` into the episode store against reading and decoding the same
// frames alone (robomimic: HDF5 reads; rlds: cv::imdecode of the records' JPEGs; lerobot and
// video: cv::VideoCapture). The rest of ingest's time is letterboxing (OpenCV's thread pool) and
// the writer thread's deflate (on up to 4 threads) and HDF5 writes, which run beside the reading.
// Sources are synthetic-world episodes written in each published layout at a typical size:
// robomimic 128x128 (LIBERO), RLDS 256x256 JPEG (Bridge V2), LeRobot 480x640 mp4 (ALOHA).
// Usage: bench_ingest [--episodes 8] [--frames 50] [--image-size 224] [--json]
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <hdf5.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <functional>
#include <string>

#include "common/error.h"            // UserError
#include "common/tfrecord.h"         // TfRecordReader
#include "config/config.h"           // config::LoadFromString
#include "data/ingest_lerobot.h"     // IngestLerobot, WriteLerobot
#include "data/ingest_rlds.h"        // IngestRlds, WriteRlds
#include "data/ingest_robomimic.h"   // IngestRobomimic, WriteRobomimic
#include "data/synth_world.h"        // GenerateSynthEpisode
#include "data/video_ingest.h"       // Ingest
#include "proto/tf_example.pb.h"     // tfex::Example

using namespace gdlam;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

static double Since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// A synthetic episode at h x w (the world renders squares; wider frames are its frame resized).
static std::vector<cv::Mat> BgrFrames(int episode, int frames, int h, int w) {
  pb::SynthConfig sc;
  sc.set_episode_length(frames);
  const auto ep = data::GenerateSynthEpisode(sc, std::max(h, w), data::SynthSplit::kId, episode);
  std::vector<cv::Mat> out;
  const int s = std::max(h, w);
  for (int t = 0; t < frames; ++t) {
    cv::Mat rgb(s, s, CV_8UC3, const_cast<uint8_t*>(ep.frames.data()) + size_t(t) * size_t(s) * size_t(s) * 3), bgr;
    cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
    if (h != s || w != s) cv::resize(bgr, bgr, cv::Size(w, h), 0, 0, cv::INTER_AREA);
    out.push_back(bgr.clone());
  }
  return out;
}

int main(int argc, char** argv) {
  int episodes = 8, frames = 50, size = 224;
  bool as_json = false;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--json")) as_json = true;
    else if (i + 1 < argc && !std::strcmp(argv[i], "--episodes")) episodes = std::atoi(argv[++i]);
    else if (i + 1 < argc && !std::strcmp(argv[i], "--frames")) frames = std::atoi(argv[++i]);
    else if (i + 1 < argc && !std::strcmp(argv[i], "--image-size")) size = std::atoi(argv[++i]);
  }
  try {
    const fs::path root = fs::temp_directory_path() / "gdlam_bench_ingest";
    fs::remove_all(root);
    fs::create_directories(root);
    const pb::Config cfg = config::LoadFromString(fmt::format("data {{ image_size: {} stride: 1 }}", size), "bench.pbtxt");
    const double total = double(episodes) * frames;
    struct Row {
      std::string format, source;
      double ingest_fps, decode_fps, letterbox_share, write_share;
    };
    std::vector<Row> rows;
    auto measure = [&](const std::string& format, const std::string& source,
                       const std::function<data::IngestReport()>& ingest, const std::function<int64_t()>& decode) {
      auto t0 = Clock::now();
      const data::IngestReport r = ingest();
      const int64_t n = r.frames;
      const double ingest_s = Since(t0);
      t0 = Clock::now();
      const int64_t m = decode();
      const double decode_s = Since(t0);
      GDLAM_CHECK(n == int64_t(total) && m == int64_t(total), "{}: ingested {} and decoded {} of {} frames", format, n, m,
                  total);
      rows.push_back({format, source, n / ingest_s, m / decode_s, r.letterbox_s / ingest_s, r.write_s / ingest_s});
    };

    // robomimic / LIBERO: 128x128 uint8 frames in HDF5.
    {
      std::vector<data::RobomimicDemo> demos;
      for (int e = 0; e < episodes; ++e) {
        data::RobomimicDemo d;
        d.name = "demo_" + std::to_string(e);
        d.num_frames = frames;
        d.height = d.width = 128;
        d.action_dim = 7;
        d.actions.assign(size_t(frames) * 7, 0.1);
        auto& v = d.cameras["agentview_image"];
        for (const auto& f : BgrFrames(e, frames, 128, 128)) {
          cv::Mat rgb;
          cv::cvtColor(f, rgb, cv::COLOR_BGR2RGB);
          v.insert(v.end(), rgb.data, rgb.data + rgb.total() * 3);
        }
        demos.push_back(std::move(d));
      }
      const std::string file = (root / "libero.hdf5").string();
      data::WriteRobomimic(file, demos, "{}", {});
      measure("robomimic", "128x128 HDF5 (deflate 4)",
              [&] { return data::IngestRobomimic({file}, (root / "o1").string(), cfg, {}, {}); },
              [&] {
                int64_t n = 0;
                hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
                std::vector<uint8_t> buf(size_t(frames) * 128 * 128 * 3);
                for (int e = 0; e < episodes; ++e) {
                  hid_t d = H5Dopen2(f, fmt::format("data/demo_{}/obs/agentview_image", e).c_str(), H5P_DEFAULT);
                  H5Dread(d, H5T_NATIVE_UINT8, H5S_ALL, H5S_ALL, H5P_DEFAULT, buf.data());
                  H5Dclose(d);
                  n += frames;
                }
                H5Fclose(f);
                return n;
              });
    }
    // RLDS: 256x256 JPEG per step in TFRecord shards.
    {
      std::vector<data::RldsEpisode> eps;
      for (int e = 0; e < episodes; ++e) {
        data::RldsEpisode ep;
        ep.action_dim = 7;
        ep.actions.assign(size_t(frames) * 7, 0.1f);
        for (const auto& f : BgrFrames(e, frames, 256, 256)) {
          std::vector<uint8_t> jpg;
          cv::imencode(".jpg", f, jpg, {cv::IMWRITE_JPEG_QUALITY, 95});
          ep.images.emplace_back(jpg.begin(), jpg.end());
        }
        eps.push_back(std::move(ep));
      }
      const std::string dir = (root / "bridge").string();
      data::WriteRlds(dir, "bridge", eps, 2, "image_0", "jpeg", 256, 256);
      measure("rlds", "256x256 JPEG, 2 shards",
              [&] { return data::IngestRlds({dir}, (root / "o2").string(), cfg, {}, {}); },
              [&] {
                int64_t n = 0;
                for (int s = 0; s < 2; ++s) {
                  TfRecordReader r(fmt::format("{}/bridge-train.tfrecord-{:05d}-of-00002", dir, s));
                  std::string rec;
                  while (r.Next(&rec) == TfRecordReader::Status::kOk) {
                    tfex::Example ex;
                    ex.ParseFromString(rec);
                    for (const auto& b : ex.features().feature().at("steps/observation/image_0").bytes_list().value()) {
                      n += !cv::imdecode(cv::Mat(1, int(b.size()), CV_8UC1, const_cast<char*>(b.data())), cv::IMREAD_COLOR).empty();
                    }
                  }
                }
                return n;
              });
    }
    // LeRobot v2: 480x640 mp4 per episode; and plain video ingest of the same files.
    {
      std::vector<data::LerobotEpisode> eps;
      for (int e = 0; e < episodes; ++e) {
        data::LerobotEpisode ep;
        ep.action_dim = 14;
        ep.actions.assign(size_t(frames) * 14, 0.1f);
        for (const auto& f : BgrFrames(e, frames, 480, 640)) ep.frames.emplace_back(f.data, f.data + f.total() * 3);
        eps.push_back(std::move(ep));
      }
      const std::string dir = (root / "aloha").string();
      data::WriteLerobot(dir, eps, "observation.images.top", 480, 640, 50);
      std::vector<std::string> videos;
      for (int e = 0; e < episodes; ++e)
        videos.push_back(fmt::format("{}/videos/chunk-000/observation.images.top/episode_{:06d}.mp4", dir, e));
      auto decode = [&] {
        int64_t n = 0;
        for (const auto& v : videos) {
          cv::VideoCapture cap(v, cv::CAP_FFMPEG);
          cv::Mat f;
          while (cap.read(f)) ++n;
        }
        return n;
      };
      measure("lerobot", "480x640 mp4v", [&] { return data::IngestLerobot({dir}, (root / "o3").string(), cfg, {}, {}); },
              decode);
      measure("video", "the same mp4 files", [&] { return data::Ingest(videos, (root / "o4").string(), cfg, {}); },
              decode);
    }
    if (as_json) {
      std::printf("{");
      for (size_t i = 0; i < rows.size(); ++i)
        std::printf("%s\"%s\": {\"ingest_fps\": %.1f, \"decode_fps\": %.1f, \"ingest_vs_decode\": %.3f, "
                    "\"letterbox_share\": %.3f, \"write_share\": %.3f}", i ? ", " : "", rows[i].format.c_str(),
                    rows[i].ingest_fps, rows[i].decode_fps, rows[i].ingest_fps / rows[i].decode_fps, rows[i].letterbox_share,
                    rows[i].write_share);
      std::printf("}\n");
    } else {
      std::printf("ingest into %dx%d, %d episodes x %d frames per format, threads as gdlam ingest uses them\n", size, size,
                  episodes, frames);
      std::printf("%-10s %-26s %12s %14s %8s %11s %8s\n", "format", "source", "ingest f/s", "decode f/s", "ratio",
                  "letterbox", "write");
      for (const auto& r : rows)
        std::printf("%-10s %-26s %12.0f %14.0f %8.2f %10.0f%% %7.0f%%\n", r.format.c_str(), r.source.c_str(), r.ingest_fps,
                    r.decode_fps, r.ingest_fps / r.decode_fps, 100 * r.letterbox_share, 100 * r.write_share);
      std::printf("(letterbox: share of the ingest time; write: time of the writer thread, which runs beside the\n"
                  " reading, as a share of the ingest time)\n");
    }
    fs::remove_all(root);
  } catch (const UserError& e) {
    std::fprintf(stderr, "bench_ingest: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
