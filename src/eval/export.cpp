#include "eval/export.h"

#include <algorithm>
#include <cctype>

#include <nlohmann/json.hpp>

#include "data/features.h"
#include "data/sequence.h"
#include "engine/body.h"
#include "engine/calibration.h"
#include "eval/metrics.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "geometry/t_pose.h"
#include "io/bvh.h"
#include "io/gltf.h"
#include "io/npy.h"
#include "io/recording.h"
#include "sage/error.h"

namespace sage::eval {

namespace {

std::string lower_extension(const std::string& path) {
  auto slash = path.find_last_of('/');
  auto dot = path.find_last_of('.');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  std::string ext = path.substr(dot);
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  return ext;
}

}  // namespace

MotionFormat motion_format_for(const std::string& path) {
  const std::string ext = lower_extension(path);
  if (ext == ".npy") return MotionFormat::Npy;
  if (ext == ".npz") return MotionFormat::Npz;
  if (ext == ".bvh") return MotionFormat::Bvh;
  if (ext == ".glb") return MotionFormat::Glb;
  fail(path, "unknown output format '" + ext + "', expected .npy, .npz, .bvh or .glb");
}

PlacedMotion place_motion(const at::Tensor& rotation_6d, const at::Tensor& head_positions,
                          const geo::Skeleton& skeleton) {
  const int64_t J = skeleton.num_joints();
  if (!rotation_6d.defined() || rotation_6d.dim() != 2 || rotation_6d.size(1) != J * 6)
    fail("place_motion", "expected rotations of shape (T," + std::to_string(J * 6) + "), got " +
                             (rotation_6d.defined() ? c10::str(rotation_6d.sizes()) : "none"));
  const int64_t T = rotation_6d.size(0);
  return place_rotations(geo::sixd_to_matrix(rotation_6d.to(at::kCPU, at::kDouble).view({T, J, 6})),
                         head_positions, skeleton);
}

PlacedMotion place_rotations(const at::Tensor& local_rotations, const at::Tensor& head_positions,
                             const geo::Skeleton& skeleton) {
  PlacedMotion m;
  m.local_rotations = local_rotations.to(at::kCPU, at::kDouble);
  m.positions = place_by_head(skeleton, m.local_rotations, head_positions.to(at::kCPU));
  // Root at trans + offsets[0] (SMPL convention), as AMASS and the prepared sequences store it.
  m.trans = m.positions.select(1, 0) - skeleton.offsets.to(at::kDouble)[0];
  return m;
}

namespace {

// Predicted rotations (T,132) 6D or (T,22,3,3) as (T,22,3,3) float64 on the CPU, checked against
// a sparse input (T,54); `sixd` says which they were.
at::Tensor rotations_for_lock(const at::Tensor& rotations, const at::Tensor& sparse, const char* where,
                              bool& sixd) {
  const int64_t J = geo::smpl::kNumJoints;
  sixd = rotations.defined() && rotations.dim() == 2 && rotations.size(1) == J * 6;
  if (!sixd && !(rotations.defined() && rotations.dim() == 4))
    fail(where, "expected rotations (T,132) 6D or (T,22,3,3), got " +
                    (rotations.defined() ? c10::str(rotations.sizes()) : "none"));
  const int64_t T = rotations.size(0);
  if (!sparse.defined() || sparse.dim() != 2 || sparse.size(0) != T ||
      sparse.size(1) != data::kSparseFeatures)
    fail(where, "expected a sparse input (" + std::to_string(T) + ",54), got " +
                    (sparse.defined() ? c10::str(sparse.sizes()) : "none"));
  return sixd ? geo::sixd_to_matrix(rotations.to(at::kCPU, at::kDouble).view({T, J, 6})) : rotations;
}

at::Tensor as_given(const at::Tensor& locked, bool sixd) {
  return sixd ? geo::matrix_to_6d(locked).reshape({locked.size(0), geo::smpl::kNumJoints * 6}) : locked;
}

}  // namespace

at::Tensor lock_to_sparse(const geo::Skeleton& skeleton, const at::Tensor& rotations,
                          const at::Tensor& sparse, const geo::IkOptions& options) {
  bool sixd = false;
  auto local = rotations_for_lock(rotations, sparse, "tracked-point lock", sixd);
  auto joints = data::sparse_to_joint_major(sparse.to(at::kCPU, at::kDouble));  // (T,3,18)
  return as_given(geo::lock_to_tracked_points(skeleton, local, geo::sixd_to_matrix(joints.narrow(-1, 0, 6)),
                                              joints.narrow(-1, 12, 3), options),
                  sixd);
}

at::Tensor lock_feet_to_floor(const geo::Skeleton& skeleton, const at::Tensor& rotations,
                              const at::Tensor& sparse, const engine::FootLockOptions& options) {
  bool sixd = false;
  auto local = rotations_for_lock(rotations, sparse, "foot lock", sixd);
  return as_given(
      geo::lock_feet(skeleton, local, head_positions_from_sparse(sparse.to(at::kCPU, at::kDouble)), options),
      sixd);
}

namespace {

// The 22-joint SMPL skeleton of an engine body (engine/body.h reads every kind of body file).
geo::Skeleton skeleton_of(const engine::Body& body) {
  geo::Skeleton skeleton;
  skeleton.names.assign(geo::smpl::kJointNames.begin(), geo::smpl::kJointNames.end());
  skeleton.parents.assign(body.parents.begin(), body.parents.end());
  skeleton.offsets = geo::offsets_tensor(body);
  return skeleton;
}

}  // namespace

geo::Skeleton read_skeleton(const std::string& path) { return skeleton_of(engine::read_body(path)); }

at::Tensor tracked_positions_from_sparse(const at::Tensor& sparse) {
  // joint-major per joint: [rot 6, drot 6, position 3, position change 3]
  return data::sparse_to_joint_major(sparse).narrow(-1, 12, 3);
}

at::Tensor head_positions_from_sparse(const at::Tensor& sparse) {
  return tracked_positions_from_sparse(sparse).select(-2, 0);
}

namespace {

// `skeleton` (the 22-joint SMPL body) scaled to the user of a body file (`sage calibrate`,
// engine/calibration.h); fails naming the file.
geo::Skeleton scaled_skeleton(const geo::Skeleton& skeleton, const std::string& body_path) {
  const engine::Body body =
      engine::scaled_body(geo::body_of(skeleton, body_path.c_str()), engine::read_body_file(body_path));
  geo::Skeleton out = skeleton;
  out.offsets = geo::offsets_tensor(body);
  return out;
}

}  // namespace

double median_foot_height(const at::Tensor& positions) {
  const at::Tensor z = positions.to(at::kDouble).select(-1, 2);
  return at::minimum(z.select(1, 10), z.select(1, 11)).median().item<double>();
}

at::Tensor z_up_to_y_up() {
  return at::tensor({1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0}, at::kDouble).view({3, 3});
}

void write_motion(const std::string& path, const at::Tensor& rotation_6d, const at::Tensor& head_positions,
                  const geo::Skeleton& skeleton, double fps) {
  if (motion_format_for(path) == MotionFormat::Npy) {
    io::write_npy(path, rotation_6d.to(at::kCPU, at::kFloat).contiguous());
    return;
  }
  write_motion(path, rotation_6d, place_motion(rotation_6d, head_positions, skeleton), skeleton, fps);
}

void write_motion(const std::string& path, const at::Tensor& rotation_6d, const PlacedMotion& motion,
                  const geo::Skeleton& skeleton, double fps) {
  const MotionFormat format = motion_format_for(path);
  if (format == MotionFormat::Npy) {
    io::write_npy(path, rotation_6d.to(at::kCPU, at::kFloat).contiguous());
    return;
  }
  const int64_t T = motion.local_rotations.size(0);
  // Every skeleton written stands in the T-pose (engine/t_pose.h); the world motion is the same.
  const geo::TPoseMotion t_pose = geo::to_t_pose(skeleton, motion.local_rotations, path.c_str());
  if (format == MotionFormat::Npz) {
    auto poses = geo::matrix_to_axis_angle(t_pose.local_rotations).reshape({T, -1});
    const at::Tensor folded = geo::folded_joints_tensor(t_pose.pose);
    io::write_npz(
        path,
        {{"poses", poses.contiguous()},
         {"trans", motion.trans.contiguous()},
         {"betas", at::zeros({16}, at::kDouble)},
         {"mocap_framerate", at::scalar_tensor(fps, at::kDouble)},
         {"skeleton_parents",
          at::tensor(std::vector<int64_t>(skeleton.parents.begin(), skeleton.parents.end()))},
         {"skeleton_offsets", t_pose.skeleton.offsets.contiguous()},
         {engine::kModelFramesKey, geo::frames_tensor(t_pose.pose)},
         {engine::kFoldedJointsKey, folded},
         {engine::kFoldedPosesKey, geo::matrix_to_axis_angle(motion.local_rotations.index_select(1, folded))
                                       .reshape({T, folded.numel() * 3})
                                       .contiguous()}},
        {{"gender", "neutral"}, {"source", "sage"}});
    return;
  }
  // BVH and glTF: rotate the world so y is up. Only the root's rotation and position see the
  // world; the offsets live in the rest frame, SMPL's y-up T-pose.
  auto to_y_up = z_up_to_y_up();
  auto rotations = t_pose.local_rotations.clone();
  rotations.select(1, 0).copy_(at::matmul(to_y_up, rotations.select(1, 0)));
  auto root = at::matmul(motion.positions.select(1, 0), to_y_up.t());
  if (format == MotionFormat::Glb)
    io::write_glb(path, t_pose.skeleton, rotations, root, fps);
  else
    io::write_bvh(path, t_pose.skeleton, rotations, root, fps);
}

std::optional<geo::Skeleton> skeleton_from_model_meta(const std::string& meta_json,
                                                      const std::string& where) {
  const std::optional<engine::Body> body = engine::body_from_model_meta(meta_json, where);
  if (!body) return std::nullopt;
  return skeleton_of(*body);
}

std::optional<geo::Skeleton> prediction_skeleton(const std::string& skeleton_path,
                                                 const std::optional<geo::Skeleton>& model_skeleton,
                                                 const std::string& body_path) {
  std::optional<geo::Skeleton> skeleton =
      skeleton_path.empty() ? model_skeleton : read_skeleton(skeleton_path);
  if (body_path.empty()) return skeleton;
  if (!skeleton) fail(body_path, "a body file scales a body, and the model carries none: give a skeleton");
  return scaled_skeleton(*skeleton, body_path);
}

std::optional<PlacedMotion> write_prediction(const std::string& path, const at::Tensor& rotation_6d,
                                             const at::Tensor& head_positions,
                                             const std::optional<geo::Skeleton>& skeleton, double fps) {
  if (!skeleton) {
    if (motion_format_for(path) != MotionFormat::Npy)
      fail(path,
           ".npz, .bvh and .glb outputs place the body on a skeleton and the model carries "
           "none: give --skeleton (a prepared sequence, an exported motion or an SMPL body "
           "model .npz)");
    write_motion(path, rotation_6d, head_positions, geo::Skeleton(), fps);
    return std::nullopt;
  }
  PlacedMotion placed = place_motion(rotation_6d, head_positions, *skeleton);
  write_motion(path, rotation_6d, placed, *skeleton, fps);
  return placed;
}

SparseInput read_sparse_input(const std::string& path, const std::string& frame, int64_t window) {
  SparseInput input;
  const std::string ext = lower_extension(path);
  const std::string unzipped = ext == ".gz" ? lower_extension(path.substr(0, path.size() - 3)) : ext;
  if (unzipped == ".csv" || unzipped == ".json") {  // read_recording inflates gzip
    io::RecordingOptions options;
    if (!frame.empty()) options.frame = engine::parse_world(frame, "--world");
    options.window = window;
    auto recording = io::read_recording(path, options);
    // Features per segment: velocities never span a gap.
    std::vector<at::Tensor> features;
    for (size_t i = 0; i < recording.segment_starts.size(); ++i) {
      const auto [begin, end] = io::segment_bounds(recording.segment_starts, i, recording.num_frames());
      features.push_back(data::sparse_features(recording.rotations.slice(0, begin, end),
                                               recording.positions.slice(0, begin, end)));
    }
    input.sparse = at::cat(features).to(at::kFloat);
    input.head_positions = recording.positions.select(1, 0);
    input.fps = recording.fps;
    input.segment_starts = recording.segment_starts;
    input.warnings = std::move(recording.warnings);
    return input;
  }
  if (ext != ".npy" && ext != ".npz")
    fail(path, "unknown input format '" + ext +
                   "': expected a tracker recording (.csv or .json, gzipped too: .csv.gz), sparse "
                   "features (.npy) or a prepared sequence (.npz)");
  if (!frame.empty())
    fail(path, "--world applies to tracker recordings (.csv, .json), not to sparse features");
  // A prepared sequence (sage prepare) carries its sparse input under "sparse".
  const bool prepared = ext == ".npz";
  const std::string where = prepared ? path + "[sparse]" : path;
  io::NpyValue value;
  if (prepared) {
    auto archive = io::read_npz(path, {"sparse"});
    if (!io::npz_has(archive, "sparse"))
      fail(path, "expected a prepared sequence (sage prepare) with a \"sparse\" array");
    value = io::npz_get(archive, "sparse", path);
  } else {
    value = io::read_npy(path);
  }
  if (value.is_string() || value.tensor.dim() != 2 || value.tensor.size(1) != data::kSparseFeatures ||
      !value.tensor.is_floating_point())
    fail(where, "expected a float array of shape (T," + std::to_string(data::kSparseFeatures) +
                    ") (sparse input, feature-major), a prepared sequence .npz or a .csv/.json "
                    "recording, got " +
                    io::npy_describe(value));
  if (value.tensor.size(0) == 0) fail(where, "the sequence has no frames");
  if (const int64_t frame = data::first_bad_frame(value.tensor, kMaxSparseFeature); frame >= 0)
    fail(where, "frame " + std::to_string(frame) + " holds NaN, Inf or a value beyond 1e4");
  input.sparse = value.tensor.to(at::kFloat);
  input.head_positions = head_positions_from_sparse(value.tensor.to(at::kDouble));
  return input;
}

}  // namespace sage::eval
