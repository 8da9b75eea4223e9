// bench_ik: cost of the tracked-point lock (geometry/ik.h) per frame, on its own and next to the
// FK that placing a body costs anyway, side by side in one run.
//   bench_ik [--frames N]
#include <torch/torch.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "geometry/fk.h"
#include "geometry/ik.h"
#include "geometry/rotation.h"

namespace {

double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace

int main(int argc, char** argv) {
  int64_t frames = 20000;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--help")) {
      std::printf("usage: bench_ik [--frames N]\n  per-frame cost of the tracked-point lock\n");
      return 0;
    }
    if (!std::strcmp(argv[i], "--frames") && i + 1 < argc) frames = std::stoll(argv[++i]);
  }
  torch::manual_seed(0);
  at::set_num_threads(1);
  // A human-sized SMPL body and random poses, the targets of other random poses.
  std::vector<double> joints = {0,     0.93,  0,     0.06, 0.84,  0,    -0.06, 0.84,  0,     0,     1.04,
                                0,     0.10,  0.46,  0,    -0.10, 0.46, 0,     0,     1.17,  0,     0.09,
                                0.06,  -0.02, -0.09, 0.06, -0.02, 0,    1.22,  0,     0.11,  0.0,   0.10,
                                -0.11, 0.0,   0.10,  0,    1.44,  0,    0.08,  1.35,  0,     -0.08, 1.35,
                                0,     0,     1.53,  0.03, 0.18,  1.38, 0,     -0.18, 1.38,  0,     0.44,
                                1.37,  0,     -0.44, 1.37, 0,     0.69, 1.37,  0,     -0.69, 1.37,  0};
  auto skeleton =
      sage::geo::smpl::skeleton_from_rest_joints(torch::tensor(joints, torch::kDouble).view({22, 3}));
  auto local = sage::geo::axis_angle_to_matrix(torch::randn({frames, 22, 3}, torch::kDouble) * 0.3);
  auto truth = sage::geo::forward_kinematics(
      skeleton, sage::geo::axis_angle_to_matrix(torch::randn({frames, 22, 3}, torch::kDouble) * 0.3));
  auto observed = torch::tensor({15, 20, 21}, torch::kLong);
  auto rotations = truth.global_rotations.index_select(1, observed).contiguous();
  auto positions = truth.positions.index_select(1, observed).contiguous();

  // Per frame through the allocation-free core, as the tracker calls it.
  const auto body = sage::geo::body_of(skeleton);
  auto work = local.clone();
  auto* L = reinterpret_cast<sage::geo::Mat3*>(work.data_ptr<double>());
  const double* R = rotations.data_ptr<double>();
  const double* P = positions.data_ptr<double>();
  auto start = std::chrono::steady_clock::now();
  for (int64_t t = 0; t < frames; ++t) {
    sage::geo::lock_frame(body, sage::geo::tracked_frame(R + t * 27, P + t * 9), L + t * 22);
  }
  const double core = seconds_since(start) / double(frames);

  start = std::chrono::steady_clock::now();
  sage::geo::lock_to_tracked_points(skeleton, local, rotations, positions);
  const double batched = seconds_since(start) / double(frames);

  start = std::chrono::steady_clock::now();
  sage::geo::forward_kinematics(skeleton, local);
  const double fk = seconds_since(start) / double(frames);

  std::printf("tracked-point lock, %lld frames, 1 thread\n", static_cast<long long>(frames));
  std::printf("  per frame (tracker, no allocation): %8.2f us\n", core * 1e6);
  std::printf("  whole sequence (tensors in and out): %8.2f us/frame\n", batched * 1e6);
  std::printf("  batched LibTorch FK, for scale:      %8.2f us/frame (lock / FK = %.2f)\n", fk * 1e6,
              core / fk);
  return 0;
}
