// bench_inference: inference speed of the engine on each backend this CPU runs, the LibTorch
// modules' forward and PyTorch eager fp32 (bench/pytorch_eager.py on the reference module), from
// one run on identical random weights and inputs, for the released preset and sage-small.
// Prints a table; see README "Performance".
//
//   bench_inference [--quick] [--presets sage,sage-small] [--paths avx512-q7,avx512-bf16,avx2,generic,libtorch,eager]
//                   [--threads 2] [--no-python]
#include <ATen/Parallel.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <optional>
#include <sstream>

#include "model/torch_runtime.h"
#include "geometry/rotation.h"
#include "io/npy.h"
#include "engine/backend.h"
#include "engine/config.h"
#include "engine/stream.h"
#include "model/engine_bridge.h"
#include "model/sage_model.h"
#include "data/features.h"
#include "model/state_dict.h"
#include "sage/error.h"

namespace sm = sage::model;

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

struct Settings {
  bool quick = false, python = true;
  int threads = 2;
  std::vector<std::string> presets{"sage", "sage-small"};
  std::vector<std::string> paths{"avx512-q7", "avx512-bf16", "avx512", "avx2",
                                 "generic",   "libtorch",    "eager"};
  std::string python_exe = "/usr/bin/python3";
};

struct Sizes {
  int64_t warmup, stream_frames, batch_frames, batch_size = 64;
};

// Frames measured per preset: enough for a stable median, the whole run under ~5 minutes.
Sizes sizes_for(const sage::engine::ModelConfig& c, bool quick) {
  const bool large = c.diffusion.width >= 512;
  if (quick) return large ? Sizes{2, 8, 64} : Sizes{3, 30, 128};
  return large ? Sizes{3, 20, 128} : Sizes{5, 100, 384};
}

// Multiply-adds of one frame's useful work (the engine's: adaLN modulations excluded).
double frame_flops(const sage::engine::ModelConfig& c) {
  const double T = double(c.latent_length()), N = double(c.window), D = double(c.vqvae.latent_dim);
  const double S = double(c.sparse_joints.size());
  const auto& d = c.diffusion;
  const double W = double(d.width), hidden = double(d.mlp_ratio * d.width);
  auto block = [](double tokens, double w, double h) {
    return tokens * (4 * w * w + 2 * w * h) + 2 * tokens * tokens * w;
  };
  double macs = 0;
  for (int lower = 0; lower < 2; ++lower) {
    const double layers = double(lower ? d.lower_layers : d.upper_layers);
    macs += N * (S * d.condition_rows * 18 + d.condition_rows * 18 * W) + T * N * W + T * W * W;
    if (lower) macs += T * D * D;  // upper columns of down_dim_init
    double step = T * T * D + T * D * W + layers * block(T, W, hidden) + T * W * D;
    if (lower) step += T * D * D;
    macs += d.inference_steps * step;
  }
  const auto& e = c.decoder;
  const double w = double(e.width);
  macs += N * (S * e.condition_rows * 18 + e.condition_rows * 18 * e.condition_dim) +
          T * N * e.condition_dim + T * (e.condition_dim + 2 * D) * w +
          e.layers * block(T, w, double(e.mlp_ratio) * w) + T * 3 * w * w + N * w * w +
          N * (2 * w * w + w * (c.motion_dim() - 6) + w * 6);
  const double H = double(c.refiner.hidden), M = double(c.motion_dim());
  macs += 3 * (M * H + H * H) + (c.refiner.layers - 1) * 3 * (2 * H * H) + H * M;
  return 2 * macs;
}

double matmul_gflops(torch::ScalarType dtype, int64_t n, int reps) {
  c10::InferenceMode guard;
  torch::Tensor a = torch::randn({n, n}).to(dtype), b = torch::randn({n, n}).to(dtype);
  at::matmul(a, b);
  auto start = Clock::now();
  for (int i = 0; i < reps; ++i) at::matmul(a, b);
  return 2.0 * n * n * n * reps / seconds_since(start) / 1e9;
}

struct PathResult {
  std::string name;
  std::vector<double> frame_seconds;  // single stream, after warm-up
  double batch_fps = 0;
  bool measured = false;
};

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t i = std::min(v.size() - 1, size_t(q * double(v.size() - 1) + 0.5));
  return v[i];
}

// The sequence's windows (T, N, S, 18) as SageModelImpl::infer_unrefined builds them.
torch::Tensor windows_of(const sage::engine::ModelConfig& c, const torch::Tensor& sequence) {
  return sm::sliding_windows(sage::data::sparse_to_joint_major(sequence), c.window);
}

