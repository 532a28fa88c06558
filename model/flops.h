// Analytic forward FLOPs of one frame pair (2 x multiply-adds of every matrix product and
// convolution, from the layer shapes), per module, for the model-info table (Appendix J) and
// the MFU benchmark. Element-wise work (norms, softmax, activations) is not counted.
#pragma once

#include <map>
#include <string>

#include "model/gdlam_model.h"  // GdlamModelImpl

namespace gdlam::model {

/// module name -> FLOPs for one pair through GdlamModel::Forward (both frames tokenized and
/// encoded, grouped encoder, predictor, pixel decoder for the anchor and the future frame).
std::map<std::string, double> AnalyticForwardFlops(const GdlamModelImpl& m);

}  // namespace gdlam::model
