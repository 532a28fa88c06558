#include "eval/plan.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "common/error.h"     // UserError
#include "common/progress.h"  // Hms
#include "eval/barber_agakov.h"
#include "eval/cross_r2.h"
#include "eval/dci.h"
#include "eval/ksg.h"
#include "eval/mine.h"

namespace gdlam::eval {

namespace {

double Now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

// Seconds per unit of an estimator's work (a training step, a tree): `fit` runs `units` units
// with a callback after each; the clock runs from the end of unit 1 to the end of unit 3 (no
// validation in between), so setup and the first unit's allocations are left out.
// A calibration that fails (too few rows, say) gives NaN: the run itself reports the problem.
double PerStep(const std::function<void(int steps, const ProgressFn&)>& fit) {
  double t1 = 0, t3 = 0;
  try {
    fit(4, [&](int step, double) {
      if (step == 1) t1 = Now();
      if (step == 3) t3 = Now();
    });
  } catch (const UserError&) {
    return std::numeric_limits<double>::quiet_NaN();
  }
  return (t3 - t1) / 2;
}

}  // namespace

double SecondsPerUnit(const std::function<void(int units)>& run, int units) {
  run(1);  // warm-up
  const double t0 = Now();
  run(units);
  return (Now() - t0) / units;
}

std::vector<PlanItem> PlanEstimators(const pb::EvalConfig& e, const EvalShape& s) {
  std::vector<PlanItem> items;
  const int seeds = e.num_seeds();
  const int C = std::max(1, s.units);
  for (size_t f = 0; f < s.factor_sets.size(); ++f) {
    const int K = s.factor_sets[f];
    DciOptions o;
    o.max_depth = e.dci().max_depth(), o.learning_rate = e.dci().learning_rate();
    o.train_fraction = e.dci().train_fraction(), o.threads = e.dci().threads();
    const Matrix z = GaussianMatrix(s.probe_pairs, C, 1), y = GaussianMatrix(s.probe_pairs, 1, 2);
    const double per_tree = PerStep([&](int trees, const ProgressFn& f) {
      o.trees = trees;
      o.progress = [&](int done, int) { f(done, 0); };
      Dci(z, y, {}, o);
    });
    items.push_back({"DCI", fmt::format("{} seed(s) x {} factors x {} trees on {} x {}", seeds, K, e.dci().trees(),
                                        s.probe_pairs, C),
                     per_tree * seeds * K * e.dci().trees()});
  }
  if (s.action_dim > 0 && s.mi_pairs >= 10) {
    const int A = s.action_dim;
    const double tr = e.mi_train_fraction(), va = e.mi_val_fraction();
    {  // KSG: brute force is quadratic in the rows above kKdTreeMaxDim dimensions
      const int64_t sub = std::min<int64_t>(s.mi_pairs, 1000);
      KsgOptions o;
      o.k = e.ksg_k(), o.projection_dim = e.ksg_projection();
      const Matrix z = GaussianMatrix(sub, C, 3), a = GaussianMatrix(sub, A, 4);
      double t = std::numeric_limits<double>::quiet_NaN();
      try {
        t = SecondsPerUnit([&](int k) { for (int i = 0; i < k; ++i) Ksg(z, a, o); }, 1);
      } catch (const UserError&) {  // the run itself reports it
      }
      const double scale = double(s.mi_pairs) / double(sub);
      items.push_back({"KSG", fmt::format("{} seed(s) x 2 (with the shuffled control) on {} pairs", seeds, s.mi_pairs),
                       t * 2 * seeds * (std::min(C, e.ksg_projection()) + A > kKdTreeMaxDim ? scale * scale : scale)});
    }
    for (const bool mine : {true, false}) {
      pb::NeuralMiConfig c = mine ? e.mine() : e.ba();
      const int steps = c.steps();
      c.set_steps(4), c.set_eval_every(1000);
      // The real row count: the estimators' batch is min(batch_size, train rows).
      const Matrix z = GaussianMatrix(s.mi_pairs, C, 5), a = GaussianMatrix(s.mi_pairs, A, 6);
      const double per = PerStep([&](int k, const ProgressFn& f) {
        c.set_steps(k);
        if (mine) Mine(z, a, c, tr, va, 1, f);
        else BarberAgakov(z, a, c, tr, va, 1, f);
      });
      items.push_back({mine ? "MINE" : "Barber-Agakov",
                       fmt::format("{} seed(s) x 2 x at most {} steps, {}x{} MLP, batch {}", seeds, steps, c.hidden(),
                                   c.depth(), c.batch_size()),
                       per * 2 * seeds * steps});
    }
  }
  if (s.cross_groups >= 2 && s.cross_pairs >= 10) {
    pb::CrossR2Config c = e.cross_r2();
    const int steps = c.steps();
    c.set_eval_every(1000);
    const int G = s.cross_groups;
    const Matrix z = GaussianMatrix(s.cross_pairs, C, 7);
    const double per = PerStep([&](int k, const ProgressFn& f) {  // one regressor: a group of C / G units
      c.set_steps(k);
      CrossR2(z, {C / G, C - C / G}, c, 1, f);
    });
    items.push_back({"Cross-R^2", fmt::format("{} seed(s) x {} regressors x at most {} steps", seeds, G, steps),
                     per * seeds * G * steps});
  }
  return items;
}

void AnnouncePlan(const std::vector<PlanItem>& items) {
  double total = 0;
  spdlog::info("eval: plan (each cost measured just now on a few steps of random data of these shapes; trainable "
               "estimators may stop early):");
  for (const auto& it : items) {
    spdlog::info("eval:   {:<28} {:>10}  {}", it.phase, std::isnan(it.seconds) ? "?" : Hms(it.seconds), it.work);
    if (!std::isnan(it.seconds)) total += it.seconds;
  }
  spdlog::info("eval:   {:<28} {:>10}  (roughly; at most, for the trainable estimators)", "total", Hms(total));
}

}  // namespace gdlam::eval
