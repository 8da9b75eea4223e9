#pragma once
// A nearest-neighbour baseline for the evaluation (bench/knn_baseline.cpp): each frame's body is
// looked up among the training frames whose three tracked points (head, left wrist, right wrist)
// look most alike, so that the model's numbers have a floor that needs no learning beside them.
//
// The lookup feature of a frame is invariant to where the user stands and which way they face:
// everything is expressed in the head's heading frame H_t, the turn about world z (up) that takes
// +x to the floor projection of the head's forward axis (R_head * head_forward). With the sparse
// input of data/features.h (world positions p, global rotations R, per-frame changes dp, drot),
// per frame t and one weight per block (KnnWeights), in this order:
//   position   H^T (p_lwrist - p_head), H^T (p_rwrist - p_head), p_head.z          7, metres
//   rotation   6D of H^T R_j for head, lwrist, rwrist                              18
//   velocity   H^T dp_j * fps for the three points                                 9, m/s
//   spin       (6D of drot_j - 6D of identity) * fps: about rad/s; drot is the     18
//              change in the joint's own frame and so already invariant
//   past       per offset o of past_offsets: H_t^T (p_j(t-o) - p_head(t)) for the  9 per offset
//              three points (frames before the first take the first frame's)
// Frames whose head forward axis points straight up or down have no heading; they take yaw 0.
// The invariance holds for any fixed axis; the axis only has to stay off the vertical. A folder
// that mixes sources with other head rest frames (one axis for all) still matches frames of one
// source with each other, their headings off by a constant turn per source.
//
// Prediction for a query frame: its k nearest training frames (L2 on the weighted features), the
// local rotations of joints 1-21 as the (optionally distance-weighted) mean of the neighbours' 6D
// re-orthonormalised, and the root's global rotation as the same mean of the neighbours' root
// rotations relative to their own heading frames, re-applied in the query's heading frame.
#include <ATen/ATen.h>

#include <vector>

#include "data/sequence.h"

namespace sage::eval {

struct KnnWeights {
  double position = 1.0;
  double rotation = 0.3;
  double velocity = 0.1;
  double spin = 0.02;
  double past = 0.5;
};

struct KnnOptions {
  int64_t k = 8;
  // Frames back, each > 0; 5 and 10 (83 and 167 ms) did best on Bandai-Namco validation styles.
  std::vector<int64_t> past_offsets = {5, 10};
  bool distance_weighted = true;  // weights 1/(distance + 1 mm) instead of the plain mean
  KnnWeights weights;
  double fps = data::kTargetFps;  // of the sparse input, for the velocity blocks
};

// The body's forward direction in the head's frame, summed over the frames of a sequence with
// joints (joints_world, sparse): per frame the unit floor direction at right angles to the hips
// (left hip minus right hip crossed with up, SMPL's left at +x facing +z), rotated by R_head^T.
// Summed over the training sequences and normalised it is the head forward axis of that data (its
// rest frames decide which local axis it is: SMPL's z, Bandai-Namco's own). (3) float64.
at::Tensor head_forward_votes(const data::PreparedSequence& sequence);

// Heading frames (T,3,3) float64, turns about z, from head rotations (T,3,3) and the unit head
// forward axis (3) in the head's frame.
at::Tensor heading_rotations(const at::Tensor& head_rotations, const at::Tensor& head_forward);

// Lookup features (T,F) float32 of a sparse input (T,54) (data/features.h layout), as above;
// F = 52 + 9 * past_offsets.size().
at::Tensor knn_features(const at::Tensor& sparse, const at::Tensor& head_forward, const KnnOptions& options);

class KnnBaseline {
 public:
  // Training frames: sparse inputs (T_i,54) with their local rotations (T_i,132) (6D,
  // joint-major), every `stride`-th frame of each sequence. Fails when there are fewer than k.
  KnnBaseline(KnnOptions options, at::Tensor head_forward, const std::vector<at::Tensor>& sparse,
              const std::vector<at::Tensor>& rotation_local, int64_t stride = 1);

  // sparse (T,54) -> local rotations (T,132) 6D float32 (an eval::Predictor); exact nearest
  // frames, in about 50 MB of working memory beside the training frames.
  at::Tensor predict(const at::Tensor& sparse) const;

  int64_t frames() const { return frames_; }

 private:
  KnnOptions options_;
  at::Tensor head_forward_;
  int64_t frames_ = 0;   // N
  at::Tensor features_;  // (N',F) float32: N padded to whole chunks by far-away frames
  at::Tensor scores_;    // (F+1,N') [-2 x, |x|^2]^T
  at::Tensor body_;      // (N,126) 6D local rotations of joints 1-21
  at::Tensor root_;      // (N,6) 6D root rotation in the frame's heading frame
};

}  // namespace sage::eval
