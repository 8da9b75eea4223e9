#pragma once
// Each tools/sage/<name>.cpp registers its subcommand with a static CommandRegistrar; main()
// builds the CLI11 app from the registry in `order`, so adding a command touches no other file.
#include <CLI/CLI.hpp>

#include <functional>
#include <memory>
#include <string>
#include <vector>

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

// An option under `names` ("-o,--output") that also parses the spellings an earlier release
// used (`old_names`: "--out", or a bare word for a positional argument), kept for one release
// and left out of --help by help_formatter(), so each thing has one name users see.
template <typename T>
CLI::Option* add_option(CLI::App* cmd, const std::string& names, T& value, const std::string& help,
                        const std::vector<std::string>& old_names);
// Leaves `old_names` of `option` out of the help (add_option calls it).
void hide_names(const CLI::Option* option, const std::vector<std::string>& old_names);
// --precision float16|float32: how a written model file stores its weights (train all,
// import-official), defaulting to `half_precision`'s value; `old_flag` ("--half" for float16,
// "--full-precision" for float32) is the earlier release's spelling, kept hidden.
void add_precision_option(CLI::App* cmd, bool& half_precision, const std::string& old_flag);
// CLI11's help without the hidden names; main sets it on the app (subcommands inherit it).
std::shared_ptr<CLI::Formatter> help_formatter();

using CommandSetup = std::function<void(CLI::App& app)>;

struct CommandRegistrar {
  CommandRegistrar(int order, CommandSetup setup);
};

template <typename T>
CLI::Option* add_option(CLI::App* cmd, const std::string& names, T& value, const std::string& help,
                        const std::vector<std::string>& old_names) {
  std::string all = names;
  for (const auto& name : old_names) all += "," + name;
  CLI::Option* option = cmd->add_option(all, value, help);
  hide_names(option, old_names);
  return option;
}

}  // namespace sage::cli
