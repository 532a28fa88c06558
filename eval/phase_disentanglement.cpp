#include "eval/phase_disentanglement.h"

#include "common/progress.h"     // Progress
#include "eval/codes_io.h"       // WriteMatrixNpy
#include "eval/dci.h"
#include "eval/histogram_mi.h"
#include "eval/mig.h"
#include "eval/modularity.h"
#include "eval/phase_report.h"   // WriteFloatsNpy
#include "eval/report.h"         // SeedStat

namespace gdlam::eval {

json Disentanglement(const CodeSet& cs, const Matrix& factors, const std::vector<std::string>& names,
                     const std::string& title, const pb::EvalConfig& e, const std::string& out, const std::string& tag,
                     Clock* clock) {
  json j;
  j["title"] = title;
  j["factors"] = names;
  const int bins = e.histogram_bins();
  clock->Time("histogram MI, Modularity, MIG (" + tag + ")", [&] {
    const Matrix m = MutualInformationMatrix(cs.codes, factors, bins);
    const auto mod = Modularity(m, cs.groups);
    const auto mig = Mig(m, FactorEntropies(factors, bins));
    j["modularity_unit"] = SeedStat({mod.unit_score});
    j["modularity_group"] = SeedStat({mod.group_score});
    j["mig"] = SeedStat({mig.score});
    j["mig_skipped"] = mig.skipped;
    WriteMatrixNpy(out + "/mi_matrix_" + tag + ".npy", m);
  });
  std::vector<double> d_unit, d_group, c, r2, nmse;
  for (uint64_t seed : Seeds(e)) {
    clock->Time("DCI (" + tag + ")", [&] {
      DciOptions o;
      o.trees = e.dci().trees();
      o.max_depth = e.dci().max_depth();
      o.learning_rate = e.dci().learning_rate();
      o.train_fraction = e.dci().train_fraction();
      o.threads = e.dci().threads();
      o.seed = seed;
      Progress progress("eval: DCI (" + tag + ")", double(o.trees) * double(factors.cols()), "trees");
      o.progress = [&](int done, int) { progress.Update(done); };
      const auto r = Dci(cs.codes, factors, cs.groups, o);
      d_unit.push_back(r.disentanglement);
      d_group.push_back(r.group_disentanglement);
      c.push_back(r.completeness);
      r2.push_back(r.informativeness_r2);
      nmse.push_back(r.informativeness_nmse);
      if (seed == e.seed()) {
        WriteMatrixNpy(out + "/dci_importance_" + tag + ".npy", r.importance);
        const auto split = RandomSplit(int(cs.codes.rows()), o.train_fraction, 0, seed, "DCI");
        WriteFloatsNpy(out + "/dci_train_mask_" + tag + ".npy", Mask(int(cs.codes.rows()), split.train));
        if (!r.factors_without_splits.empty()) j["dci_factors_without_splits"] = r.factors_without_splits;
      }
    });
  }
  j["dci_d_unit"] = SeedStat(d_unit);
  j["dci_d_group"] = SeedStat(d_group);
  j["dci_c"] = SeedStat(c);
  j["dci_i_r2"] = SeedStat(r2);
  j["dci_i_nmse"] = SeedStat(nmse);
  return j;
}

}  // namespace gdlam::eval
