// sage view: one self-contained HTML page (three.js inside) that plays prepared sequences,
// predictions and BVH files together, with orbit camera, timeline, play/pause and speed.
#include <cstdio>
#include <filesystem>

#include "command.h"
#include "core/files.h"
#include "render/viewer.h"

namespace {

struct ViewArgs {
  std::vector<std::string> files;
  std::string gt, out, layout = "overlay", title;
};

void run(const ViewArgs& args) {
  std::vector<std::string> inputs = args.files;
  inputs.push_back(args.gt);
  sage::require_not_an_input(args.out, inputs, "--output");
  auto motions = sage::render::load_motions(args.files, args.gt);
  sage::render::ViewerOptions options;
  options.layout = args.layout == "side" ? sage::render::Layout::kSide : sage::render::Layout::kOverlay;
  options.title =
      args.title.empty()
          ? "sage view: " +
                std::filesystem::path(args.gt.empty() ? args.files.front() : args.gt).filename().string()
          : args.title;
  sage::render::write_viewer(args.out, motions, options);
  if (!sage::cli::global_options().quiet) std::printf("wrote %s\n", args.out.c_str());
}

sage::cli::CommandRegistrar register_view(71, [](CLI::App& app) {
  auto args = std::make_shared<ViewArgs>();
  auto* cmd = app.add_subcommand(
      "view",
      "Write one self-contained HTML page that plays motions together (orbit camera, timeline, "
      "play/pause, speed); a prediction follows the prepared sequence it belongs to");
  cmd->add_option("files", args->files,
                  "prepared sequences .npz, predictions .npy/.npz (after their sequence), .bvh")
      ->required();
  cmd->add_option("--gt", args->gt, "prepared sequence for the predictions (shown first)");
  sage::cli::add_option(cmd, "-o,--output", args->out, "output .html", {"--out"})->required();
  cmd->add_option("--layout", args->layout, "initial layout: overlay or side")
      ->check(CLI::IsMember({"side", "overlay"}))
      ->capture_default_str();
  cmd->add_option("--title", args->title, "page title");
  cmd->callback([args] { run(*args); });
});

}  // namespace
