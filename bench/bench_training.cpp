// bench_training: training steps per second of every stage of a preset (default sage-small) at
// its batch, float32 against bf16 (train.precision) against PyTorch eager fp32
// (bench/pytorch_training.py on the reference modules), side by side in one run on identical
// starting weights and synthetic data of the preset's shapes. With --curves N, both precisions
// also train N steps from the same start and the loss curves are written (CSV and PNG). The
// distributed table times the same global batches on 1 rank x 2 threads against 2 local ranks
// x 1 thread (Gloo), with the all-reduce's share of a step. See README "Performance".
//
//   bench_training [--preset sage-small] [--stages a,b] [--steps 12] [--warmup 2]
//                  [--curves N --out DIR] [--threads 2] [--no-python] [--no-distributed]
#include <ATen/Parallel.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include "dist/group.h"
#include "engine/backend.h"
#include "model/torch_runtime.h"
#include "io/npy.h"
#include "engine/config.h"
#include "model/model_loading.h"
#include "model/state_dict.h"
#include "render/plot.h"
#include "sage/error.h"
#include "train/train_fixtures.h"
#include "train/trainer.h"

namespace fs = std::filesystem;
namespace st = sage::train;

namespace {

struct Settings {
  std::string preset = "sage-small";
  std::vector<std::string> stages{"vqvae-upper", "vqvae-lower",   "diffusion-upper", "diffusion-lower",
                                  "decoder",     "decoder-joint", "refiner"};
  int64_t steps = 12, warmup = 2, curves = 0;
  int threads = 2;
  bool python = true;
  std::string python_exe = "/usr/bin/python3";
  std::string out_dir = "bench-training";
  std::string work_dir;   // kept and reused when given; else a temporary folder
  std::string child_dir;  // internal: time float32 with the C library's default allocator here
  bool distributed = true;
  std::string rank_dir;  // internal: time float32 as a rank of the world the environment sets
};

// A row of the table: a stage at one phase (the decoder's joint fine-tuning is its own row).
struct Row {
  std::string name;
  st::Stage stage;
  bool joint = false;  // the decoder's phase through both reverse chains
};

Row row_of(const std::string& name) {
  static const std::map<std::string, Row> rows = {
      {"vqvae-upper", {"vqvae-upper", st::Stage::VqvaeUpper}},
      {"vqvae-lower", {"vqvae-lower", st::Stage::VqvaeLower}},
      {"diffusion-upper", {"diffusion-upper", st::Stage::DiffusionUpper}},
      {"diffusion-lower", {"diffusion-lower", st::Stage::DiffusionLower}},
      {"decoder", {"decoder", st::Stage::Decoder}},
      {"decoder-joint", {"decoder-joint", st::Stage::Decoder, true}},
      {"refiner", {"refiner", st::Stage::Refiner}}};
  auto it = rows.find(name);
  if (it == rows.end())
    sage::fail("--stages", "unknown stage '" + name +
                               "' (expected vqvae-upper, vqvae-lower, diffusion-upper, "
                               "diffusion-lower, decoder, decoder-joint, refiner)");
  return it->second;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

std::string shell_quote(const std::string& s) { return "'" + s + "'"; }

// The prepared run in `dir` (prepare_run).
st::RunOptions run_options(const fs::path& dir) {
  st::RunOptions options;
  options.run_dir = (dir / "run").string();
  options.data_dir = (dir / "data").string();
  options.config = (dir / "preset.json").string();
  options.quiet = true;
  options.half_precision = false;
  options.resume = true;  // the refiner's cached pipeline outputs are reused
  return options;
}

// The run every measurement starts from: synthetic data and every stage's initial weights
// (each stage "trained" for 0 epochs), so that each stage finds the earlier ones.
st::RunOptions prepare_run(const Settings& settings, const fs::path& dir) {
  // 8 training sequences of 520 frames: crops of the refiner's full 500 frames; many windows
  // drawn per sequence, so that every draw fills several batches of the preset's size.
  sage::test::write_training_data((dir / "data").string(), 8, 1, 520);
  nlohmann::json preset = sage::engine::load_preset_document(settings.preset);
  for (const char* stage : {"vqvae", "diffusion_upper", "diffusion_lower", "decoder"})
    preset["train"][stage]["windows_per_sequence"] = 128;
  preset["train"]["refiner"]["crops_per_sequence"] = 4;
  preset["train"]["validation"] = {{"windows", 64}, {"sequences", 1}, {"batch_size", 64}};
  std::ofstream(dir / "preset.json") << preset.dump(1);
  st::RunOptions options = run_options(dir);
  options.resume = false;
  for (const char* stage : {"vqvae", "diffusion_upper", "diffusion_lower", "decoder", "refiner"})
    options.overrides.push_back(std::string(stage) + ".epochs=0");
  st::train_all(options);
  return run_options(dir);
}

int64_t joint_epoch(const st::RunOptions& options) {
  std::ifstream in(fs::path(options.run_dir) / "config.json");
  return nlohmann::json::parse(in)["train"]["decoder"]["decoder_only_epochs"].get<int64_t>();
}

st::StepTimes time_stage(const st::RunOptions& base, const Row& row, const std::string& precision,
                         int64_t warmup, int64_t steps) {
  st::RunOptions options = base;
  options.overrides = {"precision=" + precision};
  return st::time_training_steps(row.stage, options, row.joint ? joint_epoch(base) : 0, warmup, steps);
}

std::string rows_argument(const std::vector<Row>& rows) {
  std::string names;
  for (const auto& r : rows) names += (names.empty() ? "" : ",") + r.name;
  return names;
}

// Runs `command`; the last JSON object it prints, row -> seconds (empty when it failed).
std::map<std::string, double> row_seconds_from(const std::string& command, const char* what) {
  std::map<std::string, double> out;
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) return out;
  std::string text;
  char buffer[4096];
  while (size_t n = fread(buffer, 1, sizeof buffer, pipe)) text.append(buffer, n);
  const int status = pclose(pipe);
  const auto brace = text.rfind('{');
  if (status != 0 || brace == std::string::npos) {
    std::fprintf(stderr, "bench_training: %s failed:\n%s\n", what, text.c_str());
    return out;
  }
  const nlohmann::json times = nlohmann::json::parse(text.substr(brace));
  for (auto it = times.begin(); it != times.end(); ++it)
    out[it.key()] =
        it.value().is_array() ? median(it.value().get<std::vector<double>>()) : it.value().get<double>();
  return out;
}

// Float32 with the C library's default allocator settings (as `sage train` ran before
// keep_freed_memory): this program again, in a process of its own, on the same run.
std::map<std::string, double> run_default_allocator(const Settings& settings, const std::vector<Row>& rows,
                                                    const fs::path& dir) {
  // Resolved here: inside popen's shell /proc/self/exe would be the shell.
  const std::string self = fs::read_symlink("/proc/self/exe").string();
  const std::string command = shell_quote(self) + " --child " + shell_quote(dir.string()) + " --stages " +
                              rows_argument(rows) + " --steps " + std::to_string(settings.steps) +
                              " --warmup " + std::to_string(settings.warmup) + " --threads " +
                              std::to_string(settings.threads) + " 2>&1";
  return row_seconds_from(command, "the default-allocator run");
}

// 2 local ranks x 1 thread on the run in `dir` (this program again, a process a rank): rank 0's
// seconds per step of each row, and under "<row> all-reduce" the all-reduce's share of them.
std::map<std::string, double> run_two_ranks(const Settings& settings, const std::vector<Row>& rows,
                                            const fs::path& dir) {
  const std::string self = fs::read_symlink("/proc/self/exe").string();
  const std::string port = std::to_string(sage::dist::free_port());
  auto rank = [&](int r) {
    return "env RANK=" + std::to_string(r) + " WORLD_SIZE=2 LOCAL_RANK=" + std::to_string(r) +
           " LOCAL_WORLD_SIZE=2 MASTER_ADDR=127.0.0.1 MASTER_PORT=" + port + " " + shell_quote(self) +
           " --rank-child " + shell_quote(dir.string()) + " --threads 1 --stages " + rows_argument(rows) +
           " --steps " + std::to_string(settings.steps) + " --warmup " + std::to_string(settings.warmup);
  };
  return row_seconds_from("(" + rank(1) + " > /dev/null 2>&1 &) ; " + rank(0) + " 2>&1; wait",
                          "the 2-rank run");
}

// PyTorch eager fp32 seconds per step of each row, from bench/pytorch_training.py on the run's
// initial weights; empty when it could not run.
std::map<std::string, double> run_eager(const Settings& settings, const st::RunOptions& options,
                                        const std::vector<Row>& rows, const fs::path& dir) {
  auto model = sage::model::load_sage_model((fs::path(options.run_dir) / "model.sage").string(), torch::kCPU);
  std::map<std::string, torch::Tensor> weights;
  for (const auto& [key, t] : sage::model::named_state(*model)) weights[key] = t.detach().contiguous();
  sage::io::write_npz((dir / "weights.npz").string(), weights);
  const std::string names = rows_argument(rows);
  const std::string script = std::string(SAGE_SOURCE_DIR) + "/bench/pytorch_training.py";
  const std::string command = settings.python_exe + " " + shell_quote(script) + " " +
                              shell_quote((fs::path(options.run_dir) / "config.json").string()) + " " +
                              shell_quote((dir / "weights.npz").string()) + " " + names + " " +
                              std::to_string(settings.warmup) + " " + std::to_string(settings.steps) + " " +
                              std::to_string(settings.threads) + " 2>&1";
  return row_seconds_from(command, "the PyTorch eager run");
}

// Both precisions train `steps` steps from the same start: the curves, and how far apart
// their last quarter's mean losses are.
void compare_curves(const Settings& settings, const st::RunOptions& options, const Row& row) {
  st::StepTimes fp32 = time_stage(options, row, "fp32", 0, settings.curves);
  st::StepTimes bf16 = time_stage(options, row, "bf16", 0, settings.curves);
  fs::create_directories(settings.out_dir);
  const std::string base = (fs::path(settings.out_dir) / (row.name + "-loss")).string();
  std::ofstream csv(base + ".csv");
  csv << "step,fp32,bf16\n";
  sage::render::Series a{"float32", {}, {}}, b{"bf16", {}, {}};
  for (size_t i = 0; i < fp32.losses.size(); ++i) {
    csv << i + 1 << "," << fp32.losses[i] << "," << bf16.losses[i] << "\n";
    a.x.push_back(double(i + 1));
    a.y.push_back(fp32.losses[i]);
    b.x.push_back(double(i + 1));
    b.y.push_back(bf16.losses[i]);
  }
  csv.close();
  sage::render::PlotOptions plot;
  plot.title = settings.preset + " " + row.name + ": training loss, float32 and bf16";
  plot.x_label = "step";
  plot.y_label = "total loss";
  plot.log_y = true;
  sage::render::plot_curves({a, b}, base + ".png", plot);
  const size_t n = fp32.losses.size(), tail = std::max<size_t>(1, n / 4);
  double mean_a = 0, mean_b = 0;
  for (size_t i = n - tail; i < n; ++i) {
    mean_a += fp32.losses[i] / double(tail);
    mean_b += bf16.losses[i] / double(tail);
  }
  std::printf("  %-16s loss over the last %zu of %zu steps: fp32 %.5g, bf16 %.5g (%+.1f%%); %s.png\n",
              row.name.c_str(), tail, n, mean_a, mean_b, 100 * (mean_b / mean_a - 1), base.c_str());
}

Settings parse_args(int argc, char** argv) {
  Settings s;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) sage::fail("bench_training", a + " needs a value");
      return argv[++i];
    };
    auto count = [&](int64_t min) {
      const std::string v = value();
      char* end = nullptr;
      const long long n = std::strtoll(v.c_str(), &end, 10);
      if (v.empty() || *end || n < min)
        sage::fail(a, "expected an integer >= " + std::to_string(min) + ", got '" + v + "'");
      return int64_t(n);
    };
    if (a == "--help" || a == "-h") {
      std::printf(
          "bench_training: training steps per second of each stage at the preset's batch,\n"
          "float32 against bf16 against PyTorch eager fp32, on identical starting weights.\n"
          "  --preset NAME      preset (default: sage-small)\n"
          "  --stages a,b       rows: vqvae-upper, vqvae-lower, diffusion-upper, diffusion-lower,\n"
          "                     decoder, decoder-joint, refiner (default: all)\n"
          "  --steps N          timed steps per row and path (default: 12; the median is shown)\n"
          "  --warmup N         untimed steps first (default: 2)\n"
          "  --curves N         also train N steps in each precision from the same start and\n"
          "                     write the loss curves to --out (default: 0, none)\n"
          "  --out DIR          folder for the curves (default: bench-training)\n"
          "  --work DIR         prepare the run in DIR and keep it (reused when present)\n"
          "  --threads N        CPU threads (default: 2)\n"
          "  --python PATH      interpreter with torch for the eager reference (/usr/bin/python3)\n"
          "  --no-python        skip PyTorch eager\n"
          "  --no-distributed   skip 2 ranks x 1 thread against 1 rank x 2 threads\n");
      std::exit(0);
    } else if (a == "--preset") {
      s.preset = value();
    } else if (a == "--stages") {
      s.stages.clear();
      std::stringstream items(value());
      for (std::string p; std::getline(items, p, ',');) s.stages.push_back(p);
    } else if (a == "--steps") {
      s.steps = count(1);
    } else if (a == "--warmup") {
      s.warmup = count(0);
    } else if (a == "--curves") {
      s.curves = count(0);
    } else if (a == "--out") {
      s.out_dir = value();
    } else if (a == "--threads") {
      s.threads = int(count(1));
    } else if (a == "--no-python") {
      s.python = false;
    } else if (a == "--python") {
      s.python_exe = value();
    } else if (a == "--work") {
      s.work_dir = value();
    } else if (a == "--child") {
      s.child_dir = value();
    } else if (a == "--no-distributed") {
      s.distributed = false;
    } else if (a == "--rank-child") {
      s.rank_dir = value();
    } else {
      sage::fail("bench_training", "unknown argument '" + a + "' (see --help)");
    }
  }
  return s;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    const Settings settings = parse_args(argc, argv);
    std::vector<Row> rows;
    for (const auto& name : settings.stages) rows.push_back(row_of(name));
    sage::configure_threads(settings.threads);
    if (!settings.child_dir.empty()) {
      nlohmann::json out = nlohmann::json::object();
      for (const auto& row : rows)
        out[row.name] =
            median(time_stage(run_options(settings.child_dir), row, "fp32", settings.warmup, settings.steps)
                       .seconds);
      std::printf("%s\n", out.dump().c_str());
      return 0;
    }
    if (!settings.rank_dir.empty()) {
      const auto world = sage::dist::world_from_environment();
      if (!world) sage::fail("--rank-child", "needs the torchrun variables (WORLD_SIZE, RANK, ...)");
      st::RunOptions options = run_options(settings.rank_dir);
      options.group = std::make_shared<sage::dist::Group>(*world, "cpu", std::chrono::minutes(10));
      nlohmann::json out = nlohmann::json::object();
      for (const auto& row : rows) {
        st::StepTimes times;
        try {
          times = time_stage(options, row, "fp32", settings.warmup, settings.steps);
        } catch (const sage::Error& e) {  // e.g. a batch of 1 (the refiner's), which 2 ranks cannot share
          std::fprintf(stderr, "bench_training: %s on 2 ranks: %s\n", row.name.c_str(), e.what());
          continue;
        }
        double total = 0;
        for (double t : times.seconds) total += t;
        out[row.name] = median(times.seconds);
        out[row.name + " all-reduce"] = times.reduce_seconds / std::max(1e-12, total);
      }
      std::printf("%s\n", out.dump().c_str());
      return 0;
    }
    const fs::path dir = settings.work_dir.empty()
                             ? fs::temp_directory_path() / ("sage_bench_training_" + std::to_string(getpid()))
                             : fs::path(settings.work_dir);
    const bool reuse = !settings.work_dir.empty() && fs::is_regular_file(dir / "run" / "model.sage");
    fs::create_directories(dir);
    std::printf(
        "bench_training: %s, %d threads, %s, bf16 products %s; median of %lld steps "
        "after %lld warm-up\n",
        settings.preset.c_str(), at::get_num_threads(), sage::blas_backend().c_str(),
        sage::engine::backend_available(sage::engine::Backend::Avx512Bf16) ? "available (AVX512-BF16)"
                                                                           : "not available (bf16 = fp32)",
        (long long)settings.steps, (long long)settings.warmup);
    auto started = std::chrono::steady_clock::now();
    const st::RunOptions options = reuse ? run_options(dir) : prepare_run(settings, dir);
    std::printf("run prepared in %.0f s (synthetic data, initial weights, refiner inputs)\n",
                std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count());
    std::fflush(stdout);
    std::map<std::string, double> libc = run_default_allocator(settings, rows, dir);
    std::map<std::string, double> eager, ranks;
    if (settings.python) eager = run_eager(settings, options, rows, dir);
    if (settings.distributed) ranks = run_two_ranks(settings, rows, dir);
    if (!sage::keep_freed_memory()) std::printf("(keep_freed_memory: not available here)\n");
    std::printf(
        "seconds per step (median); fp32 libc: float32 with the C library's default "
        "allocator settings (no keep_freed_memory)\n");
    std::printf("%-16s %9s %9s %9s %9s %8s %8s %9s %8s\n", "stage", "fp32 libc", "fp32 s", "bf16 s",
                "bf16 st/s", "x libc", "x fp32", "eager s", "x eager");
    auto cell = [](const std::map<std::string, double>& m, const std::string& key, double scale,
                   const char* format) {
      char text[32] = "-";
      if (m.count(key)) std::snprintf(text, sizeof text, format, scale > 0 ? m.at(key) / scale : m.at(key));
      return std::string(text);
    };
    std::map<std::string, double> fp32_seconds;
    for (const auto& row : rows) {
      const double fp32 = median(time_stage(options, row, "fp32", settings.warmup, settings.steps).seconds);
      fp32_seconds[row.name] = fp32;
      const double bf16 = median(time_stage(options, row, "bf16", settings.warmup, settings.steps).seconds);
      std::printf("%-16s %9s %9.3f %9.3f %9.2f %8s %8.2f %9s %8s\n", row.name.c_str(),
                  cell(libc, row.name, 0, "%.3f").c_str(), fp32, bf16, 1 / bf16,
                  cell(libc, row.name, bf16, "%.2f").c_str(), fp32 / bf16,
                  cell(eager, row.name, 0, "%.3f").c_str(), cell(eager, row.name, bf16, "%.2f").c_str());
      std::fflush(stdout);
    }
    if (settings.distributed) {
      std::printf(
          "distributed, fp32, the same global batches: 1 rank x %d threads against 2 local ranks x 1 "
          "thread (Gloo), each rank on half of every batch; all-reduce: its share of a step on rank 0\n",
          settings.threads);
      std::printf("%-16s %11s %11s %8s %11s\n", "stage", "1x2 st/s", "2x1 st/s", "x 1x2", "all-reduce");
      for (const auto& row : rows) {
        const double one = fp32_seconds.at(row.name);
        if (!ranks.count(row.name)) {
          std::printf("%-16s %11.2f %11s %8s %11s\n", row.name.c_str(), 1 / one, "-", "-", "-");
          continue;
        }
        const double two = ranks.at(row.name);
        std::printf("%-16s %11.2f %11.2f %8.2f %10.1f%%\n", row.name.c_str(), 1 / one, 1 / two, one / two,
                    100 * ranks[row.name + " all-reduce"]);
      }
    }
    if (settings.curves > 0) {
      std::printf("loss curves, %lld steps from the same start:\n", (long long)settings.curves);
      for (const auto& row : rows) compare_curves(settings, options, row);
    }
    if (settings.work_dir.empty()) fs::remove_all(dir);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_training: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