PathResult run_path(const std::string& name, sm::SageModel& model, const std::string& backend,
                    const torch::Tensor& stream_input, const torch::Tensor& batch_input, const Sizes& sizes,
                    torch::Tensor* batch_output) {
  PathResult r;
  r.name = name;
  sm::InferenceOptions options;
  options.backend = backend;
  options.generator = sm::make_generator(1);
  const auto& c = model->config();
  // One stream, frame by frame: the engine's (engine/stream.h), or for the modules one window,
  // its last decoder frame and the refiner with its state carried, per frame.
  std::function<void(int64_t)> push;
  std::optional<sage::engine::Stream> stream;
  const torch::Tensor frames = sage::data::sparse_to_joint_major(stream_input).contiguous();
  const torch::Tensor windows = windows_of(c, stream_input);
  std::vector<float> motion(size_t(c.motion_dim()));
  torch::Tensor hidden;
  if (backend != "libtorch") {
    sage::engine::Stream::Options stream_options;
    stream_options.init_noise_sigma = c.diffusion.init_noise_sigma;
    stream_options.seed = 1;
    stream_options.refine = model->refines(options);
    stream_options.threads = options.engine_threads();
    stream.emplace(model->engine_model(sage::engine::resolve_backend(backend, "--paths")), stream_options);
    push = [&](int64_t t) { stream->push(frames[t].data_ptr<float>(), motion.data()); };
  } else {
    push = [&](int64_t t) {
      c10::InferenceMode guard;
      torch::Tensor last = model->predict_windows(windows[t].unsqueeze(0), options).motion.select(1, -1);
      if (model->refines(options)) hidden = model->refine(last.unsqueeze(0), hidden, options).hidden;
    };
  }
  for (int64_t t = 0; t < stream_input.size(0); ++t) {
    auto start = Clock::now();
    push(t);
    if (t >= sizes.warmup) r.frame_seconds.push_back(seconds_since(start));
  }
  options.batch_size = sizes.batch_size;
  options.generator = sm::make_generator(2);
  auto start = Clock::now();
  torch::Tensor out = model->infer_sequence(batch_input, options);
  r.batch_fps = double(batch_input.size(0)) / seconds_since(start);
  if (batch_output) *batch_output = out;
  r.measured = true;
  return r;
}

std::string shell_quote(const std::string& s) { return "'" + s + "'"; }

PathResult run_eager(const Settings& settings, sm::SageModel& model, const torch::Tensor& stream_input,
                     const torch::Tensor& batch_input, const Sizes& sizes, const std::filesystem::path& dir) {
  PathResult r;
  r.name = "PyTorch eager fp32";
  const auto& c = model->config();
  std::ofstream(dir / "config.json") << sage::engine::model_config_document(c);
  std::map<std::string, torch::Tensor> weights;
  for (const auto& [key, t] : sm::named_state(*model)) weights[key] = t.detach().contiguous();
  sage::io::write_npz((dir / "weights.npz").string(), weights);
  sage::io::write_npz((dir / "inputs.npz").string(), {{"stream", windows_of(c, stream_input)},
                                                      {"batch", windows_of(c, batch_input)},
                                                      {"batch_size", torch::tensor(sizes.batch_size)},
                                                      {"warmup", torch::tensor(sizes.warmup)}});
  const std::string script = std::string(SAGE_SOURCE_DIR) + "/bench/pytorch_eager.py";
  std::string command =
      settings.python_exe + " " + shell_quote(script) + " " + shell_quote((dir / "config.json").string()) +
      " " + shell_quote((dir / "weights.npz").string()) + " " + shell_quote((dir / "inputs.npz").string()) +
      " " + std::to_string(settings.threads) + " 2>&1";
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) return r;
  std::string text;
  char buffer[4096];
  while (size_t n = fread(buffer, 1, sizeof buffer, pipe)) text.append(buffer, n);
  const int status = pclose(pipe);
  const auto brace = text.rfind("\n{") == std::string::npos ? text.find('{') : text.rfind("\n{") + 1;
  if (status != 0 || brace == std::string::npos) {
    std::fprintf(stderr, "bench_inference: PyTorch eager run failed:\n%s\n", text.c_str());
    return r;
  }
  auto json = nlohmann::json::parse(text.substr(brace));
  r.frame_seconds = json["stream_seconds"].get<std::vector<double>>();
  r.batch_fps = json["batch_frames"].get<double>() / json["batch_seconds"].get<double>();
  r.measured = true;
  return r;
}

// Mean geodesic angle (degrees) between the joint rotations of two (T, 132) 6D outputs.
double mean_rotation_difference_deg(const torch::Tensor& a, const torch::Tensor& b) {
  torch::Tensor ra = sage::geo::sixd_to_matrix(a.reshape({-1, 6}).to(torch::kDouble));
  torch::Tensor rb = sage::geo::sixd_to_matrix(b.reshape({-1, 6}).to(torch::kDouble));
  torch::Tensor trace = at::matmul(ra.transpose(-1, -2), rb).diagonal(0, -2, -1).sum(-1);
  return (at::acos(((trace - 1) / 2).clamp(-1, 1)) * (180.0 / M_PI)).mean().item<double>();
}

