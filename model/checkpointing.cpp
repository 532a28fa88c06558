#include "model/checkpointing.h"

#include "common/error.h"      // GDLAM_ASSERT
#include "model/precision.h"  // AutocastState, AutocastScope

#include <ATen/autocast_mode.h>  // the weight cache

namespace gdlam::model {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

// LibTorch 1.13 counts a variable_list argument of apply() as one input, so the tensors travel as
// four separate arguments; the slots past `n` hold empty tensors.
struct CheckpointFunction : public torch::autograd::Function<CheckpointFunction> {
  // `anchor` requires grad so the output does too even when no input does (the delta encoder's
  // first layer reads only frozen tokens): the block's parameters still get their gradient.
  static variable_list forward(AutogradContext* ctx, const BlockFn* fn, int64_t n, torch::Tensor anchor, torch::Tensor t0,
                               torch::Tensor t1, torch::Tensor t2, torch::Tensor t3) {
    const std::vector<torch::Tensor> all = {t0, t1, t2, t3};
    const std::vector<torch::Tensor> inputs(all.begin(), all.begin() + n);
    ctx->saved_data["fn"] = reinterpret_cast<int64_t>(fn);
    c10::List<bool> needs;
    for (const auto& t : inputs) needs.push_back(t.requires_grad());
    ctx->saved_data["needs"] = needs;
    // The recomputation runs under the forward's autocast (train.precision), not backward's.
    const auto ac = AutocastState::Current();
    ctx->saved_data["autocast"] = c10::List<bool>({ac.cpu, ac.cuda});
    ctx->saved_data["autocast_dtype"] = c10::List<int64_t>({int64_t(ac.cpu_dtype), int64_t(ac.cuda_dtype)});
    ctx->save_for_backward(inputs);
    // Custom-function forward runs without grad: no activations kept. Autocast's weight cache is
    // off meanwhile: a bf16 copy made here has no gradient and must not serve a later use.
    const bool cache = at::autocast::is_autocast_cache_enabled();
    at::autocast::set_autocast_cache_enabled(false);
    auto out = (*fn)(inputs);
    at::autocast::set_autocast_cache_enabled(cache);
    return {out};
  }

  static variable_list backward(AutogradContext* ctx, variable_list grad_out) {
    const auto* fn = reinterpret_cast<const BlockFn*>(ctx->saved_data["fn"].toInt());
    const auto needs = ctx->saved_data["needs"].toBoolList();
    const auto saved = ctx->get_saved_variables();
    std::vector<torch::Tensor> in;
    for (size_t i = 0; i < needs.size(); ++i) in.push_back(saved[i].detach().requires_grad_(needs.get(i)));
    const auto on_off = ctx->saved_data["autocast"].toBoolList();
    const auto dtypes = ctx->saved_data["autocast_dtype"].toIntList();
    const AutocastState forward_state{on_off.get(0), on_off.get(1), at::ScalarType(dtypes.get(0)),
                                      at::ScalarType(dtypes.get(1))};
    torch::Tensor out;
    {
      torch::AutoGradMode on(true);
      AutocastScope as_in_forward(forward_state);
      out = (*fn)(in);
    }
    torch::autograd::backward({out}, {grad_out[0]});  // parameters' .grad accumulate here
    variable_list grads = {torch::Tensor(), torch::Tensor(), torch::Tensor()};  // fn, n, anchor
    for (size_t i = 0; i < 4; ++i) grads.push_back(i < in.size() && needs.get(i) ? in[i].grad() : torch::Tensor());
    return grads;
  }
};

}  // namespace

torch::Tensor Checkpointed(const BlockFn& fn, const std::vector<torch::Tensor>& inputs) {
  if (!torch::GradMode::is_enabled()) return fn(inputs);
  GDLAM_ASSERT(inputs.size() <= 4, "Checkpointed takes at most 4 inputs, got {}", inputs.size());
  auto anchor = torch::empty({0}).requires_grad_(true);
  std::vector<torch::Tensor> t(inputs);
  t.resize(4, torch::empty({0}));  // unused slots: defined (apply needs a device) and without grad
  return CheckpointFunction::apply(&fn, int64_t(inputs.size()), anchor, t[0], t[1], t[2], t[3])[0];
}

}  // namespace gdlam::model
