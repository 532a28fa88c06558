// Evaluation subcommands (DESIGN 8): eval (a checkpoint, or another system's codes, into the
// paper's tables) and encode (latent actions for downstream pretraining).
#include "apps/commands.h"
#include "eval/diagnose.h"  // RunDiagnose
#include "eval/inverse_dynamics.h"  // RunInverseDynamics
#include "eval/runner.h"    // RunEval, RunEncode
#include "eval/study_tables.h"  // WriteStudyTables

#include <cstdio>

namespace gdlam::apps {

void AddEval(CLI::App* app, const std::string* level, int* exit_code) {
  auto* cmd = app->add_subcommand("eval", "score a checkpoint (or a codes file) with the paper's metrics: report.json, "
                                          "report.md, pictures");
  auto a = std::make_shared<eval::EvalArgs>();
  auto cfg = std::make_shared<ConfigArgs>();
  cfg->Add(cmd, false);
  cmd->add_option("--checkpoint", a->checkpoint, "checkpoint directory, run directory (newest good) or a run's latest");
  cmd->add_option("--data", a->sources, "held-out episodes (ID) for --checkpoint; several (one per mixture source): a "
                  "report each, and sources.md side by side")
      ->expected(1)
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  cmd->add_option("--ood", a->ood, "out-of-distribution episodes (linear probe ID -> OOD)");
  cmd->add_option("--weights", a->weights, "tokenizer model.safetensors the run trained with");
  cmd->add_option("--codes", a->codes, "codes [N, C] from another system (.h5, .npy or headerless CSV)");
  cmd->add_option("--factors", a->factors, "factors or actions [N, K] for --codes (.h5, .npy or CSV)");
  cmd->add_option("--codes-key", a->codes_key, "HDF5 dataset of --codes (default: its only 2-D dataset)");
  cmd->add_option("--factors-key", a->factors_key, "HDF5 dataset of --factors (default: its only 2-D dataset)");
  cmd->add_option("--groups", a->groups, "partition of the C code units, e.g. 32,32,32,32 (default: one group)");
  cmd->add_option("--name", a->name, "model name in the tables");
  cmd->add_option("--device", a->device, "where the checkpoint's model computes: auto (a GPU where there is one), cpu, "
                  "cuda or cuda:N (under mpirun, each rank its local GPU); the estimators run on the CPU")
      ->capture_default_str();
  cmd->add_option("--out", a->out, "report directory")->required();
  cmd->callback([=] {
    if (a->sources.size() == 1) a->data = a->sources[0], a->sources.clear();
    a->config_path = cfg->path;
    a->overrides = cfg->overrides;
    *exit_code = eval::RunEval(*a);
  });
}

void AddEncode(CLI::App* app, const std::string* level, int* exit_code) {
  auto* cmd = app->add_subcommand("encode", "export every pair's group latents (HDF5) for world-model / VLA pretraining");
  auto a = std::make_shared<eval::EncodeArgs>();
  cmd->add_option("--checkpoint", a->checkpoint, "checkpoint directory, run directory (newest good) or a run's latest")
      ->required();
  cmd->add_option("--data", a->data, "episodes to encode")->required();
  cmd->add_option("--out", a->out, "output .h5 (layout: README, \"Exporting latent actions\")")->required();
  cmd->add_option("--weights", a->weights, "tokenizer model.safetensors the run trained with");
  cmd->add_option("--batch-size", a->batch_size, "pairs per forward (default eval.batch_size)")->check(CLI::PositiveNumber);
  cmd->add_option("--device", a->device, "auto (a GPU where there is one), cpu, cuda or cuda:N")->capture_default_str();
  cmd->add_option("--set", a->overrides, "override a config field (repeatable)")
      ->expected(1)
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  cmd->callback([=] {
    *exit_code = eval::RunEncode(*a);
  });
}

void AddDiagnose(CLI::App* app, int* exit_code) {
  auto* cmd = app->add_subcommand("diagnose", "does a checkpoint use its latent action? prediction error against copying "
                                              "the current frame and against the true future, with its own code and another "
                                              "pair's");
  auto a = std::make_shared<eval::DiagnoseArgs>();
  cmd->add_option("--checkpoint", a->checkpoint, "checkpoint directory, run directory (newest good) or a run's latest")
      ->required();
  cmd->add_option("--data", a->data, "episodes to measure on")->required();
  cmd->add_option("--weights", a->weights, "tokenizer model.safetensors the run trained with");
  cmd->add_option("--out", a->out, "also write the numbers as JSON to this file");
  cmd->add_option("--pairs", a->pairs, "pairs measured")->capture_default_str()->check(CLI::Range(2, 100000000));
  cmd->add_option("--batch-size", a->batch_size, "pairs per forward (default eval.batch_size)")->check(CLI::Range(2, 1 << 20));
  cmd->add_option("--device", a->device, "auto (a GPU where there is one), cpu, cuda or cuda:N")->capture_default_str();
  cmd->add_option("--set", a->overrides, "override a config field (repeatable)")
      ->expected(1)
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  cmd->callback([=] { *exit_code = eval::RunDiagnose(*a); });
}

void AddInverseDynamics(CLI::App* app, int* exit_code) {
  auto* cmd = app->add_subcommand("inverse-dynamics", "the supervised ceiling: a CNN trained on frame pairs with their "
                                                      "true actions, its held-out NMSE per action dimension (how much of "
                                                      "the action the frames show)");
  auto a = std::make_shared<eval::InverseDynamicsArgs>();
  auto cfg = std::make_shared<ConfigArgs>();
  cfg->Add(cmd, false);
  auto* data = cmd->add_option("--data", a->data, "training episodes (with actions)");
  cmd->add_option("--held-out", a->held_out, "held-out episodes it is scored on (with actions)")->required();
  cmd->add_option("--out", a->out, "also write the numbers as JSON to this file");
  cmd->add_option("--state", a->state, "the fit's state file, written at every validation: a rerun with it goes on "
                                       "from there (bit for bit); removed when the fit ends");
  cmd->add_option("--stop-at-step", a->stop_at_step, "stop after this step with the state written (needs --state; "
                                                     "a fit that early stopping ends at that step is done instead)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--save-net", a->save_net, "also write the fitted network to this file, to score other held-out "
                                             "episodes with --net later");
  auto* net = cmd->add_option("--net", a->net, "score this saved network (--save-net) on --held-out instead of "
                                               "fitting one; --set may change eval.seed, eval.threads and "
                                               "eval.inverse_dynamics.test_pairs");
  net->excludes(data);
  cmd->callback([=] {
    a->config_path = cfg->path;
    a->overrides = cfg->overrides;
    if (a->net.empty() && a->data.empty()) throw CLI::RequiredError("--data (or --net)");
    *exit_code = eval::RunInverseDynamics(*a);
  });
}

void AddStudyTables(CLI::App* app) {
  auto* cmd = app->add_subcommand("study-tables", "the study's tables (docs/results.md) from saved reports "
                                                  "<dir>/<variant>/seed<k>/report.json");
  auto dir = std::make_shared<std::string>("docs/study");
  auto out = std::make_shared<std::string>();
  cmd->add_option("--dir", *dir, "the study's report directory")->capture_default_str();
  cmd->add_option("--out", *out, "markdown file to write")->required();
  cmd->callback([=] {
    const int n = eval::WriteStudyTables(*dir, *out);
    std::printf("study-tables: %d report(s) from %s -> %s\n", n, dir->c_str(), out->c_str());
  });
}

}  // namespace gdlam::apps
