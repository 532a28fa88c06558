// Which trainable tensors AdamW decays (Table "Main hyperparameters": weight decay 1e-2; issue 9).
// The paper does not say; the convention of the codebases it builds on (timm, Hugging Face
// Trainer, nanoGPT, DiT) is followed: only the matrices that multiply an input are decayed, the
// weight of a Linear or a convolution and the batched per-group weights [N, in, out]. Biases
// (batched ones included), normalisation gains, LayerScale, embeddings and learned queries are
// not: decay pulls them toward 0 with nothing to balance it where their gradient is small, and
// the spatial gate's final bias (-4, every gate closed at the start) would drift open by itself.
#pragma once

#include <torch/torch.h>

#include <string>
#include <utility>
#include <vector>

namespace gdlam::model {

/// (name, decayed) for every trainable parameter of `model`, in named_parameters() order.
/// decay_all (train.decay_all) restores the old behaviour: every trainable tensor decays.
std::vector<std::pair<std::string, bool>> DecayedParameters(torch::nn::Module& model, bool decay_all);

}  // namespace gdlam::model
