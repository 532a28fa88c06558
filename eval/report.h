// The evaluation report (DESIGN 8): report.json holds every number (each seeded one as mean,
// std and the per-seed values), report.md renders it as the paper's tables. Both are written
// atomically; the markdown is a pure function of the JSON.
#pragma once

#include <nlohmann/json.hpp>

#include <string>
#include <vector>

namespace gdlam::eval {

/// {"mean": m, "std": s, "values": [...]} (population std over seeds, 0 for one seed).
nlohmann::json SeedStat(const std::vector<double>& values);

/// The markdown tables of a report.
std::string RenderMarkdown(const nlohmann::json& report);

/// report.json and report.md into `dir` (created if needed).
void WriteReport(const std::string& dir, const nlohmann::json& report);

/// "0.86 ± 0.01" from a SeedStat (or a plain number); "-" when absent.
std::string FormatStat(const nlohmann::json& stat, int digits = 2);

}  // namespace gdlam::eval
