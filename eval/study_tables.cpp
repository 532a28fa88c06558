#include "eval/study_tables.h"

#include <fmt/format.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <vector>

#include "common/atomic_file.h"  // WriteFileAtomic
#include "common/error.h"        // GDLAM_CHECK, UserError
#include "eval/pictures.h"       // WriteLinePlot, Series

namespace gdlam::eval {

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

// Every variant of configs/study/, in the order of the tables, with the paper's numbers where it
// has the same cell: DCI, Leakage, MI-KSG (Table "ablation", else Tables "group-count",
// "arch-abl", "sens"; NaN where the paper gives none).
struct Variant {
  const char* name;
  const char* what;
  double dci, leakage, ksg;
};
constexpr double kNone = std::numeric_limits<double>::quiet_NaN();
const std::vector<Variant>& Variants() {
  static const std::vector<Variant> v = {
      {"n4", "GDLAM, N = 4", 0.88, 0.05, 1.22},
      {"n1", "single code, N = 1, d = 32", 0.48, kNone, 0.94},
      {"n1-wide", "single code, N = 1, d = 128", kNone, kNone, kNone},
      {"n2", "N = 2", 0.69, kNone, 1.10},
      {"n8", "N = 8", 0.85, kNone, 1.22},
      {"shared-bottleneck", "shared bottleneck", 0.57, 0.22, 1.10},
      {"uniform-gate", "uniform gate", 0.71, kNone, 1.22},
      {"nonzero-gate-init", "non-zero gate init", 0.66, 0.16, 1.16},
      {"no-mx", "without L_mx", 0.61, 0.19, 1.14},
      {"no-gs", "without L_gs", 0.72, 0.13, 1.18},
      {"no-ge", "without L_ge", 0.70, 0.15, 1.17},
      {"no-orth", "without L_orth", 0.64, 0.17, 1.15},
      {"no-static", "no static group", 0.86, kNone, 1.23},
      {"no-antileak", "without anti-leak", 0.82, kNone, 1.06},
      {"weights-x0.5", "disentanglement weights x 0.5", 0.85, kNone, 1.23},
      {"weights-x2", "disentanglement weights x 2", 0.86, kNone, 1.19},
      // The baselines: other model families (configs/study/baselines/), the paper's rows of Tables 1 and 2.
      {"univla", "UniVLA (VQ 16 x 128, 4 tokens)", 0.51, 0.33, kNone},
      {"dreamdojo", "DreamDojo (continuous, 32-d)", 0.58, 0.26, kNone},
      {"moto", "Moto (VQ 128 x 32, 8 tokens)", 0.49, 0.35, kNone},
      {"lapa", "LAPA (NSVQ 8 x 32, 4 tokens)", 0.55, 0.29, kNone},
  };
  return v;
}

// `gdlam inverse-dynamics` (eval/inverse_dynamics.h): not a variant but a row of the
// information tables, read from <dir>/supervised-ceiling/seed<k>/report.json.
constexpr const char* kCeiling = "supervised-ceiling";
// The other model families (configs/study/baselines/), compared with n4 in every main table.
constexpr const char* kBaselines[] = {"univla", "dreamdojo", "moto", "lapa"};

struct Stat {
  double mean = kNone, std = kNone;
  int n = 0;
};

// A number of a report: a seed statistic's mean, or a plain number; NaN when absent (a dataset
// without actions skips the metrics that need them).
double Number(const json& r, const std::string& dotted) {
  const json* p = &r;
  size_t b = 0;
  while (b <= dotted.size()) {
    const size_t e = std::min(dotted.find('.', b), dotted.size());
    const std::string key = dotted.substr(b, e - b);
    if (!p->is_object() || !p->contains(key)) return kNone;
    p = &(*p)[key];
    b = e + 1;
  }
  if (p->is_object() && p->contains("mean")) p = &(*p)["mean"];
  return p->is_number() ? p->get<double>() : kNone;
}

json ReadReport(const fs::path& p) {
  std::ifstream f(p);
  json r = json::parse(f, nullptr, false);
  GDLAM_CHECK(!r.is_discarded() && r.is_object(), "{}: not a JSON report (damaged? rerun that run's eval)", p.string());
  return r;
}

// The seed<k> folders of one variant's folder, sorted.
std::vector<fs::path> SeedDirs(const fs::path& variant_dir) {
  std::vector<fs::path> seeds;
  for (const auto& e : fs::directory_iterator(variant_dir))
    if (e.is_directory() && e.path().filename().string().rfind("seed", 0) == 0) seeds.push_back(e.path());
  std::sort(seeds.begin(), seeds.end());
  return seeds;
}

class Reports {
 public:
  explicit Reports(const std::string& dir) {
    if (!fs::is_directory(dir)) return;
    std::vector<std::string> names = {kCeiling};
    for (const auto& v : Variants()) names.push_back(v.name);
    for (const auto& v : names) {
      const fs::path vd = fs::path(dir) / v;
      if (!fs::is_directory(vd)) continue;
      for (const auto& sd : SeedDirs(vd)) {
        if (!fs::exists(sd / "report.json")) continue;
        by_variant_[v].push_back(ReadReport(sd / "report.json"));
        ++count_;
      }
    }
  }
  Stat Get(const std::string& variant, const std::string& path) const {
    Stat s;
    auto it = by_variant_.find(variant);
    if (it == by_variant_.end()) return s;
    std::vector<double> x;
    for (const auto& r : it->second)
      if (double v = Number(r, path); std::isfinite(v)) x.push_back(v);
    s.n = int(x.size());
    if (x.empty()) return s;
    double m = 0;
    for (double v : x) m += v;
    s.mean = m / double(x.size());
    if (x.size() > 1) {
      double q = 0;
      for (double v : x) q += (v - s.mean) * (v - s.mean);
      s.std = std::sqrt(q / double(x.size() - 1));  // sample std over training seeds
    }
    return s;
  }
  int seeds(const std::string& variant) const {
    auto it = by_variant_.find(variant);
    return it == by_variant_.end() ? 0 : int(it->second.size());
  }
  int count() const { return count_; }

