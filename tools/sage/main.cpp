// sage: stratified full-body avatar generation from three tracked points.
#include <algorithm>
#include <cstdio>
#include <vector>

#include "command.h"
#include "model/torch_runtime.h"
#include "sage/error.h"

namespace sage::cli {

GlobalOptions& global_options() {
  static GlobalOptions opts;
  return opts;
}

namespace {
std::vector<std::pair<int, CommandSetup>>& registry() {
  static std::vector<std::pair<int, CommandSetup>> commands;
  return commands;
}
}  // namespace

CommandRegistrar::CommandRegistrar(int order, CommandSetup setup) {
  registry().emplace_back(order, std::move(setup));
}

}  // namespace sage::cli

int main(int argc, char** argv) {
  using namespace sage::cli;
  CLI::App app{"sage: full-body avatar motion from headset and controller poses (SAGE, CVPR 2024)"};
  app.set_version_flag("-V,--version", SAGE_VERSION);
  app.formatter(help_formatter());
  app.require_subcommand(1);
  auto& opts = global_options();
  app.add_option("-j,--threads", opts.threads, "CPU threads (default: all cores)")
      ->check(CLI::NonNegativeNumber);
  app.add_flag("-q,--quiet", opts.quiet, "Less output");
  app.parse_complete_callback([&] { sage::configure_threads(opts.threads); });

  auto commands = registry();
  std::stable_sort(commands.begin(), commands.end(),
                   [](const auto& a, const auto& b) { return a.first < b.first; });
  for (auto& [order, setup] : commands) setup(app);

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const sage::Error& e) {
    std::fprintf(stderr, "sage: error: %s\n", e.what());
    return 1;
  } catch (const c10::Error& e) {
    std::fprintf(stderr, "sage: error: %s\n", e.what_without_backtrace());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "sage: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
