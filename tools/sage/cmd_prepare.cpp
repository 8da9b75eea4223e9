// sage prepare amass|bvh: motion capture to SAGE-ready sequences (src/data/prepare.h).
#include <cstdio>
#include <functional>
#include <memory>

#include "command.h"
#include "data/prepare.h"
#include "sage/error.h"

namespace {

void add_common_options(CLI::App* cmd, sage::data::PrepareCommon& c) {
  sage::cli::add_option(cmd, "-o,--output", c.out_dir, "Output folder (one .npz per sequence + manifest)",
                        {"--out"})
      ->required();
  cmd->add_option("--val-fraction", c.split.val_fraction, "Share of files (or groups) for validation")
      ->check(sage::cli::finite_number() & CLI::Range(0.0, 1.0));
  cmd->add_option("--test-fraction", c.split.test_fraction, "Share of files (or groups) for test")
      ->check(sage::cli::finite_number() & CLI::Range(0.0, 1.0));
  cmd->add_option("--seed", c.split.seed, "Seed of the split");
  cmd->add_option("--group-regex", c.split.group_regex,
                  "Files whose first capture group is equal share a split (e.g. a style)");
  cmd->add_option_function<std::string>(
      "--holdout-regex", [&c](const std::string& regex) { c.split.rules.emplace_back("validation", regex); },
      "Files matching this go to validation (e.g. one whole style); same as --split "
      "validation=REGEX");
  cmd->add_option_function<std::vector<std::string>>(
         "--split",
         [&c](const std::vector<std::string>& rules) {
           for (const auto& rule : rules) {
             const auto eq = rule.find('=');
             if (eq == std::string::npos)
               throw CLI::ValidationError("--split", "expected NAME=REGEX, got '" + rule + "'");
             c.split.rules.emplace_back(rule.substr(0, eq), rule.substr(eq + 1));
           }
         },
         "NAME=REGEX: files matching REGEX go to split NAME, before the fractions (repeatable; "
         "the first matching rule wins), e.g. --split content=raise-up- --split "
         "validation=_elderly_")
      ->allow_extra_args(false);
  cmd->add_option("--manifest", c.manifest_name, "Manifest file name inside --output")->capture_default_str();
  cmd->add_flag("--force", c.force, "Rewrite outputs even when up to date");
}

void run(const std::function<sage::data::PrepareReport()>& prepare, sage::data::PrepareCommon& common) {
  const auto& global = sage::cli::global_options();
  common.threads = global.threads;
  common.quiet = global.quiet;
  auto report = prepare();
  std::fputs(report.summary().c_str(), stdout);
  if (report.sequences == 0)
    sage::fail(common.out_dir,
               "no sequence written: every input was skipped (reasons above); no manifest written");
}

sage::cli::CommandRegistrar register_prepare(20, [](CLI::App& app) {
  auto* prepare =
      app.add_subcommand("prepare", "Motion capture (AMASS npz, BVH) to SAGE-ready 60 fps sequences");
  prepare->require_subcommand(1);

  auto amass_common = std::make_shared<sage::data::PrepareCommon>();
  auto amass = std::make_shared<sage::data::AmassOptions>();
  auto* a = prepare->add_subcommand("amass", "AMASS motion npz files");
  a->add_option("--body-model", amass->body_model, "SMPL-H male model.npz")->required();
  a->add_option("--root", amass->root, "AMASS folder")->required();
  a->add_option("--splits", amass->splits_dir,
                "Folder of <dataset>_train.txt / _test.txt lists (protocol 1)");
  a->add_option("--protocol", amass->protocol,
                "1: the --splits lists; 2: train 12 datasets, test HumanEva + Transitions; "
                "3: random 90/10")
      ->check(CLI::Range(1, 3));
  add_common_options(a, *amass_common);
  a->callback([a, amass, amass_common] {
    // A protocol fixes the test set; validation is only carved from its train part on request.
    if (amass->protocol && a->count("--val-fraction") == 0) amass_common->split.val_fraction = 0;
    run([&] { return sage::data::prepare_amass(*amass, *amass_common); }, *amass_common);
  });

  auto bvh_common = std::make_shared<sage::data::PrepareCommon>();
  auto bvh = std::make_shared<sage::data::BvhOptions>();
  auto* b = prepare->add_subcommand("bvh", "BVH files (.bvh, .bvh.gz), any naming with --map");
  sage::cli::add_option(b, "-i,--input", bvh->inputs, "BVH files or folders", {"--in"})
      ->required()
      ->expected(1, -1);
  b->add_option("--map", bvh->map_path, "JSON joint map: SMPL joint name -> source joint name");
  b->add_option("--scale", bvh->scale, "Metres per file unit (default: from skeleton height)")
      ->check(sage::cli::finite_number() & CLI::Range(1e-6, 1e3));
  add_common_options(b, *bvh_common);
  b->callback(
      [bvh, bvh_common] { run([&] { return sage::data::prepare_bvh(*bvh, *bvh_common); }, *bvh_common); });
});

}  // namespace
