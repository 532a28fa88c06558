#include "model/weight_decay.h"

#include <map>

namespace gdlam::model {

std::vector<std::pair<std::string, bool>> DecayedParameters(torch::nn::Module& model, bool decay_all) {
  std::map<std::string, bool> decayed;
  for (const auto& item : model.named_modules()) {
    const auto& module = *item.value();
    const bool dense = dynamic_cast<const torch::nn::LinearImpl*>(&module) != nullptr ||
                       dynamic_cast<const torch::nn::Conv2dImpl*>(&module) != nullptr;
    for (const auto& p : module.named_parameters(/*recurse=*/false)) {
      const std::string name = item.key().empty() ? p.key() : item.key() + "." + p.key();
      // A Linear's or conv's weight, or one of our batched [N, in, out] weights; the batched
      // biases are [N, out] and the embeddings and queries [rows, width].
      decayed[name] = decay_all || (dense ? p.key() == "weight" : p.value().dim() >= 3);
    }
  }
  std::vector<std::pair<std::string, bool>> out;
  for (const auto& p : model.named_parameters())
    if (p.value().requires_grad()) out.emplace_back(p.key(), decayed.at(p.key()));
  return out;
}

}  // namespace gdlam::model