 private:
  std::map<std::string, std::vector<json>> by_variant_;
  int count_ = 0;
};

std::string Cell(const Stat& s) {
  if (s.n == 0 || !std::isfinite(s.mean)) return "-";
  const bool small = std::fabs(s.mean) < 0.01 && s.mean != 0;
  const std::string m = small ? fmt::format("{:.2e}", s.mean) : fmt::format("{:.3f}", s.mean);
  if (s.n < 2) return m;
  return m + " ± " + (small ? fmt::format("{:.1e}", s.std) : fmt::format("{:.3f}", s.std));
}
std::string Paper(double v) { return std::isfinite(v) ? fmt::format("{:g}", v) : "-"; }  // as printed: 0.86, 0.126

// "higher" (or lower) than the other by more than the larger seed std.
std::string Ordering(const Stat& a, const Stat& b, bool higher, const char* metric) {
  if (a.n == 0 || b.n == 0) return fmt::format("{}: not run yet", metric);
  const double margin = std::max(std::isfinite(a.std) ? a.std : 0.0, std::isfinite(b.std) ? b.std : 0.0);
  const double d = higher ? a.mean - b.mean : b.mean - a.mean;
  const char* verdict = d > margin ? "holds" : (d > 0 ? "same direction, within the seed std" : "does not hold");
  return fmt::format("{} {} ({} vs {})", metric, verdict, Cell(a), Cell(b));
}

void Table(std::string* md, const Reports& r, const std::string& title, const std::vector<std::string>& rows,
           const std::vector<std::pair<std::string, std::string>>& cols, const std::map<std::string, std::vector<double>>& paper) {
  *md += "### " + title + "\n\n| variant | seeds |";
  for (const auto& [name, path] : cols) *md += " " + name + " | paper |";
  *md += "\n|---|---|";
  for (size_t i = 0; i < cols.size(); ++i) *md += "---|---|";
  *md += "\n";
  for (const auto& v : rows) {
    *md += fmt::format("| {} | {} |", v, r.seeds(v));
    auto p = paper.find(v);
    for (size_t i = 0; i < cols.size(); ++i)
      *md += " " + Cell(r.Get(v, cols[i].second)) + " | " + (p != paper.end() && i < p->second.size() ? Paper(p->second[i]) : "-") + " |";
    *md += "\n";
  }
  *md += "\n";
}

// The picture of one run's learning: the reports of its kept checkpoints
// (<seed dir>/over_training/step-<N>/report.json, scripts/study.sh --over-training) as a table and
// over_training.png beside them. Returns the number of reports read.
int OverTraining(std::string* md, const fs::path& seed_dir, const std::string& label, const fs::path& md_dir) {
  const fs::path od = seed_dir / "over_training";
  if (!fs::is_directory(od)) return 0;
  std::vector<std::pair<double, json>> steps;
  for (const auto& e : fs::directory_iterator(od))
    if (e.is_directory() && fs::exists(e.path() / "report.json")) {
      json r = ReadReport(e.path() / "report.json");
      const double step = Number(r, "source.step");
      GDLAM_CHECK(std::isfinite(step), "{}: no source.step", (e.path() / "report.json").string());
      steps.emplace_back(step, std::move(r));
    }
  if (steps.empty()) return 0;
  std::sort(steps.begin(), steps.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  Series probe{"probe NMSE ID", {}, {}}, ksg{"KSG (bits)", {}, {}}, ratio{"Diag / Leakage", {}, {}};
  *md += fmt::format("### Over training: {}\n\n| step | probe NMSE ID | probe OOD | KSG (bits) | Diag | Leakage | Diag / Leakage | Cross-R^2 |\n"
                     "|---|---|---|---|---|---|---|---|\n", label);
  for (const auto& [step, r] : steps) {
    const double d = Number(r, "causal.noise.diag"), l = Number(r, "causal.noise.leakage");
    const double q = l > 0 ? d / l : kNone;
    auto c = [](double v) { return Cell(Stat{v, kNone, std::isfinite(v) ? 1 : 0}); };
    *md += fmt::format("| {} | {} | {} | {} | {} | {} | {} | {} |\n", int64_t(step), c(Number(r, "information.probe_nmse_id")),
                       c(Number(r, "information.probe_nmse_ood")), c(Number(r, "information.ksg")), c(d), c(l), c(q),
                       c(Number(r, "causal.cross_r2")));
    for (auto [series, v] : {std::pair{&probe, Number(r, "information.probe_nmse_id")},
                             std::pair{&ksg, Number(r, "information.ksg")}, std::pair{&ratio, q}})
      if (std::isfinite(v)) series->x.push_back(step), series->y.push_back(v);
  }
  const fs::path picture = seed_dir / "over_training.png";
  WriteLinePlot(picture.string(), "over training: " + label, "step", "value", {probe, ksg, ratio});
  *md += fmt::format("\n![over training: {}]({})\n\n", label, fs::relative(picture, md_dir).generic_string());
  return int(steps.size());
}

}  // namespace

int WriteStudyTables(const std::string& dir, const std::string& out) {
  const Reports r(dir);
  std::string md = fmt::format(
      "# The study: tables (written by `gdlam study-tables --dir {}`, from {} saved reports)\n\n"
      "Each cell: mean ± sample std over training seeds (one seed: the value). Paper: the paper's number for the "
      "same cell where it gives one. Regenerate with `scripts/study.sh --tables-only`.\n\n",
      dir, r.count());
  std::vector<std::string> main = {"n4", "n1", "n1-wide"};
  main.insert(main.end(), std::begin(kBaselines), std::end(kBaselines));
  // The paper's ordering against each baseline that has run: GDLAM above on `metric` (or below).
  const auto against_baselines = [&](const std::string& path, bool higher, const char* metric) {
    std::string s;
    for (const char* b : kBaselines)
      if (r.seeds(b) > 0) s += fmt::format("; against {}: {}", b, Ordering(r.Get("n4", path), r.Get(b, path), higher, metric));
    return s;
  };
  for (const char* target : {"net_action", "synthetic_factors"}) {
    const std::string t = std::string("disentanglement.") + target + ".";
    Table(&md, r, fmt::format("Table 1 analogue: disentanglement against {}", target == std::string("net_action") ? "the 7-D net action" : "the 15 ground-truth factors"),
          main, {{"Modularity", t + "modularity_group"}, {"MIG", t + "mig"}, {"DCI", t + "dci_d_group"},
                 {"DCI (units)", t + "dci_d_unit"}},
          {{"n4", {0.86, 0.68, 0.88, kNone}}, {"n1", {kNone, kNone, 0.48, kNone}}, {"univla", {0.47, 0.31, 0.51, kNone}},
           {"dreamdojo", {0.55, 0.35, 0.58, kNone}}, {"moto", {0.45, 0.28, 0.49, kNone}},
           {"lapa", {0.51, 0.33, 0.55, kNone}}});
    md += "Paper's ordering (N = 4 above N = 1): " +
          Ordering(r.Get("n4", t + "modularity_group"), r.Get("n1", t + "modularity_group"), true, "Modularity") + "; " +
          Ordering(r.Get("n4", t + "mig"), r.Get("n1", t + "mig"), true, "MIG") + "; " +
          Ordering(r.Get("n4", t + "dci_d_unit"), r.Get("n1", t + "dci_d_unit"), true, "DCI over code units") +
          " (the group-level D of a one-group code is 0 by construction, so N = 1 is compared on units)" +
          against_baselines(t + "modularity_group", true, "Modularity") + against_baselines(t + "mig", true, "MIG") +
          against_baselines(t + "dci_d_unit", true, "DCI over code units") + ".\n\n";
  }
  Table(&md, r, "Table 2 analogue: causal separation (noise interventions)", main,
        {{"Diag", "causal.noise.diag"}, {"Leakage", "causal.noise.leakage"}, {"Cross-R^2", "causal.cross_r2"}},
        {{"n4", {0.91, 0.05, 0.14}}, {"univla", {0.58, 0.33, 0.56}}, {"dreamdojo", {0.66, 0.26, 0.49}},
         {"moto", {0.56, 0.35, 0.58}}, {"lapa", {0.63, 0.29, 0.52}}});
  md += "Paper's ordering (Leakage of N = 4 below N = 1): " +
        Ordering(r.Get("n4", "causal.noise.leakage"), r.Get("n1", "causal.noise.leakage"), false, "Leakage") +
        against_baselines("causal.noise.leakage", false, "Leakage") + "; Diag / Leakage of n4: " +
        [&] {
          const Stat d = r.Get("n4", "causal.noise.diag"), l = r.Get("n4", "causal.noise.leakage");
          return d.n && l.n && l.mean > 0 ? fmt::format("{:.2f}", d.mean / l.mean) : std::string("-");
        }() + ".\n\n";
  Table(&md, r, "Table 2, from the round trip: the response against the unintervened code decoded and re-encoded the same way",
        main,
        {{"Diag (noise)", "causal.noise.from_round_trip.diag"}, {"Leakage (noise)", "causal.noise.from_round_trip.leakage"},
         {"Diag (resample)", "causal.resample.from_round_trip.diag"},
         {"Leakage (resample)", "causal.resample.from_round_trip.leakage"}, {"gate shape distance", "gate_maps.distance"}},
        {});
  md += "The literal M above includes the round-trip error, the same for every intervened group (DESIGN 8); this "
        "reading removes it. Gate shape distance: 0 = every group's gate has one shape, 1 = disjoint (not a paper "
        "metric).\n\n";
  std::vector<std::string> with_ceiling = main;
  with_ceiling.push_back(kCeiling);
  Table(&md, r, "Information: MI (bits) and linear probe NMSE against the 7-D net action", with_ceiling,
        {{"KSG", "information.ksg"}, {"KSG control", "information.control.ksg"}, {"MINE", "information.mine"},
         {"BA", "information.ba"}, {"probe ID", "information.probe_nmse_id"}, {"probe OOD", "information.probe_nmse_ood"}},
        {{"n4", {1.24, kNone, kNone, kNone, kNone, kNone}}, {"n1", {0.94, kNone, kNone, kNone, kNone, kNone}}});
  {
    const Stat a = r.Get("n4", "information.ksg"), b = r.Get("n1", "information.ksg");
    md += "Paper's claim (MI of N = 4 within 10% of N = 1, or above): ";
    md += a.n && b.n ? fmt::format("KSG {} vs {}: {}.\n\n", Cell(a), Cell(b),
                                   a.mean >= 0.9 * b.mean ? "holds" : "does not hold")
                     : std::string("not run yet.\n\n");
  }
  md += "Paper's claim against the baselines (MI at least as high): " +
        [&] {
          const std::string s = against_baselines("information.ksg", true, "KSG");
          return s.empty() ? std::string("not run yet") : s.substr(2);  // without the leading "; "
        }() + ".\n\n";
  Table(&md, r, "Next-frame prediction error in the frozen tokenizer's space (the paper's \"Next-frame prediction error\")",
        main, {{"MSE", "fidelity.tokenizer_mse"}, {"cosine", "fidelity.tokenizer_cos"}},
        {{"n4", {0.126, 0.905}}, {"univla", {0.148, 0.881}}, {"dreamdojo", {0.133, 0.898}},
         {"moto", {0.171, 0.851}}, {"lapa", {0.162, 0.865}}});
  // Copying the current frame: the same held-out pairs and, per seed, the same tokenizer for every
  // family (each builds it first from train.seed), so any variant's reports give it.
  std::vector<std::string> givers = {"n4"};
  givers.insert(givers.end(), std::begin(kBaselines), std::end(kBaselines));
  for (const auto& v : givers) {
    const Stat cm = r.Get(v, "fidelity.copy_tokenizer_mse"), cc = r.Get(v, "fidelity.copy_tokenizer_cos");
    if (!cm.n) continue;
    md += fmt::format("Copying the current frame (no model; from the {} reports): MSE {}, cosine {}: the error of "
                      "predicting no change, against which to read the rows above.\n\n", v, Cell(cm), Cell(cc));
    break;
  }
  md += "GDLAM's prediction is decoded to pixels, DreamDojo's, Moto's and LAPA's are pixels: all are re-embedded; UniVLA "
        "predicts the tokens themselves. The paper's numbers are on real DINOv2 features, ours on the study's small random tokenizer: "
        "compare the rows, not the scales.\n\n";
  md += "supervised-ceiling: a CNN trained on the frame pairs with the true actions (`gdlam inverse-dynamics`), its "
        "test NMSE in the probe ID column: how much of the action a network trained for it reads from the frames (not a paper "
        "row).\n\n";
  {
    std::vector<std::pair<std::string, std::string>> dims;
    for (const char* d : {"dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"}) dims.push_back({d, std::string("nmse_by_dim.") + d});
    Table(&md, r, "Supervised ceiling: test NMSE per action dimension", {kCeiling}, dims, {});
    // The bar a world that shows every action dimension must clear: the frames alone, read by a
    // network trained on the true actions, give each dimension's NMSE at most 0.15.
    std::vector<std::string> over;
    int seen = 0;
    for (const auto& [name, key] : dims) {
      const Stat st = r.Get(kCeiling, key);
      if (!st.n || !std::isfinite(st.mean)) continue;
      ++seen;
      if (st.mean > 0.15) over.push_back(fmt::format("{} {}", name, Cell(st)));
    }
    if (seen > 0)
      md += over.empty() ? fmt::format("Every action dimension at most 0.15 (the frames show each one): holds for all {}.\n\n", seen)
                         : fmt::format("Every action dimension at most 0.15 (the frames show each one): does not hold for {} of "
                                       "{}: {}.\n\n", over.size(), seen, fmt::join(over, ", "));
  }
  std::vector<std::string> all;
  std::map<std::string, std::vector<double>> paper;
  for (const auto& v : Variants()) {
    all.push_back(v.name);
    paper[v.name] = {v.dci, kNone, v.leakage, v.ksg, kNone, kNone};
  }
  Table(&md, r, "Ablations: DCI (net action), Leakage, MI-KSG", all,
        {{"DCI", "disentanglement.net_action.dci_d_group"}, {"DCI (units)", "disentanglement.net_action.dci_d_unit"},
         {"Leakage", "causal.noise.leakage"}, {"KSG", "information.ksg"},
         {"Diag / Leakage (round trip)", "causal.noise.from_round_trip.ratio"},
         {"gate shape distance", "gate_maps.distance"}},
        paper);
  std::vector<std::string> missing;
  for (const auto& v : Variants())
    if (r.seeds(v.name) == 0) missing.push_back(v.name);
  if (!missing.empty()) md += fmt::format("Not run yet: {}.\n\n", fmt::join(missing, ", "));
  // Learning over one run's checkpoints, for every run that has them.
  const fs::path md_dir = fs::absolute(fs::path(out)).parent_path();
  for (const auto& v : Variants()) {
    const fs::path vd = fs::path(dir) / v.name;
    if (!fs::is_directory(vd)) continue;
    for (const auto& sd : SeedDirs(vd)) OverTraining(&md, fs::absolute(sd), std::string(v.name) + " " + sd.filename().string(), md_dir);
  }
  WriteFileAtomic(out, md);
  return r.count();
}

}  // namespace gdlam::eval