// Where a single-stream frame of the engine on `backend` spends its time, per stage.
void print_stage_breakdown(sm::SageModel& model, sage::engine::Backend backend,
                           const torch::Tensor& stream_input, const Sizes& sizes) {
  c10::InferenceMode guard;
  const auto& c = model->config();
  torch::Tensor windows = windows_of(c, stream_input);
  const sage::engine::Model& engine = model->engine_model(backend);
  const int threads = at::get_num_threads();
  sage::engine::StageSeconds seconds;
  double refiner = 0;
  torch::Tensor hidden;
  for (int64_t t = 0; t < windows.size(0); ++t) {
    const bool measured = t >= sizes.warmup;
    torch::Tensor start = model->initial_latent(1, 0.01);
    sage::engine::StageSeconds frame;
    sm::WindowPrediction p =
        sm::engine_predict(engine, windows[t].unsqueeze(0), start, start, nullptr, threads, &frame);
    auto clock = Clock::now();
    sm::RefinerOutput r =
        sm::engine_refine(engine.refiner(), p.motion.select(1, -1).unsqueeze(0), hidden, threads);
    hidden = r.hidden;
    if (!measured) continue;
    refiner += seconds_since(clock);
    seconds.upper += frame.upper;
    seconds.lower += frame.lower;
    seconds.decoder += frame.decoder;
  }
  const double n = double(sizes.stream_frames) / 1e3;
  std::printf(
      "  %s stream frame by stage (mean ms): upper diffusion %.2f, lower diffusion "
      "%.2f, decoder %.2f, refiner %.2f\n",
      sage::engine::backend_name(backend), seconds.upper / n, seconds.lower / n, seconds.decoder / n,
      refiner / n);
}

void bench_preset(const Settings& settings, const std::string& preset, double bf16_peak) {
  sage::engine::ModelConfig c = sage::engine::load_model_config(preset);
  const Sizes sizes = sizes_for(c, settings.quick);
  torch::manual_seed(0);
  sm::SageModel model(c);  // the modules' default (random) initialisation
  model->eval();
  int64_t params = 0;
  for (const auto& p : model->parameters()) params += p.numel();
  torch::Tensor stream_input = torch::randn({sizes.warmup + sizes.stream_frames, c.sparse_dim()});
  torch::Tensor batch_input = torch::randn({sizes.batch_frames, c.sparse_dim()});

  std::vector<PathResult> results;
  auto wanted = [&](const std::string& path) {
    return std::find(settings.paths.begin(), settings.paths.end(), path) != settings.paths.end();
  };
  // Every engine backend this CPU runs, fastest first, then the LibTorch modules' forward.
  std::vector<std::pair<std::string, torch::Tensor>> outputs;  // backend, batched output
  std::vector<sage::engine::Backend> backends = sage::engine::available_backends();
  for (auto b = backends.rbegin(); b != backends.rend(); ++b) {
    const std::string name = sage::engine::backend_name(*b);
    if (!wanted(name)) continue;
    outputs.emplace_back(name, torch::Tensor());
    results.push_back(
        run_path("engine " + name, model, name, stream_input, batch_input, sizes, &outputs.back().second));
  }
  torch::Tensor out_plain;
  if (wanted("libtorch"))
    results.push_back(
        run_path("LibTorch modules fp32", model, "libtorch", stream_input, batch_input, sizes, &out_plain));
  if (settings.python && wanted("eager")) {
    auto dir = std::filesystem::temp_directory_path() / ("fastbench_" + std::to_string(getpid()));
    std::filesystem::create_directories(dir);
    results.push_back(run_eager(settings, model, stream_input, batch_input, sizes, dir));
    std::filesystem::remove_all(dir);
  }

  const double flops = frame_flops(c);
  const PathResult* eager = nullptr;
  for (const auto& r : results)
    if (r.name.rfind("PyTorch", 0) == 0 && r.measured) eager = &r;
  std::printf(
      "\n%s: %.1f M parameters, %.2f GFLOP per frame; stream: %lld frames after %lld "
      "warm-up, batched: %lld frames in batches of %lld windows\n",
      preset.c_str(), double(params) / 1e6, flops / 1e9, (long long)sizes.stream_frames,
      (long long)sizes.warmup, (long long)sizes.batch_frames, (long long)sizes.batch_size);
  std::printf("%-20s %9s %9s %9s %10s %11s %9s %9s %10s\n", "path", "median ms", "p90 ms", "stream/s",
              "batched/s", "GFLOP/s s|b", "% bf16pk", "x eager s", "x eager b");
  for (const auto& r : results) {
    if (!r.measured) {
      std::printf("%-20s (not measured)\n", r.name.c_str());
      continue;
    }
    const double median = percentile(r.frame_seconds, 0.5), p90 = percentile(r.frame_seconds, 0.9);
    const double stream_gflops = flops / median / 1e9, batch_gflops = flops * r.batch_fps / 1e9;
    char ratio_s[32] = "-", ratio_b[32] = "-";
    if (eager) {
      std::snprintf(ratio_s, sizeof ratio_s, "%.1f", percentile(eager->frame_seconds, 0.5) / median);
      std::snprintf(ratio_b, sizeof ratio_b, "%.1f", r.batch_fps / eager->batch_fps);
    }
    char gflops[32];
    std::snprintf(gflops, sizeof gflops, "%.0f|%.0f", stream_gflops, batch_gflops);
    std::printf("%-20s %9.1f %9.1f %9.1f %10.1f %11s %4.0f|%-4.0f %9s %10s\n", r.name.c_str(), median * 1e3,
                p90 * 1e3, 1.0 / median, r.batch_fps, gflops, 100 * stream_gflops / bf16_peak,
                100 * batch_gflops / bf16_peak, ratio_s, ratio_b);
  }
  if (!outputs.empty())
    print_stage_breakdown(model, sage::engine::resolve_backend(outputs.front().first, "bench"), stream_input,
                          sizes);
  for (const auto& [name, out] : outputs) {
    if (!out.defined() || !out_plain.defined()) continue;
    std::printf(
        "  engine %s vs LibTorch on the batched outputs: max |6D diff| %.2e, mean joint "
        "rotation difference %.4f deg\n",
        name.c_str(), (out - out_plain).abs().max().item<double>(),
        mean_rotation_difference_deg(out, out_plain));
  }
}

