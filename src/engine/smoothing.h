#pragma once
// Output smoothing: a causal first-order low-pass over frames of the predicted 6D rotations,
// per joint (model.smoothing.joint_weights):
//   y_0 = x_0,  y_t = w_j x_t + (1 - w_j) y_{t-1}   for the 6 values of joint j,
// w_j = 1 passes joint j through. Why: the pelvis, spine and legs are not observed, and the
// window-by-window prediction leaves frame-to-frame noise in their rotations that placing the
// body by its head carries 1-1.5 m down to the feet (models/sage-small-training/HISTORY.md, "Output smoothing").
// The result is 6D as the networks give it (columns not re-orthonormalised: every reader of
// 6D does Gram-Schmidt). One frame of state; push never allocates.
#include <cstdint>
#include <vector>

namespace sage::engine {

class MotionSmoother {
 public:
  MotionSmoother() = default;  // passes every frame through
  // joint_weights: one per joint in (0, 1], or empty (pass-through).
  explicit MotionSmoother(const std::vector<double>& joint_weights);

  // motion (joints * 6): this frame in, smoothed in place.
  void push(float* motion);
  // motion (frames, joints * 6), in place, from a fresh state (the streaming result, frame by
  // frame); leaves the state at the last frame.
  void smooth_sequence(float* motion, int64_t frames);
  void reset() { has_previous_ = false; }
  bool active() const { return !weights_.empty(); }

 private:
  std::vector<float> weights_;   // per value (joints * 6)
  std::vector<float> previous_;  // y_{t-1}
  bool has_previous_ = false;
};

}  // namespace sage::engine
