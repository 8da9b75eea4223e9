#include "engine/stream.h"

#include <algorithm>

#include "engine/thread_priority.h"

namespace sage::engine {

void sparse_frame(const Mat3 rotations[3], const Vec3 positions[3], const Mat3* previous_rotations,
                  const Vec3* previous_positions, double* features) {
  for (int j = 0; j < 3; ++j) {
    double* values = features + j * 18;
    matrix_to_6d(rotations[j], values);
    const Mat3 change = previous_rotations ? transpose_mul(previous_rotations[j], rotations[j]) : kIdentity;
    matrix_to_6d(change, values + 6);
    for (int k = 0; k < 3; ++k) {
      values[12 + k] = positions[j][size_t(k)];
      values[15 + k] = previous_positions ? positions[j][size_t(k)] - previous_positions[j][size_t(k)] : 0.0;
    }
  }
}

Stream::Stream(const Model& model, const Options& options)
    : model_(model),
      options_(options),
      noise_(options.seed),
      smoother_(options.smooth ? MotionSmoother(model.config().smoothing.joint_weights) : MotionSmoother()) {
  const auto& c = model.config();
  window_.resize(size_t(c.window * c.sparse_dim()));
  upper_.resize(size_t(c.latent_length() * c.vqvae.latent_dim));
  lower_.resize(upper_.size());
  decoded_.resize(size_t(c.motion_dim()));
  hidden_.assign(size_t(c.refiner.layers * c.refiner.hidden), 0.0f);
}

void Stream::reset() {
  frames_ = 0;
  std::fill(hidden_.begin(), hidden_.end(), 0.0f);
  smoother_.reset();
}

void Stream::push(const float* frame, float* motion) {
  const ScopedRealtimePriority priority(options_.threads == 1 ? options_.realtime_priority : 0);
  const auto& c = model_.config();
  const int64_t width = c.sparse_dim(), N = c.window;
  if (frames_ == 0) {
    for (int64_t t = 0; t < N; ++t) std::copy(frame, frame + width, window_.begin() + t * width);
  } else {
    std::copy(window_.begin() + width, window_.end(), window_.begin());
    std::copy(frame, frame + width, window_.end() - width);
  }
  ++frames_;
  const float sigma = float(options_.init_noise_sigma);
  for (std::vector<float>* start : {&upper_, &lower_}) {  // upper first, as SageModel draws them
    if (sigma > 0)
      noise_.fill(start->data(), int64_t(start->size()), sigma);
    else
      std::fill(start->begin(), start->end(), 0.0f);
  }
  float* decoded = options_.refine ? decoded_.data() : motion;
  model_.predict(window_.data(), 1, upper_.data(), lower_.data(), decoded, /*last_only=*/true, &noise_,
                 options_.threads);
  if (options_.refine) model_.refiner().forward(decoded, 1, hidden_.data(), motion, options_.threads);
  smoother_.push(motion);
}

void infer_sequence(const Model& model, const float* sparse, int64_t frames, const SequenceOptions& options,
                    SequenceNoise& noise, float* motion) {
  const auto& c = model.config();
  const int64_t width = c.sparse_dim(), N = c.window, M = c.motion_dim();
  const int64_t step = std::min(std::max<int64_t>(1, options.batch_size), frames);
  const size_t latent = size_t(c.latent_length() * c.vqvae.latent_dim);
  std::vector<float> windows(size_t(step * N * width)), upper(size_t(step) * latent), lower(upper.size());
  std::vector<float> decoded(options.refine ? size_t(frames * M) : 0);
  float* out = options.refine ? decoded.data() : motion;
  for (int64_t start = 0; start < frames; start += step) {
    const int64_t batch = std::min(step, frames - start);
    for (int64_t b = 0; b < batch; ++b)
      for (int64_t k = 0; k < N; ++k) {
        const int64_t t = std::max<int64_t>(0, start + b - (N - 1) + k);
        std::copy(sparse + t * width, sparse + (t + 1) * width, windows.begin() + (b * N + k) * width);
      }
    noise.starts(batch, upper.data(), lower.data());
    model.predict(windows.data(), batch, upper.data(), lower.data(), out + start * M, /*last_only=*/true,
                  noise.step_noise(), options.threads);
  }
  if (options.refine) {
    std::vector<float> hidden(size_t(c.refiner.layers * c.refiner.hidden), 0.0f);
    model.refiner().forward(decoded.data(), frames, hidden.data(), motion, options.threads);
  }
  if (options.smooth) MotionSmoother(c.smoothing.joint_weights).smooth_sequence(motion, frames);
}

}  // namespace sage::engine