Settings parse_args(int argc, char** argv) {
  Settings s;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) sage::fail("bench_inference", a + " needs a value");
      return argv[++i];
    };
    if (a == "--help" || a == "-h") {
      std::string backends;
      for (sage::engine::Backend b : sage::engine::registered_backends())
        backends += std::string(backends.empty() ? "" : ", ") + sage::engine::backend_name(b);
      std::printf(
          "bench_inference: single-stream latency and batched throughput of the engine's backends,\n"
          "the LibTorch modules and PyTorch eager fp32, side by side on identical weights.\n"
          "  --quick            fewer frames (a rough look)\n"
          "  --presets a,b      presets to measure (default: sage,sage-small)\n"
          "  --paths a,b        paths to measure: the engine's backends (%s; those this CPU runs),\n"
          "                     libtorch, eager (default: all)\n"
          "  --threads N        CPU threads (default: 2)\n"
          "  --python PATH      interpreter with torch for the eager reference (/usr/bin/python3)\n"
          "  --no-python        skip PyTorch eager\n",
          backends.c_str());
      std::exit(0);
    } else if (a == "--quick") {
      s.quick = true;
    } else if (a == "--no-python") {
      s.python = false;
    } else if (a == "--threads") {
      s.threads = std::stoi(value());
    } else if (a == "--python") {
      s.python_exe = value();
    } else if (a == "--presets" || a == "--paths") {
      auto& list = a == "--presets" ? s.presets : s.paths;
      list.clear();
      std::stringstream items(value());
      for (std::string p; std::getline(items, p, ',');) list.push_back(p);
    } else {
      sage::fail("bench_inference", "unknown argument '" + a +
                                        "' (expected --quick, --presets a,b, --paths a,b, --threads N, "
                                        "--python PATH, --no-python)");
    }
  }
  return s;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    Settings settings = parse_args(argc, argv);
    sage::configure_threads(settings.threads);
    std::printf("bench_inference: %d threads, %s, bf16 products %s; %s\n", at::get_num_threads(),
                sage::blas_backend().c_str(),
                sage::engine::backend_available(sage::engine::Backend::Avx512Bf16)
                    ? "on (AVX512-BF16, oneDNN)"
                    : "off",
                settings.quick ? "quick" : "full");
    const int64_t n = settings.quick ? 1024 : 2048;
    const double peak_bf16 = matmul_gflops(torch::kBFloat16, n, settings.quick ? 3 : 5);
    const double peak_fp32 = matmul_gflops(torch::kFloat, n, settings.quick ? 3 : 5);
    std::printf(
        "matrix product %lldx%lld: bf16 %.0f GFLOP/s, fp32 %.0f GFLOP/s (the %% column "
        "is against this bf16 figure)\n",
        (long long)n, (long long)n, peak_bf16, peak_fp32);
    for (const auto& preset : settings.presets) bench_preset(settings, preset, peak_bf16);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_inference: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
