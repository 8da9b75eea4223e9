#pragma once
// Each tools/sage/<name>.cpp registers its subcommand with a static CommandRegistrar; main()
// builds the CLI11 app from the registry in `order`, so adding a command touches no other file.
#include <CLI/CLI.hpp>

#include <functional>
#include <string>

namespace sage::cli {

// Options every subcommand shares (set by main before the callback runs).
struct GlobalOptions {
  int threads = 0;  // 0 = all cores
  bool quiet = false;
};
GlobalOptions& global_options();

// Rejects NaN, infinities and trailing text, which CLI11's range checks let through; combine
// it with them: ->check(finite_number() & CLI::NonNegativeNumber).
CLI::Validator finite_number();

using CommandSetup = std::function<void(CLI::App& app)>;

struct CommandRegistrar {
  CommandRegistrar(int order, CommandSetup setup);
};

}  // namespace sage::cli
