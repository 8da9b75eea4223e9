#include "render/motion.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>

#include "data/bvh_retarget.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "io/motion_npz.h"
#include "io/npy.h"
#include "sage/error.h"

namespace sage::render {

int Motion::frame_at(double seconds) const {
  double f = std::round(seconds * fps);
  return static_cast<int>(std::clamp(f, 0.0, double(std::max(0, num_frames() - 1))));
}

void Motion::validate(const std::string& where) const {
  if (!joints.defined() || joints.dim() != 3 || joints.size(2) != 3 || joints.size(0) < 1 ||
      joints.size(1) < 1)
    fail(where, "expected joint positions of shape (T,J,3) with T,J >= 1");
  if (joints.scalar_type() != at::kFloat || !joints.is_contiguous() || !joints.device().is_cpu())
    fail(where, "joint positions must be contiguous float32 on the CPU");
  if (!joints.isfinite().all().item<bool>()) fail(where, "joint positions contain NaN or Inf");
  const int J = num_joints();
  if (int(parents.size()) != J)
    fail(where, "expected " + std::to_string(J) + " parents, got " + std::to_string(parents.size()));
  for (int j = 0; j < J; ++j)
    if (parents[j] >= J || parents[j] < -1 || parents[j] == j)
      fail(where, "joint " + std::to_string(j) + " has an invalid parent " + std::to_string(parents[j]));
  if (!sides.empty() && int(sides.size()) != J)
    fail(where, "expected " + std::to_string(J) + " side flags, got " + std::to_string(sides.size()));
  for (int j : tracked)
    if (j < 0 || j >= J) fail(where, "tracked joint " + std::to_string(j) + " out of range");
  if (head >= J) fail(where, "head joint " + std::to_string(head) + " out of range");
  if (!(fps > 0) || !std::isfinite(fps)) fail(where, "frame rate must be positive");
}

std::string extension_of(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  return ext;
}

namespace {

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

bool starts_with(const std::string& s, const std::string& p) { return s.rfind(p, 0) == 0; }
bool ends_with(const std::string& s, const std::string& p) {
  return s.size() >= p.size() && s.compare(s.size() - p.size(), p.size(), p) == 0;
}

// Drops a "namespace:" prefix such as Mixamo's "mixamorig:".
std::string bare_name(const std::string& name) {
  size_t colon = name.rfind(':');
  return colon == std::string::npos ? name : name.substr(colon + 1);
}

at::Tensor float_joints(const at::Tensor& positions) {
  return positions.detach().to(at::kCPU).to(at::kFloat).contiguous();
}

Motion smpl_motion(const at::Tensor& positions, const data::PreparedSequence& sequence,
                   const std::string& label) {
  Motion m;
  m.label = label;
  m.joints = float_joints(positions);
  m.parents = sequence.skeleton.parents;
  for (const auto& name : sequence.skeleton.names) m.sides.push_back(side_from_name(name));
  if (m.parents.size() == size_t(geo::smpl::kNumJoints)) {
    m.tracked.assign(geo::smpl::kObserved.begin(), geo::smpl::kObserved.end());
    m.head = geo::smpl::kHead;
  }
  m.fps = sequence.fps;
  return m;
}

bool is_bvh(const std::string& path) {
  std::string l = lower(path);
  return ends_with(l, ".bvh") || ends_with(l, ".bvh.gz");
}

// A prediction as local rotation matrices (T,22,3,3): 6D (T,132) / (T,22,6) or axis-angle
// (T,66) / (T,22,3); a wider axis-angle array (AMASS poses with hands) keeps its body part.
at::Tensor prediction_matrices(const at::Tensor& t, const std::string& where) {
  const int64_t J = geo::smpl::kNumJoints;
  auto x = t.to(at::kCPU).to(at::kDouble);
  if (x.dim() == 2 && x.size(1) == 6 * J) return geo::sixd_to_matrix(x.reshape({x.size(0), J, 6}));
  if (x.dim() == 3 && x.size(1) == J && x.size(2) == 6) return geo::sixd_to_matrix(x);
  if (x.dim() == 3 && x.size(1) == J && x.size(2) == 3) return geo::axis_angle_to_matrix(x);
  if (x.dim() == 2 && x.size(1) >= 3 * J && x.size(1) % 3 == 0)
    return geo::axis_angle_to_matrix(x.narrow(1, 0, 3 * J).reshape({x.size(0), J, 3}));
  fail(where, "expected 6D rotations (T,132) or axis-angle (T,66), got " + c10::str(t.sizes()));
}

// Body height along z, a high percentile over frames (so that one crouch does not decide it).
double body_height(const at::Tensor& positions) {
  auto z = positions.select(2, 2);
  auto extent = std::get<0>(z.max(1)) - std::get<0>(z.min(1));
  return at::quantile(extent.to(at::kDouble), 0.9).item<double>();
}

}  // namespace

int side_from_name(const std::string& raw) {
  const std::string name = bare_name(raw), l = lower(name);
  auto has_prefix_letter = [&](char c) {  // "LHipJoint", "RThumb"
    return name.size() > 1 && name[0] == c && std::isupper(static_cast<unsigned char>(name[1]));
  };
  if (l.find("left") != std::string::npos || starts_with(l, "l_") || ends_with(l, "_l") ||
      starts_with(l, "l.") || ends_with(l, ".l") || has_prefix_letter('L'))
    return 1;
  if (l.find("right") != std::string::npos || starts_with(l, "r_") || ends_with(l, "_r") ||
      starts_with(l, "r.") || ends_with(l, ".r") || has_prefix_letter('R'))
    return -1;
  return 0;
}

Motion motion_from_sequence(const data::PreparedSequence& sequence, const std::string& label) {
  Motion m = smpl_motion(sequence.joints_world, sequence, label);
  m.validate(label);
  return m;
}

Motion motion_from_prediction(const data::PreparedSequence& sequence, const at::Tensor& prediction,
                              const std::string& where, const std::string& label) {
  at::NoGradGuard no_grad;
  if (!prediction.defined()) fail(where, "no prediction given");
  if (prediction.dim() < 1 || prediction.size(0) != sequence.num_frames())
    fail(where, "prediction has " + std::to_string(prediction.dim() ? prediction.size(0) : 0) +
                    " frames, its sequence " + std::to_string(sequence.num_frames()));
  if (!prediction.is_floating_point() || !prediction.isfinite().all().item<bool>())
    fail(where, "prediction must be finite floating-point numbers");
  auto rotations = prediction_matrices(prediction, where);
  // Evaluation's placement: FK with the root at rest, then the head onto the observed head.
  auto positions = geo::forward_kinematics(sequence.skeleton, rotations).positions;
  auto head = sequence.head_transform.to(at::kDouble).select(-1, 3).narrow(-1, 0, 3);
  positions = positions + (head - positions.select(1, geo::smpl::kHead)).unsqueeze(1);
  Motion m = smpl_motion(positions, sequence, label);
  m.validate(where);
  return m;
}

Motion motion_from_bvh(const io::BvhMotion& bvh, const std::string& where, const std::string& label) {
  at::NoGradGuard no_grad;
  if (bvh.num_frames() < 1) fail(where, "BVH has no frames");
  auto all_positions = bvh.joint_positions().to(at::kDouble);  // (T,J,3), file units
  const int J = int(bvh.joints.size()), T = bvh.num_frames();

  // A root that stays put while its children move (Bandai-Namco's joint_Root at the origin)
  // is a placeholder, not part of the body: drawing it would add a bone across the floor.
  auto moves = [&](int j) {
    auto p = all_positions.select(1, j);
    double range = (p - p[0]).abs().max().item<double>();
    return range > 1e-6 * (1 + p.abs().max().item<double>());
  };
  std::vector<bool> keep(J, true);
  for (int j = 0; j < J && T > 1; ++j) {
    if (bvh.joints[j].parent >= 0 || moves(j)) continue;
    for (int c = 0; c < J; ++c)
      if (bvh.joints[c].parent == j && moves(c)) keep[j] = false;
  }
  std::vector<int64_t> kept;
  std::vector<int> new_index(J, -1);
  for (int j = 0; j < J; ++j)
    if (keep[j]) new_index[j] = int(kept.size()), kept.push_back(j);
  auto positions = all_positions.index_select(1, at::tensor(kept, at::kLong));

  // BVH is y-up by convention; only a body clearly taller along z is taken as z-up already.
  auto extent = [&](int axis) {
    auto c = positions.select(2, axis);
    return (std::get<0>(c.max(1)) - std::get<0>(c.min(1))).mean().item<double>();
  };
  if (!(extent(2) > 1.5 * extent(1))) {
    auto turned = positions.clone();  // +90 degrees about x: (x, y, z) -> (x, -z, y)
    turned.select(2, 1).copy_(-positions.select(2, 2));
    turned.select(2, 2).copy_(positions.select(2, 1));
    positions = turned;
  }

  // Units from the skeleton along its bones where the naming is known, else a 1.7 m body.
  double metres_per_unit;
  try {
    metres_per_unit = data::detect_units(bvh, data::detect_joint_map(bvh, where), where).metres_per_unit;
  } catch (const sage::Error&) {
    double height = body_height(positions);
    if (!(height > 0)) fail(where, "the skeleton has no height; cannot scale it");
    metres_per_unit = 1.7 / height;
  }

  Motion m;
  m.label = label;
  m.joints = float_joints(positions * metres_per_unit);
  m.fps = bvh.fps() > 0 ? bvh.fps() : 30;
  int head = -1;
  for (int64_t source : kept) {
    const auto& joint = bvh.joints[source];
    const int j = new_index[source];
    const std::string name = lower(bare_name(joint.name));
    const int side = side_from_name(joint.name);
    m.parents.push_back(joint.parent >= 0 ? new_index[joint.parent] : -1);
    m.sides.push_back(side);
    auto has = [&](const char* part) { return name.find(part) != std::string::npos; };
    if (head < 0 && has("head") && !has("end") && !has("top")) head = j;
  }
  // A BVH carries no tracking: its head and wrists are its own joints, not observations, so
  // none is ringed (a prepared sequence drawn beside it shows its tracked points).
  m.head = head;
  m.validate(where);
  return m;
}

at::Tensor read_prediction(const std::string& path) {
  std::string l = lower(path);
  if (ends_with(l, ".npy")) {
    auto value = io::read_npy(path);
    if (value.is_string())
      fail(path, "expected a numeric array of rotations, got " + io::npy_describe(value));
    return value.tensor;
  }
  if (!ends_with(l, ".npz")) fail(path, "expected a prediction as .npy or .npz");
  auto npz = io::read_npz(path);
  if (io::npz_has(npz, "joints_world"))
    fail(path, "is a prepared sequence, not a prediction (pass it with --gt)");
  for (const char* key : {"rotation_local", "prediction", "poses"})
    if (io::npz_has(npz, key)) {
      const auto& value = io::npz_get(npz, key, path);
      if (value.is_string())
        fail(path + "[" + key + "]", "expected a numeric array, got " + io::npy_describe(value));
      // A motion `sage infer` wrote: rotations relative to its T-pose, back to the model's rest.
      return std::string(key) == "poses" ? io::poses_in_model_frames(npz, value.tensor, path) : value.tensor;
    }
  std::vector<std::string> numeric;
  for (const auto& [key, value] : npz)
    if (!value.is_string()) numeric.push_back(key);
  if (numeric.size() != 1)
    fail(path, "expected a key 'rotation_local', 'prediction' or 'poses', or a single array");
  return npz.at(numeric[0]).tensor;
}

std::vector<Motion> load_motions(const std::vector<std::string>& paths, const std::string& sequence_path) {
  std::vector<std::string> all;
  if (!sequence_path.empty()) all.push_back(sequence_path);
  all.insert(all.end(), paths.begin(), paths.end());

  struct Loaded {
    Motion motion;
    enum { kTruth, kPrediction, kBvh } kind;
    std::string stem;
  };
  std::vector<Loaded> loaded;
  std::unique_ptr<data::PreparedSequence> sequence;
  for (const auto& path : all) {
    std::string stem = std::filesystem::path(path).filename().string();
    for (const char* ext : {".gz", ".bvh", ".npz", ".npy"})
      if (ends_with(lower(stem), ext)) stem.resize(stem.size() - std::string(ext).size());
    if (is_bvh(path)) {
      loaded.push_back({motion_from_bvh(io::read_bvh(path), path, stem), Loaded::kBvh, stem});
      continue;
    }
    bool is_sequence = false;
    if (ends_with(lower(path), ".npz")) is_sequence = io::npz_has(io::read_npz(path), "joints_world");
    if (is_sequence) {
      sequence = std::make_unique<data::PreparedSequence>(data::read_sequence(path));
      loaded.push_back({motion_from_sequence(*sequence), Loaded::kTruth, stem});
      continue;
    }
    if (!ends_with(lower(path), ".npy") && !ends_with(lower(path), ".npz"))
      fail(path,
           "unknown input type (expected a prepared sequence .npz, a prediction .npy/.npz "
           "or a .bvh)");
    if (!sequence)
      fail(path,
           "a prediction needs its sequence: give the prepared sequence .npz before it "
           "(or with --gt)");
    loaded.push_back(
        {motion_from_prediction(*sequence, read_prediction(path), path), Loaded::kPrediction, stem});
  }

  // Plain labels when they are unambiguous, file names where there are several of a kind.
  int truths = 0, predictions = 0;
  for (const auto& l : loaded)
    truths += l.kind == Loaded::kTruth, predictions += l.kind == Loaded::kPrediction;
  std::vector<Motion> out;
  for (size_t i = 0; i < loaded.size(); ++i) {
    Loaded& l = loaded[i];
    l.motion.source = all[i];
    if (l.kind == Loaded::kTruth && truths > 1) l.motion.label = "ground truth: " + l.stem;
    if (l.kind == Loaded::kPrediction && predictions > 1) l.motion.label = l.stem;
    out.push_back(std::move(l.motion));
  }
  return out;
}

}  // namespace sage::render
