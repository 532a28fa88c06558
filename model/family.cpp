#include "model/family.h"

#include "common/error.h"        // GDLAM_CHECK
#include "model/dreamdojo_lam.h" // DreamdojoLam
#include "model/gdlam_model.h"   // GdlamModel
#include "model/lapa_lam.h"      // LapaLam
#include "model/moto_lam.h"      // MotoLam
#include "model/univla_lam.h"    // UnivlaLam

namespace gdlam::model {

LatentActionModelPtr BuildModel(const pb::Config& cfg, const std::string& weights) {
  switch (cfg.model().family()) {
    case pb::ModelConfig::GDLAM: return GdlamModel(cfg, weights).ptr();
    case pb::ModelConfig::UNIVLA: return UnivlaLam(cfg, weights).ptr();
    case pb::ModelConfig::DREAMDOJO: return DreamdojoLam(cfg, weights).ptr();
    case pb::ModelConfig::MOTO: return MotoLam(cfg, weights).ptr();
    case pb::ModelConfig::LAPA: return LapaLam(cfg, weights).ptr();
    default: break;
  }
  GDLAM_CHECK(false, "model.family = {}: no such model family", int(cfg.model().family()));
  return nullptr;
}

}  // namespace gdlam::model
