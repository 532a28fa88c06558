#include "eval/phase_information.h"

#include <algorithm>

#include "common/error.h"        // GDLAM_CHECK
#include "eval/barber_agakov.h"
#include "eval/codes_io.h"       // WriteMatrixNpy
#include "eval/cross_r2.h"
#include "eval/histogram_mi.h"   // CodeEntropy
#include "eval/ksg.h"
#include "eval/linear_probe.h"
#include "eval/mine.h"
#include "eval/phase_report.h"   // WriteFloatsNpy
#include "eval/report.h"         // SeedStat

namespace gdlam::eval {

json Information(const Matrix& z, const Matrix& a, const Matrix* z_ood, const Matrix* a_ood, const pb::EvalConfig& e,
                 const std::string& target, const std::string& out, Clock* clock) {
  json j;
  j["target"] = target;
  const int n = int(z.rows());
  const double tr = e.mi_train_fraction(), va = e.mi_val_fraction();
  GDLAM_CHECK(tr + va < 1, "eval.mi_train_fraction + eval.mi_val_fraction = {} leaves no test split", tr + va);
  std::vector<double> ksg, ksg_c, mine, mine_c, ba, ba_c, id, ood, gap, probe_c;
  int pca_components = 0;
  int64_t probe_train = 0;
  spdlog::info("eval: MINE {}x{}, {} steps; BA {}x{}, {} steps; {} seed(s), each with its shuffled control (the "
               "paper's 1024x4 / 8000 steps take hours per run on a CPU: configs/smoke.pbtxt has small settings)",
               e.mine().hidden(), e.mine().depth(), e.mine().steps(), e.ba().hidden(), e.ba().depth(), e.ba().steps(),
               e.num_seeds());
  for (uint64_t seed : Seeds(e)) {
    const bool first = seed == e.seed();
    const auto perm = Permutation(n, Mix(seed ^ 0x5348554646ull));  // the shuffled-pairing control
    const Matrix a_shuffled = Rows(a, perm);
    clock->Time("KSG", [&] {
      KsgOptions o;
      o.k = e.ksg_k();
      o.projection_dim = e.ksg_projection();
      o.seed = seed;
      const auto r = Ksg(z, a, o);
      ksg.push_back(r.mi_bits);
      ksg_c.push_back(Ksg(z, a_shuffled, o).mi_bits);
      if (first && r.inputs.projected) WriteMatrixNpy(out + "/ksg_projection.npy", r.inputs.projection);
    });
    clock->Time("MINE", [&] {
      mine.push_back(Mine(z, a, e.mine(), tr, va, seed, Every("MINE", e.mine().steps())).value);
      mine_c.push_back(MineShuffled(z, a, e.mine(), tr, va, seed, Every("MINE control", e.mine().steps())).value);
    });
    clock->Time("Barber-Agakov", [&] {
      ba.push_back(BarberAgakov(z, a, e.ba(), tr, va, seed, Every("BA", e.ba().steps())).value);
      ba_c.push_back(BarberAgakovShuffled(z, a, e.ba(), tr, va, seed, Every("BA control", e.ba().steps())).value);
    });
    if (first) {  // the split the neural estimators used with the first seed: 0 train, 1 validation, 2 test
      const auto s = RandomSplit(n, tr, va, seed, "MI estimators");
      std::vector<float> mask(size_t(n), 0.0f);
      for (int i : s.val) mask[size_t(i)] = 1;
      for (int i : s.test) mask[size_t(i)] = 2;
      WriteFloatsNpy(out + "/mi_split.npy", mask);
    }
    clock->Time("linear probe", [&] {
      const auto s = RandomSplit(n, e.probe_train_fraction(), 0, seed, "linear probe");
      const auto probe = LinearProbe::Fit(Rows(z, s.train), Rows(a, s.train), e.probe_pca());
      if (first) pca_components = probe.num_components(), probe_train = int64_t(s.train.size());
      id.push_back(Nmse(probe, Rows(z, s.test), Rows(a, s.test)));
      const auto probe_shuffled = LinearProbe::Fit(Rows(z, s.train), Rows(a_shuffled, s.train), e.probe_pca());
      probe_c.push_back(Nmse(probe_shuffled, Rows(z, s.test), Rows(a_shuffled, s.test)));
      if (z_ood) {
        ood.push_back(Nmse(probe, *z_ood, *a_ood));
        gap.push_back(ood.back() - id.back());
      }
      if (first) WriteFloatsNpy(out + "/probe_train_mask.npy", Mask(n, s.train));
    });
  }
  j["ksg"] = SeedStat(ksg);
  j["mine"] = SeedStat(mine);
  j["ba"] = SeedStat(ba);
  j["control"] = {{"ksg", SeedStat(ksg_c)}, {"mine", SeedStat(mine_c)}, {"ba", SeedStat(ba_c)}, {"probe_nmse", SeedStat(probe_c)}};
  j["probe_nmse_id"] = SeedStat(id);
  // Appendix B's PCA size, or the cap a small train split imposes (linear_probe.h).
  j["probe_pca_components"] = pca_components;
  if (pca_components < std::min<int64_t>(e.probe_pca(), z.cols()))
    j["probe_pca_note"] = fmt::format("PCA capped at {} components (a quarter of the {} train pairs) instead of "
                                      "eval.probe_pca = {}", pca_components, probe_train, e.probe_pca());
  if (z_ood) {
    j["probe_nmse_ood"] = SeedStat(ood);
    j["probe_gap"] = SeedStat(gap);
  }
  const auto h = clock->Time("code entropy", [&] { return CodeEntropy(z, e.histogram_bins()); });
  j["code_entropy"] = {{"mean_unit_bits", h.mean_unit_bits}, {"joint_bits", h.joint_bits},
                       {"joint_cap_bits", h.joint_cap_bits}, {"distinct_codes", h.distinct_codes}};
  return j;
}

json CrossR2Stat(const CodeSet& cs, const pb::EvalConfig& e, Clock* clock) {
  std::vector<double> v;
  for (uint64_t seed : Seeds(e))
    clock->Time("Cross-R^2", [&] { v.push_back(CrossR2(cs.codes, cs.groups, e.cross_r2(), seed, Every("Cross-R^2", int(cs.groups.size()) * e.cross_r2().steps())).estimate.value); });
  return SeedStat(v);
}

}  // namespace gdlam::eval
