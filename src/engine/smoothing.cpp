#include "engine/smoothing.h"

#include <algorithm>

namespace sage::engine {

MotionSmoother::MotionSmoother(const std::vector<double>& joint_weights) {
  const bool pass_through =
      std::all_of(joint_weights.begin(), joint_weights.end(), [](double w) { return w == 1.0; });
  if (pass_through) return;
  weights_.reserve(joint_weights.size() * 6);
  for (double w : joint_weights) weights_.insert(weights_.end(), 6, float(w));
  previous_.assign(weights_.size(), 0.0f);
}

void MotionSmoother::push(float* motion) {
  if (!active()) return;
  const size_t n = weights_.size();
  if (has_previous_) {
    for (size_t i = 0; i < n; ++i) motion[i] = weights_[i] * motion[i] + (1.0f - weights_[i]) * previous_[i];
  }
  std::copy(motion, motion + n, previous_.begin());
  has_previous_ = true;
}

void MotionSmoother::smooth_sequence(float* motion, int64_t frames) {
  reset();
  for (int64_t t = 0; t < frames; ++t) push(motion + t * int64_t(weights_.size()));
}

}  // namespace sage::engine
