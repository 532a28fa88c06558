#include "eval/report.h"

#include <cmath>
#include <filesystem>
#include <sstream>

#include "common/atomic_file.h"  // WriteFileAtomic
#include "common/error.h"        // GDLAM_CHECK

namespace gdlam::eval {

using nlohmann::json;

json SeedStat(const std::vector<double>& values) {
  double mean = 0, var = 0;
  for (double v : values) mean += v;
  mean /= double(std::max<size_t>(values.size(), 1));
  for (double v : values) var += (v - mean) * (v - mean);
  var /= double(std::max<size_t>(values.size(), 1));
  return {{"mean", mean}, {"std", std::sqrt(var)}, {"values", values}};
}

namespace {

// Fixed decimals, except a non-zero value too small for them, which keeps two significant digits
// (a response of 5e-5 must not read as 0.00).
std::string Number(double v, int digits) {
  char b[32];
  if (v != 0 && std::fabs(v) < 0.5 * std::pow(10.0, -digits)) std::snprintf(b, sizeof b, "%.1e", v);
  else std::snprintf(b, sizeof b, "%.*f", digits, v);
  return b;
}

}  // namespace

std::string FormatStat(const json& stat, int digits) {
  if (stat.is_null()) return "-";
  if (stat.is_number()) return Number(stat.get<double>(), digits);
  if (!stat.contains("mean")) return "-";
  const double m = stat.value("mean", 0.0), s = stat.value("std", 0.0);
  if (stat.contains("values") && stat.at("values").size() > 1) return Number(m, digits) + " ± " + Number(s, digits);
  return Number(m, digits);
}

namespace {

const json& At(const json& j, std::initializer_list<const char*> path) {
  static const json null;
  const json* p = &j;
  for (const char* k : path) {
    if (!p->is_object() || !p->contains(k)) return null;
    p = &(*p)[k];
  }
  return *p;
}

void Row(std::ostringstream& o, const std::vector<std::string>& cells) {
  o << "|";
  for (const auto& c : cells) o << " " << c << " |";
  o << "\n";
}

void Header(std::ostringstream& o, const std::vector<std::string>& cells) {
  Row(o, cells);
  o << "|";
  for (size_t i = 0; i < cells.size(); ++i) o << (i == 0 ? "---|" : ":---:|");
  o << "\n";
}

void FactorSetTables(std::ostringstream& o, const json& r, const std::string& name) {
  for (const auto& [key, fs] : At(r, {"disentanglement"}).items()) {
    o << "\n**Label-free disentanglement (Appendix A, Table 1) against " << fs.value("title", key) << "** ("
      << fs.value("factors", json::array()).size() << " factors, " << At(r, {"sets", "probe"}).dump() << " pairs)\n\n";
    Header(o, {"Model", "Modularity↑", "MIG↑", "DCI↑"});
    Row(o, {name, FormatStat(At(fs, {"modularity_group"})), FormatStat(At(fs, {"mig"})), FormatStat(At(fs, {"dci_d_group"}))});
    o << "\nDetails: unit-level Modularity " << FormatStat(At(fs, {"modularity_unit"})) << ", unit-level DCI-D "
      << FormatStat(At(fs, {"dci_d_unit"})) << ", Completeness " << FormatStat(At(fs, {"dci_c"})) << ", Informativeness R² "
      << FormatStat(At(fs, {"dci_i_r2"})) << " (NMSE " << FormatStat(At(fs, {"dci_i_nmse"})) << ").";
    if (fs.contains("mig_skipped") && !At(fs, {"mig_skipped"}).empty())
      o << " MIG skipped constant factors: " << At(fs, {"mig_skipped"}).dump() << ".";
    o << "\n";
  }
}

}  // namespace

std::string RenderMarkdown(const json& r) {
  std::ostringstream o;
  const std::string name = r.value("model_name", std::string("model"));
  o << "# gdlam evaluation report\n\n";
  for (const auto& [k, v] : At(r, {"source"}).items()) o << "- " << k << ": `" << (v.is_string() ? v.get<std::string>() : v.dump()) << "`\n";
  o << "- seeds: " << At(r, {"seeds"}).dump() << " (mean ± std over seeds)\n";
  o << "- held-out pairs: " << At(r, {"sets"}).dump() << "\n";
  FactorSetTables(o, r, name);

  if (const auto& info = At(r, {"information"}); !info.is_null()) {
    o << "\n**Action informativeness of the pooled code (Appendix B, Figure MI)**, bits, against the "
      << info.value("target", std::string("net relative action")) << "\n\n";
    Header(o, {"Model", "MI-KSG↑", "MI-BA↑", "MI-MINE↑", "Probe NMSE↓", "H(Z) bits"});
    Row(o, {name, FormatStat(At(info, {"ksg"})), FormatStat(At(info, {"ba"})), FormatStat(At(info, {"mine"})), FormatStat(At(info, {"probe_nmse_id"}), 3),
            FormatStat(At(info, {"code_entropy", "mean_unit_bits"}))});
    Row(o, {"shuffled pairing (control)", FormatStat(At(info, {"control", "ksg"})), FormatStat(At(info, {"control", "ba"})),
            FormatStat(At(info, {"control", "mine"})), FormatStat(At(info, {"control", "probe_nmse"}), 3), "-"});
    o << "\nH(Z): mean per-unit entropy of the quantised code; joint entropy "
      << FormatStat(At(info, {"code_entropy", "joint_bits"})) << " bits (at most log2 of the pairs).\n";
    if (!At(info, {"probe_nmse_ood"}).is_null()) {
      o << "\n**Linear probe, in-distribution vs OOD (Figure \"In-distribution vs OOD\")**\n\n";
      Header(o, {"Model", "ID NMSE↓", "OOD NMSE↓", "ID→OOD gap↓"});
      Row(o, {name, FormatStat(At(info, {"probe_nmse_id"}), 3), FormatStat(At(info, {"probe_nmse_ood"}), 3), FormatStat(At(info, {"probe_gap"}), 3)});
    }
  }
  if (const auto& c = At(r, {"causal"}); !c.is_null()) {
    o << "\n**Causal group separation (Appendix H, Table 2)**";
    if (c.value("half_split", false)) o << " (monolithic code split in half; gates: " << c.value("gate", "fixed half split") << ")";
    o << "\n\n";
    Header(o, {"Model", "Diag.↑", "Leakage↓", "Cross-R²↓"});
    Row(o, {name, FormatStat(At(c, {"noise", "diag"})), FormatStat(At(c, {"noise", "leakage"})), FormatStat(At(c, {"cross_r2"}))});
    if (!At(c, {"noise"}).is_null())
      o << "\nResampling from the group's marginal: Diag " << FormatStat(At(c, {"resample", "diag"})) << ", Leakage "
      << FormatStat(At(c, {"resample", "leakage"})) << ". Group-swap sweep: Diag " << FormatStat(At(c, {"swap", "diag"}))
      << ", Leakage " << FormatStat(At(c, {"swap", "leakage"})) << ", largest entry difference from the noise matrix "
      << FormatStat(At(c, {"swap_max_diff"}), 3) << ".\n";
    if (const auto& rt = At(c, {"noise", "from_round_trip"}); !rt.is_null()) {
      o << "\nFrom the round trip (DESIGN 8; the change against the unintervened code decoded and re-encoded the same "
           "way, so no intervention gives 0): noise Diag "
        << FormatStat(At(rt, {"diag"})) << ", Leakage " << FormatStat(At(rt, {"leakage"})) << "; resampling Diag "
        << FormatStat(At(c, {"resample", "from_round_trip", "diag"})) << ", Leakage "
        << FormatStat(At(c, {"resample", "from_round_trip", "leakage"})) << ". Round-trip floor of the literal M per group:";
      for (const auto& v : At(c, {"noise", "round_trip_floor"})) o << " " << FormatStat(v, 3);
      o << ".\n";
    }
    const auto& M = At(c, {"noise", "matrix"});
    if (M.is_array() && !M.empty()) {
      o << "\nResponse matrix M (noise intervention; row i responds, column j intervened):\n\n";
      std::vector<std::string> head = {"M"};
      for (size_t j = 0; j < M.size(); ++j) head.push_back("j=" + std::to_string(j));
      Header(o, head);
      for (size_t i = 0; i < M.size(); ++i) {
        std::vector<std::string> row = {"i=" + std::to_string(i)};
        for (const auto& v : M[i]) row.push_back(FormatStat(v, 3));
        Row(o, row);
      }
    }
  }
  if (const auto& f = At(r, {"fidelity"}); !f.is_null()) {
    o << "\n**Next-frame prediction error (Appendix C, Table \"Next-frame prediction error\")**\n\n";
    Header(o, {"Model", "Tokenizer MSE↓", "Cosine sim.↑", "Latent MSE↓", "Latent cosine↑"});
    Row(o, {name, FormatStat(At(f, {"tokenizer_mse"}), 4), FormatStat(At(f, {"tokenizer_cos"}), 3), FormatStat(At(f, {"latent_mse"}), 4),
            FormatStat(At(f, {"latent_cos"}), 3)});
    if (!At(f, {"copy_tokenizer_mse"}).is_null())
      Row(o, {"copy the current frame (no model)", FormatStat(At(f, {"copy_tokenizer_mse"}), 4),
              FormatStat(At(f, {"copy_tokenizer_cos"}), 3), "-", "-"});
  }
  if (const auto& g = At(r, {"gate_maps"}); g.is_object()) {
    o << "\n**Gate maps** (eval/gate_maps.h; not a paper metric): shape distance between the groups' maps "
      << FormatStat(At(g, {"distance"}), 3) << " (0 = one map shape for all, 1 = disjoint)\n\n";
    Header(o, {"group", "mean gate", "coverage (1 = even, 1/P = one token)"});
    const auto& mean = At(g, {"mean"});
    const auto& cover = At(g, {"coverage"});
    for (size_t k = 0; k < mean.size() && k < cover.size(); ++k)
      Row(o, {std::to_string(k), FormatStat(mean[k], 4), FormatStat(cover[k], 3)});
  }
  if (const auto& g = At(r, {"gate_leakage"}); !g.is_null()) {
    o << "\n**Gate leakage (Table \"Sensitivity\")**: fraction of dynamic-group gate mass on the static background: "
      << FormatStat(g, 3) << "\n";
  }
  if (const auto& s = At(r, {"skipped"}); s.is_array() && !s.empty()) {
    o << "\n**Skipped**\n\n";
    for (const auto& e : s) o << "- " << e.value("metric", std::string()) << ": " << e.value("reason", std::string()) << "\n";
  }
  if (const auto& n = At(r, {"notes"}); n.is_array() && !n.empty()) {
    o << "\n**Notes**\n\n";
    for (const auto& e : n) o << "- " << e.get<std::string>() << "\n";
  }
  if (const auto& t = At(r, {"timings_s"}); t.is_object()) {
    o << "\n**Time per metric** (seconds, all seeds)\n\n";
    Header(o, {"step", "seconds"});
    for (const auto& [k, v] : t.items()) Row(o, {k, FormatStat(v, 1)});
  }
  if (const auto& cv = At(r, {"conventions"}); cv.is_array()) {
    o << "\n**Conventions** (the paper leaves these open)\n\n";
    for (const auto& e : cv) o << "- " << e.get<std::string>() << "\n";
  }
  if (const auto& files = At(r, {"files"}); files.is_array()) {
    o << "\n**Files**: ";
    for (size_t i = 0; i < files.size(); ++i) o << (i ? ", " : "") << "`" << files[i].get<std::string>() << "`";
    o << "\n";
  }
  return o.str();
}

void WriteReport(const std::string& dir, const json& report) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  GDLAM_CHECK(!ec, "--out {}: cannot create the directory ({})", dir, ec.message());
  WriteFileAtomic(dir + "/report.json", report.dump(2) + "\n");
  WriteFileAtomic(dir + "/report.md", RenderMarkdown(report));
}

}  // namespace gdlam::eval
