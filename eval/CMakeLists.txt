# Evaluation (DESIGN 8): label-free disentanglement metrics, MI estimators, probes, causal
# protocols, fidelity, reports and pictures; and the latent-action export of `gdlam encode`.
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(MPI REQUIRED COMPONENTS C)
find_library(XGBOOST_LIB xgboost REQUIRED)
find_path(NANOFLANN_INCLUDE nanoflann.hpp REQUIRED)
file(GLOB GDLAM_EVAL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
gdlam_library(gdlam_eval
  SOURCES ${GDLAM_EVAL_SOURCES}
  DEPS gdlam_model gdlam_data gdlam_checkpoints gdlam_common gdlam_proto Eigen3::Eigen ${XGBOOST_LIB} MPI::MPI_C
       gdlam_opencv nlohmann_json::nlohmann_json)
target_include_directories(gdlam_eval SYSTEM PUBLIC ${NANOFLANN_INCLUDE})
gdlam_use_torch(gdlam_eval)
