#pragma once
// Writing predicted motion, the format chosen by the output's extension:
//   .npy  (T,132) float32, the model's 6D local rotations as they come out
//   .npz  AMASS-style: poses (T,66) axis-angle (root first), trans (T,3), betas (16) zeros,
//         gender "neutral", mocap_framerate, plus the skeleton it was placed with, in its T-pose,
//         and that T-pose's frames (engine::kModelFramesKey) so readers can go back
// .npz, .bvh and .glb hold the T-pose skeleton (engine/t_pose.h) and rotations relative to it.
//   .bvh  the skeleton with the motion, converted to y-up (the BVH convention Blender's importer
//         expects by default), metres
//   .glb  binary glTF 2.0: the skeleton skinned with a simple body, the motion as its animation,
//         y-up, metres (io/gltf.h)
// Placement everywhere is the evaluation's (SAGE.md section 7): FK with the root at its rest
// position, then the body translated so its head joint lies on the observed head position.
#include <ATen/ATen.h>

#include <optional>
#include <string>
#include <vector>

#include "geometry/ik.h"
#include "geometry/skeleton.h"
#include "engine/foot_lock.h"

namespace sage::eval {

enum class MotionFormat { Npy, Npz, Bvh, Glb };

// By extension (case-insensitive); fails naming the path for anything else.
MotionFormat motion_format_for(const std::string& path);

struct PlacedMotion {
  at::Tensor local_rotations;  // (T,22,3,3) float64
  at::Tensor trans;            // (T,3) SMPL root translation: root at trans + offsets[0]
  at::Tensor positions;        // (T,22,3) world joint positions
};

// Local rotations from the model's (T,132) 6D output, placed by the observed head positions
// (T,3) on `skeleton`.
PlacedMotion place_motion(const at::Tensor& rotation_6d, const at::Tensor& head_positions,
                          const geo::Skeleton& skeleton);
// The same from local rotation matrices (T,22,3,3).
PlacedMotion place_rotations(const at::Tensor& local_rotations, const at::Tensor& head_positions,
                             const geo::Skeleton& skeleton);

// The tracked-point lock (geometry/ik.h) of predicted local rotations towards the head and
// wrists observed in the sparse input (T,54) feature-major, on `skeleton`. Rotations (T,22,3,3)
// give (T,22,3,3) float64; the model's (T,132) 6D give (T,132) 6D float64.
at::Tensor lock_to_sparse(const geo::Skeleton& skeleton, const at::Tensor& rotations,
                          const at::Tensor& sparse, const geo::IkOptions& options = {});

// The foot lock (engine/foot_lock.h) of predicted local rotations, the body placed by the head
// observed in the sparse input (T,54), on `skeleton`, the floor at height 0. Rotations as in
// lock_to_sparse: (T,22,3,3) give (T,22,3,3) float64, (T,132) 6D give (T,132) 6D float64.
at::Tensor lock_feet_to_floor(const geo::Skeleton& skeleton, const at::Tensor& rotations,
                              const at::Tensor& sparse, const engine::FootLockOptions& options = {});

// The skeleton to place a prediction on, from an npz with skeleton_parents and skeleton_offsets
// (a prepared sequence, or a motion this module wrote) or an SMPL/SMPL-H body model npz (its
// first 22 joints, zero shape).
geo::Skeleton read_skeleton(const std::string& path);

// The body a model file carries (meta "skeleton_offsets", 22x3, SMPL tree), which `sage train
// all` stores: unset when the meta has none; fails naming `where` when it is malformed.
std::optional<geo::Skeleton> skeleton_from_model_meta(const std::string& meta_json, const std::string& where);

// The observed head positions (T,3) inside a feature-major sparse input (T,54), and all three
// tracked positions (T,3,3): head, left wrist, right wrist.
at::Tensor head_positions_from_sparse(const at::Tensor& sparse);
at::Tensor tracked_positions_from_sparse(const at::Tensor& sparse);

// How high the feet are: the median over frames of the lower foot joint's height (z, AMASS
// frame, metres) in placed world joints (T,22,3).
double median_foot_height(const at::Tensor& positions);

// The rotation taking AMASS's z-up world to BVH's y-up world: (x, y, z) -> (x, z, -y).
at::Tensor z_up_to_y_up();

// Writes `rotation_6d` (T,132) placed by head_positions (T,3) on `skeleton`, in the format of
// the extension. Atomic.
void write_motion(const std::string& path, const at::Tensor& rotation_6d, const at::Tensor& head_positions,
                  const geo::Skeleton& skeleton, double fps);
// The same for a motion already placed: `placed` = place_motion(rotation_6d, ..., skeleton).
void write_motion(const std::string& path, const at::Tensor& rotation_6d, const PlacedMotion& placed,
                  const geo::Skeleton& skeleton, double fps);

// The body `sage infer` places a prediction on: `skeleton_path` (read_skeleton) when given,
// else `model_skeleton`, scaled to the user of `body_path` when given; unset when neither
// (fails naming the body file if it has nothing to scale).
std::optional<geo::Skeleton> prediction_skeleton(const std::string& skeleton_path,
                                                 const std::optional<geo::Skeleton>& model_skeleton,
                                                 const std::string& body_path = "");

// The same as write_motion for `sage infer`: .npy needs no skeleton; .npz, .bvh and .glb fail
// clearly without one. Returns the motion placed on the skeleton when there is one (whatever the
// format), for the caller's summary.
std::optional<PlacedMotion> write_prediction(const std::string& path, const at::Tensor& rotation_6d,
                                             const at::Tensor& head_positions,
                                             const std::optional<geo::Skeleton>& skeleton, double fps);

// The input of `sage infer`: a sparse .npy (T,54) feature-major as is, or a tracker recording
// (.csv/.json, docs/recording-format.md) read in `frame` ("" = the file's, else amass),
// resampled to 60 fps and turned into features by data/features.h.
struct SparseInput {
  at::Tensor sparse;          // (T,54) float32
  at::Tensor head_positions;  // (T,3) float64, AMASS frame
  double fps = 60;
  // First frame of each segment (TrackerRecording::segment_starts): a recording's gaps longer
  // than the tracker's max_gap_seconds restart the motion history; other inputs are one segment.
  std::vector<int64_t> segment_starts{0};
  std::vector<std::string> warnings;  // from the recording checks
};
// The largest magnitude a sparse feature may have (positions in metres, velocities in metres
// per frame): beyond it, or NaN/Inf, an input is refused.
constexpr double kMaxSparseFeature = 1e4;

SparseInput read_sparse_input(const std::string& path, const std::string& frame, int64_t window);

}  // namespace sage::eval
