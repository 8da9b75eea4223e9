#pragma once
// The online pipeline of one stream (SAGE.md section 7) on the engine, frame by frame: the
// sparse features of the tracked poses, the window of the last N frames (the first ones padded
// with copies of frame 0), both diffusion chains from fresh initial latents, the decoder's last
// frame, the refiner with its state carried and the output smoothing (engine/smoothing.h).
// Equal to whole-sequence inference (infer_sequence below) over the same frames (up to the noise
// draws).
#include <cstdint>
#include <vector>

#include "engine/geometry.h"
#include "engine/model.h"
#include "engine/random.h"
#include "engine/smoothing.h"

namespace sage::engine {

// One frame's sparse features (SAGE.md section 2) in the networks' joint-major layout (3, 18):
// per observed joint (head, left wrist, right wrist) [R as 6D, R_prev^T R as 6D, p, p - p_prev].
// Without a previous frame the change is the identity and the position change zero. The one
// implementation: data::sparse_features is its tensor wrapper for whole sequences.
void sparse_frame(const Mat3 rotations[3], const Vec3 positions[3], const Mat3* previous_rotations,
                  const Vec3* previous_positions, double* features);

class Stream {
 public:
  struct Options {
    double init_noise_sigma = 0;  // 0: deterministic (zero initial latents)
    uint64_t seed = 0;            // of the initial latents and DDIM step noise
    bool refine = true;
    bool smooth = true;  // the model's output smoothing (model.smoothing), where it has one
    int threads = 1;
    // SCHED_FIFO priority of each push (ScopedRealtimePriority), with threads == 1 only: a team's
    // threads would inherit it and spin at it. 0: the caller's policy.
    int realtime_priority = 0;
  };
  Stream(const Model& model, const Options& options);

  // frame (S, 18) joint-major -> motion (132): the refined (or decoder) 6D rotations, smoothed.
  void push(const float* frame, float* motion);
  void reset();  // a new motion: empty window, zero refiner state, no smoothing history
  int64_t frames() const { return frames_; }

 private:
  const Model& model_;
  Options options_;
  NormalSource noise_;
  MotionSmoother smoother_;
  int64_t frames_ = 0;
  std::vector<float> window_, upper_, lower_, decoded_, hidden_;
};

// Where whole-sequence inference takes its noise from, batch by batch: the caller decides the
// draws (the LibTorch reference's generator, so that a seed gives the same motion on every
// backend).
class SequenceNoise {
 public:
  virtual ~SequenceNoise() = default;
  // upper, lower (batch, N/2, D): the starting latents of the next `batch` windows, in order.
  virtual void starts(int64_t batch, float* upper, float* lower) = 0;
  // The DDIM step noise (eta > 0) of the batch whose starts were drawn last; nullptr: none.
  virtual NormalSource* step_noise() = 0;
};

struct SequenceOptions {
  int64_t batch_size = 1024;  // windows per batch
  bool refine = true;
  bool smooth = true;  // the model's output smoothing (model.smoothing), where it has one
  int threads = 1;
};

// A whole sequence by the online protocol (SAGE.md section 7): sparse (T, S, 18) joint-major,
// T > 0 -> motion (T, 132). Frame t sees the last N frames (the first windows left-padded with
// copies of frame 0); windows run in batches, the last decoder frame of each goes through the
// refiner over the sequence from a zero state, then the output smoothing from a fresh state.
void infer_sequence(const Model& model, const float* sparse, int64_t frames, const SequenceOptions& options,
                    SequenceNoise& noise, float* motion);

}  // namespace sage::engine
