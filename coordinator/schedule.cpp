#include "coordinator/schedule.h"

#include <algorithm>
#include <cmath>

namespace gdlam::coordinator {

namespace {
constexpr double kPi = 3.141592653589793;
}

double LearningRate(const pb::TrainConfig& t, int64_t step) {
  const double peak = t.lr(), floor = t.lr() * t.min_lr_ratio();
  const int64_t warm = t.warmup_steps();
  if (warm > 0 && step < warm) return peak * double(step + 1) / double(warm);
  const int64_t span = std::max<int64_t>(1, t.steps() - warm);
  const double progress = std::clamp(double(step - warm) / double(span), 0.0, 1.0);
  return floor + (peak - floor) * 0.5 * (1 + std::cos(kPi * progress));
}

double Annealed(const pb::Anneal& a, int64_t step, int64_t total_steps) {
  const int64_t begin = a.begin_step();
  const int64_t end = a.end_step() > 0 ? a.end_step() : std::max<int64_t>(1, total_steps - 1);
  if (step <= begin) return a.start();
  if (step >= end) return a.end();
  double x = double(step - begin) / double(end - begin);
  if (a.shape() == pb::Anneal::COSINE) x = 0.5 * (1 - std::cos(kPi * x));
  return a.start() + (a.end() - a.start()) * x;
}

pb::StepPlan PlanStep(const pb::Config& cfg, int64_t step) {
  const int64_t total = cfg.train().steps();
  const auto& l = cfg.loss();
  pb::StepPlan p;
  p.set_step(step);
  p.set_lr(LearningRate(cfg.train(), step));
  p.set_beta_kl(Annealed(l.beta_kl(), step, total));
  p.set_lambda_mx(Annealed(l.lambda_mx(), step, total));
  p.set_lambda_gs(Annealed(l.lambda_gs(), step, total));
  p.set_lambda_ge(Annealed(l.lambda_ge(), step, total));
  p.set_lambda_orth(Annealed(l.lambda_orth(), step, total));
  p.set_anti_leak_p(l.anti_leak_p());
  return p;
}

}  // namespace gdlam::coordinator
