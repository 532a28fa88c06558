// The study's tables (issue 10, docs/results.md "The study"), built from saved reports only:
// `<dir>/<variant>/seed<k>/report.json` as scripts/study.sh writes them. Means and standard
// deviations are over training seeds; beside each cell the paper's number for the same cell
// where the paper gives one, and for Tables 1-2 and the MI table a line that says whether the
// paper's ordering (N = 4 above N = 1 by more than the seed std, Leakage lower, MI within 10%)
// held here.
#pragma once

#include <string>

namespace gdlam::eval {

/// Writes the markdown tables to `out` (atomically) and returns the number of reports read; a
/// damaged report is a UserError naming it; variants not run yet are listed as such.
int WriteStudyTables(const std::string& dir, const std::string& out);

}  // namespace gdlam::eval
