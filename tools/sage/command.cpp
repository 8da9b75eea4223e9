#include "command.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <string>

namespace sage::cli {

CLI::Validator finite_number() {
  return CLI::Validator(
      [](std::string& text) -> std::string {
        try {
          size_t used = 0;
          const double value = std::stod(text, &used);
          if (used == text.size() && std::isfinite(value)) return "";
        } catch (const std::exception&) {
        }
        return "expected a finite number, got '" + text + "'";
      },
      "FINITE");
}

namespace {

// Each option's hidden spellings as written: "--out", "-o", or the bare word of a positional
// (which may equal a long name's: "input" beside "--input").
std::map<const CLI::Option*, std::vector<std::string>>& hidden_names() {
  static std::map<const CLI::Option*, std::vector<std::string>> names;
  return names;
}

bool hidden(const CLI::Option* option, const std::string& name) {
  const auto found = hidden_names().find(option);
  return found != hidden_names().end() &&
         std::find(found->second.begin(), found->second.end(), name) != found->second.end();
}

bool visible_positional(const CLI::Option* option) {
  return option->get_positional() && !hidden(option, option->get_name(true, false));
}

class HelpFormatter : public CLI::Formatter {
 public:
  std::string make_option_name(const CLI::Option* option, bool is_positional) const override {
    if (is_positional) return option->get_name(true, false);
    std::string names;
    for (const auto& name : option->get_snames())
      if (!hidden(option, "-" + name)) names += (names.empty() ? "-" : ",-") + name;
    for (const auto& name : option->get_lnames())
      if (!hidden(option, "--" + name)) names += (names.empty() ? "--" : ",--") + name;
    return names;
  }

  std::string make_positionals(const CLI::App* app) const override {
    const auto options = app->get_options(
        [](const CLI::Option* option) { return !option->get_group().empty() && visible_positional(option); });
    return options.empty() ? std::string() : make_group(get_label("Positionals"), true, options);
  }

  std::string make_usage(const CLI::App* app, std::string name) const override {
    std::string usage = get_label("Usage") + ":" + (name.empty() ? "" : " ") + name;
    if (!app->get_options([](const CLI::Option* option) { return option->nonpositional(); }).empty())
      usage += " [" + get_label("OPTIONS") + "]";
    for (const CLI::Option* option : app->get_options(visible_positional))
      usage += " " + make_option_usage(option);
    if (!app->get_subcommands(
                [](const CLI::App* sub) { return !sub->get_disabled() && !sub->get_name().empty(); })
             .empty())
      usage += app->get_require_subcommand_min() == 0 ? " [SUBCOMMAND]" : " SUBCOMMAND";
    return usage + "\n";
  }
};

}  // namespace

void hide_names(const CLI::Option* option, const std::vector<std::string>& old_names) {
  auto& names = hidden_names()[option];
  names.insert(names.end(), old_names.begin(), old_names.end());
}

void add_precision_option(CLI::App* cmd, bool& half_precision, const std::string& old_flag) {
  cmd->add_option_function<std::string>(
         "--precision", [&half_precision](const std::string& name) { half_precision = name == "float16"; },
         "Model file weights: float16 (half the size) or float32")
      ->check(CLI::IsMember({"float16", "float32"}))
      ->default_str(half_precision ? "float16" : "float32");
  const bool old_value = old_flag == "--half";
  cmd->add_flag_callback(old_flag, [&half_precision, old_value] { half_precision = old_value; })->group("");
}

std::shared_ptr<CLI::Formatter> help_formatter() { return std::make_shared<HelpFormatter>(); }

}  // namespace sage::cli
