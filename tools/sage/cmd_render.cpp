// sage render: a still PNG or an animated GIF / MP4 of a prepared sequence, a prediction beside
// its ground truth, or a BVH file, rendered in software (no display needed).
#include <cstdio>
#include <regex>

#include "command.h"
#include "core/files.h"
#include "render/render.h"
#include "sage/error.h"

namespace {

struct RenderArgs {
  std::string input, gt, pred, out;
  std::string layout = "side", size = "640x360", frames;
  int stride = 0, frame = -1;
};

void parse_size(const std::string& text, sage::render::RenderOptions& o) {
  std::smatch m;
  if (!std::regex_match(text, m, std::regex(R"((\d{1,5})[xX](\d{1,5}))")))
    sage::fail("--size", "expected WIDTHxHEIGHT such as 640x360, got '" + text + "'");
  o.width = std::stoi(m[1]);
  o.height = std::stoi(m[2]);
  if (o.width < 16 || o.height < 16 || o.width > 8192 || o.height > 8192)
    sage::fail("--size", "image size " + text + " outside 16..8192 pixels per side");
}

// "A:B" (B exclusive), "A:" or ":B".
void parse_frames(const std::string& text, sage::render::RenderOptions& o) {
  std::smatch m;
  if (!std::regex_match(text, m, std::regex(R"((\d{0,9}):(\d{0,9}))")))
    sage::fail("--frames", "expected A:B (first frame, end frame exclusive), got '" + text + "'");
  if (m[1].length()) o.begin = std::stoi(m[1]);
  if (m[2].length()) o.end = std::stoi(m[2]);
}

void run(const RenderArgs& args) {
  sage::require_not_an_input(args.out, {args.input, args.gt, args.pred}, "--output");
  sage::render::RenderOptions options;
  parse_size(args.size, options);
  if (!args.frames.empty()) parse_frames(args.frames, options);
  options.layout = args.layout == "overlay" ? sage::render::Layout::kOverlay : sage::render::Layout::kSide;
  options.stride = args.stride;
  options.frame = args.frame;
  options.progress = !sage::cli::global_options().quiet;

  std::vector<std::string> files{args.input};
  if (!args.pred.empty()) files.push_back(args.pred);
  auto motions = sage::render::load_motions(files, args.gt);
  sage::render::render_to_file(motions, args.out, options);
  if (!sage::cli::global_options().quiet) std::printf("wrote %s\n", args.out.c_str());
}

sage::cli::CommandRegistrar register_render(70, [](CLI::App& app) {
  auto args = std::make_shared<RenderArgs>();
  auto* cmd = app.add_subcommand(
      "render",
      "Render motion to PNG (one frame), GIF or MP4 (ffmpeg): a prepared sequence, a prediction "
      "with its sequence (--gt), or a BVH");
  sage::cli::add_option(cmd, "-i,--input", args->input,
                        "prepared sequence .npz, prediction .npy/.npz (with --gt), or .bvh/.bvh.gz",
                        {"input"})
      ->required();
  cmd->add_option("--gt", args->gt,
                  "ground truth drawn first: the prepared sequence of a prediction, or a motion file");
  sage::cli::add_option(cmd, "--prediction", args->pred, "a prediction .npy/.npz for the --input sequence",
                        {"--pred"});
  sage::cli::add_option(cmd, "-o,--output", args->out, "output .png, .gif or .mp4", {"--out"})->required();
  cmd->add_option("--layout", args->layout, "side (one panel per motion) or overlay")
      ->check(CLI::IsMember({"side", "overlay"}))
      ->capture_default_str();
  cmd->add_option("--size", args->size, "image size WIDTHxHEIGHT")->capture_default_str();
  cmd->add_option("--frames", args->frames, "frame range A:B of the first motion (B exclusive)");
  cmd->add_option("--stride", args->stride,
                  "render every N-th frame (default: GIF 20-30 fps, MP4 every frame)")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--frame", args->frame, "PNG: the frame to draw (default: the middle one)")
      ->check(CLI::NonNegativeNumber);
  cmd->callback([args] { run(*args); });
});

}  // namespace
