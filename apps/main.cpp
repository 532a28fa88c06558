// gdlam: one command, one subcommand per job. A UserError is printed once and exits 1.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <exception>

#include <c10/util/Exception.h>  // c10::Error

#include "apps/commands.h"  // AddSynth, AddIngest, AddInspect, AddTokenize, AddModelInfo, AddPrecompute, AddTrain, AddEval, AddEncode, AddDiagnose, AddInverseDynamics, AddStudyTables, AddBench
#include "common/error.h"   // UserError
#include "common/host_allocator.h"  // TuneHostAllocator
#include "common/log.h"     // InitLogging

int main(int argc, char** argv) {
  gdlam::TuneHostAllocator();  // before any tensor is allocated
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
  gdlam::apps::AddPrecompute(&app);
  int exit_code = 0;
  gdlam::apps::AddTrain(&app, &level, &exit_code);
  gdlam::apps::AddEval(&app, &level, &exit_code);
  gdlam::apps::AddEncode(&app, &level, &exit_code);
  gdlam::apps::AddDiagnose(&app, &exit_code);
  gdlam::apps::AddInverseDynamics(&app, &exit_code);
  gdlam::apps::AddStudyTables(&app);
  gdlam::apps::AddBench(&app);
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
