// gdlam: one command, one subcommand per job. A UserError is printed once and exits 1.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <cstdlib>
#include <exception>

#include <c10/util/Exception.h>  // c10::Error

#include <unistd.h>  // execv

#include "apps/commands.h"  // AddSynth, AddIngest, AddInspect, AddTokenize, AddModelInfo, AddTrain, AddEval, AddEncode
#include "common/error.h"   // UserError
#include "common/log.h"     // InitLogging

namespace {

// OpenMP threads that wait by spinning make two jobs sharing the cores 4x slower each instead of
// 2x (bench/bench_threads.sh, issue 9). libgomp reads OMP_WAIT_POLICY once, when it is loaded,
// so the one way to default it to PASSIVE is to start again with it set. Any value already in
// the environment is respected (OMP_WAIT_POLICY=ACTIVE on a dedicated node; an empty value
// gives libgomp's own default).
void DefaultToPassiveWait(char** argv) {
  if (std::getenv("OMP_WAIT_POLICY")) return;
  ::setenv("OMP_WAIT_POLICY", "PASSIVE", 1);
  ::execv("/proc/self/exe", argv);  // returns only if it failed: then go on as we are
}

}  // namespace

int main(int argc, char** argv) {
  DefaultToPassiveWait(argv);
  CLI::App app{"gdlam: train, evaluate and export GDLAM latent action models"};
  app.require_subcommand(1);
  app.fallthrough();  // --log-level also after the subcommand
  std::string level = "info";
  app.add_option("--log-level", level, "trace, debug, info, warn, error or off")->capture_default_str();
  app.parse_complete_callback([&] { gdlam::InitLogging(level); });
  gdlam::apps::AddSynth(&app);
  gdlam::apps::AddIngest(&app);
  gdlam::apps::AddInspect(&app);
  gdlam::apps::AddTokenize(&app);
  gdlam::apps::AddModelInfo(&app);
  int exit_code = 0;
  gdlam::apps::AddTrain(&app, &level, &exit_code);
  gdlam::apps::AddEval(&app, &level, &exit_code);
  gdlam::apps::AddEncode(&app, &level, &exit_code);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const gdlam::UserError& e) {
    std::fprintf(stderr, "gdlam: error: %s\n", e.what());
    return 1;
  } catch (const c10::Error& e) {
    // A LibTorch failure is a bug of ours, not a user mistake: one line, without its backtrace.
    std::fprintf(stderr, "gdlam: internal error in LibTorch (please report it): %s\n", e.what_without_backtrace());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "gdlam: unexpected error (please report it): %s\n", e.what());
    return 2;
  }
  return exit_code;
}
