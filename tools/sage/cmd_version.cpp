// sage version: build and runtime facts a bug report needs.
#include <ATen/Parallel.h>
#include <torch/cuda.h>
#include <torch/version.h>

#include <cstdio>
#include <string>

#include "command.h"
#include "engine/backend.h"
#include "model/torch_runtime.h"

namespace {
sage::cli::CommandRegistrar register_version(100, [](CLI::App& app) {
  auto* cmd =
      app.add_subcommand("version", "Print version, engine backends, LibTorch, BLAS, threads and CUDA");
  cmd->callback([] {
    std::printf("sage %s\n", SAGE_VERSION);
    std::string backends;
    for (sage::engine::Backend b : sage::engine::available_backends())
      backends += (backends.empty() ? "" : ", ") + std::string(sage::engine::backend_name(b));
    std::printf("engine backends %s (auto: %s)\n", backends.c_str(),
                sage::engine::backend_name(sage::engine::best_backend()));
    std::printf("libtorch %s\n", TORCH_VERSION);
    std::printf("blas %s\n", sage::blas_backend().c_str());
    std::printf("threads %d\n", at::get_num_threads());
    bool cuda = torch::cuda::is_available();
    std::printf("cuda %s", cuda ? "available" : "not available");
    if (cuda)
      std::printf(" (%d device%s)", int(torch::cuda::device_count()),
                  torch::cuda::device_count() == 1 ? "" : "s");
    std::printf("\n");
  });
});
}  // namespace
