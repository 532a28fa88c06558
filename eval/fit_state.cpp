#include "eval/fit_state.h"

#include <filesystem>
#include <sstream>

#include "common/atomic_file.h"  // WriteFileAtomic
#include "common/error.h"        // UserError

namespace gdlam::eval {

namespace {

torch::Tensor Bytes(const std::string& s) {
  return torch::from_blob(const_cast<char*>(s.data()), {int64_t(s.size())}, torch::kUInt8).clone();
}
std::string FromBytes(const torch::Tensor& t) {
  const auto c = t.contiguous();
  return std::string(static_cast<const char*>(c.data_ptr()), size_t(c.numel()));
}

// Integers as int64 tensors and doubles as float64: every bit of each kept.
torch::Tensor I(int64_t v) { return torch::tensor(v, torch::kLong); }
torch::Tensor D(double v) { return torch::tensor(v, torch::kDouble); }

}  // namespace

void SaveFitState(const std::string& path, const std::string& key, const FitState& s,
                  const std::vector<torch::Tensor>& params, const std::vector<torch::Tensor>& best,
                  const torch::optim::Optimizer& opt) {
  torch::serialize::OutputArchive ar;
  ar.write("key", Bytes(key));
  ar.write("step", I(s.step)), ar.write("pos", I(s.pos)), ar.write("best_step", I(s.best_step));
  ar.write("bad", I(s.bad)), ar.write("best_val", D(s.best_val)), ar.write("last_val", D(s.last_val));
  ar.write("order", s.order), ar.write("rng", s.rng);
  ar.write("count", I(int64_t(params.size())));
  for (size_t i = 0; i < params.size(); ++i) {
    ar.write("param" + std::to_string(i), params[i].detach());
    ar.write("best" + std::to_string(i), best[i]);
  }
  torch::serialize::OutputArchive adam;
  opt.save(adam);
  ar.write("optimizer", adam);
  std::ostringstream bytes;
  ar.save_to(bytes);
  WriteFileAtomic(path, bytes.str());
}

bool LoadFitState(const std::string& path, const std::string& key, int64_t n_train, FitState* s,
                  const std::vector<torch::Tensor>& params, const std::vector<torch::Tensor>& best,
                  torch::optim::Optimizer* opt, torch::Generator* gen) {
  if (!std::filesystem::exists(path)) return false;
  torch::serialize::InputArchive ar;
  // A new tensor for every read: InputArchive::read into a defined tensor takes its storage (set_).
  const auto read = [&](const std::string& name) {
    torch::Tensor t;
    ar.read(name, t);
    return t;
  };
  try {
    ar.load_from(path);
    if (FromBytes(read("key")) != key)
      throw UserError(fmt::format("{}: the saved fit state is of another fit (its configuration or data differ); "
                                  "remove the file to start this one afresh",
                                  path));
    s->step = int(read("step").item<int64_t>()), s->pos = read("pos").item<int64_t>();
    s->best_step = int(read("best_step").item<int64_t>()), s->bad = int(read("bad").item<int64_t>());
    s->best_val = read("best_val").item<double>(), s->last_val = read("last_val").item<double>();
    s->order = read("order"), s->rng = read("rng");
    const bool permutation = s->order.scalar_type() == torch::kLong && s->order.dim() == 1 &&
                             s->order.numel() == n_train &&
                             std::get<0>(s->order.sort()).equal(torch::arange(n_train, torch::kLong));
    if (!permutation || s->pos < 0 || s->pos > n_train)
      throw UserError(fmt::format("{}: the saved fit state's row order is not one of this fit's {} rows", path, n_train));
    const int64_t count = read("count").item<int64_t>();
    if (count != int64_t(params.size()))
      throw UserError(fmt::format("{}: the saved fit state has {} weight tensors, this fit {}", path, count,
                                  params.size()));
    torch::NoGradGuard no_grad;
    for (size_t i = 0; i < params.size(); ++i) {
      for (const auto& [name, into] : {std::pair{"param", params[i]}, std::pair{"best", best[i]}}) {
        const auto t = read(name + std::to_string(i));
        if (!t.sizes().equals(into.sizes()))
          throw UserError(fmt::format("{}: the saved weight {} has shape {}, this fit's {}", path, i,
                                      fmt::join(t.sizes(), "x"), fmt::join(into.sizes(), "x")));
        into.copy_(t);
      }
    }
    torch::serialize::InputArchive adam;
    ar.read("optimizer", adam);
    opt->load(adam);
    gen->set_state(s->rng);
  } catch (const UserError&) {
    throw;
  } catch (const std::exception& e) {
    throw UserError(fmt::format("{}: cannot read the saved fit state ({}); remove the file to start afresh", path,
                                std::string(e.what()).substr(0, 200)));
  }
  return true;
}

}  // namespace gdlam::eval
