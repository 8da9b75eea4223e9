#include "data/bvh_retarget.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <set>

#include "core/files.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "sage/error.h"

namespace sage::data {

namespace {

using geo::smpl::kLeftAnkle;
using geo::smpl::kNumJoints;
using Names = std::array<const char*, kNumJoints>;

// Per SMPL joint (pelvis, l_hip, r_hip, spine1, l_knee, r_knee, spine2, l_ankle, r_ankle,
// spine3, l_foot, r_foot, neck, l_collar, r_collar, head, l_shoulder, r_shoulder, l_elbow,
// r_elbow, l_wrist, r_wrist). The CMU namings map their zero-length lowerback / LowerBack to
// spine1 so that both chest joints keep their own rotations; lowerneck / Neck become the neck
// and the upper neck joint (Neck / Neck1) is folded into it.
struct KnownNaming {
  const char* name;
  Names joints;
};
const KnownNaming kNamings[] = {
    {"bandai-namco", {"Hips",       "UpperLeg_L", "UpperLeg_R", "Spine", "LowerLeg_L", "LowerLeg_R",
                      "",           "Foot_L",     "Foot_R",     "Chest", "Toes_L",     "Toes_R",
                      "Neck",       "Shoulder_L", "Shoulder_R", "Head",  "UpperArm_L", "UpperArm_R",
                      "LowerArm_L", "LowerArm_R", "Hand_L",     "Hand_R"}},
    {"cmu", {"Hips",      "LeftHip",    "RightHip",    "lowerback", "LeftKnee",     "RightKnee",
             "Chest",     "LeftAnkle",  "RightAnkle",  "Chest2",    "LeftToe",      "RightToe",
             "lowerneck", "LeftCollar", "RightCollar", "Head",      "LeftShoulder", "RightShoulder",
             "LeftElbow", "RightElbow", "LeftWrist",   "RightWrist"}},
    {"cmu-motionbuilder",
     {"Hips",        "LeftUpLeg",    "RightUpLeg",    "LowerBack", "LeftLeg",     "RightLeg",
      "Spine",       "LeftFoot",     "RightFoot",     "Spine1",    "LeftToeBase", "RightToeBase",
      "Neck",        "LeftShoulder", "RightShoulder", "Head",      "LeftArm",     "RightArm",
      "LeftForeArm", "RightForeArm", "LeftHand",      "RightHand"}},
    // The project's own exports (sage infer, sage_replay): SMPL's joint names.
    {"smpl", {"pelvis",     "l_hip",      "r_hip",   "spine1",  "l_knee",  "r_knee",   "spine2",   "l_ankle",
              "r_ankle",    "spine3",     "l_foot",  "r_foot",  "neck",    "l_collar", "r_collar", "head",
              "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist"}},
    {"mixamo", {"Hips",        "LeftUpLeg",    "RightUpLeg",    "Spine",    "LeftLeg",     "RightLeg",
                "Spine1",      "LeftFoot",     "RightFoot",     "Spine2",   "LeftToeBase", "RightToeBase",
                "Neck",        "LeftShoulder", "RightShoulder", "Head",     "LeftArm",     "RightArm",
                "LeftForeArm", "RightForeArm", "LeftHand",      "RightHand"}},
};

// Joints a sequence cannot do without: the root and the three observed joints.
const int kRequired[] = {0, geo::smpl::kHead, geo::smpl::kLeftWrist, geo::smpl::kRightWrist};

std::string strip_namespace(const std::string& name) {
  auto colon = name.rfind(':');
  return colon == std::string::npos ? name : name.substr(colon + 1);
}

// Index of a source joint by exact name, else by name without namespace; -1 when absent.
int find_source_joint(const io::BvhMotion& motion, const std::string& name) {
  for (size_t i = 0; i < motion.joints.size(); ++i)
    if (motion.joints[i].name == name) return int(i);
  for (size_t i = 0; i < motion.joints.size(); ++i)
    if (strip_namespace(motion.joints[i].name) == name) return int(i);
  return -1;
}

// Source joint index per SMPL joint (-1 missing), after checking the map fits the file: names
// exist, required joints are mapped, no joint is used twice, and each mapped joint descends in
// the source tree from the joint its nearest mapped SMPL ancestor took.
std::array<int, kNumJoints> resolve_map(const io::BvhMotion& motion, const JointMap& map,
                                        const std::string& where) {
  std::array<int, kNumJoints> index;
  std::set<int> used;
  for (int j = 0; j < kNumJoints; ++j) {
    index[j] = -1;
    if (map.source[j].empty()) continue;
    index[j] = find_source_joint(motion, map.source[j]);
    if (index[j] < 0)
      fail(where, "joint map '" + map.naming + "' gives " + geo::smpl::kJointNames[j] + " = '" +
                      map.source[j] + "', which the file does not have");
    if (!used.insert(index[j]).second)
      fail(where, "joint map '" + map.naming + "' uses source joint '" + map.source[j] + "' twice");
  }
  for (int j : kRequired)
    if (index[j] < 0)
      fail(where, "joint map '" + map.naming + "' leaves " + geo::smpl::kJointNames[j] +
                      " unmapped; the root, head and wrists are required");
  auto is_ancestor = [&](int a, int b) {
    for (int k = motion.joints[b].parent; k >= 0; k = motion.joints[k].parent)
      if (k == a) return true;
    return false;
  };
  for (int j = 1; j < kNumJoints; ++j) {
    if (index[j] < 0) continue;
    int a = geo::smpl::kParents[j];
    while (index[a] < 0) a = geo::smpl::kParents[a];
    if (!is_ancestor(index[a], index[j]))
      fail(where, std::string("joint map '") + map.naming + "': " + geo::smpl::kJointNames[j] + " = '" +
                      map.source[j] + "' does not descend from " + geo::smpl::kJointNames[a] + " = '" +
                      map.source[a] + "' in the file");
  }
  return index;
}

// Sum of bone lengths from source joint `from` up to its ancestor `to`.
double chain_length(const io::BvhMotion& motion, int from, int to) {
  double length = 0;
  for (int k = from; k >= 0 && k != to; k = motion.joints[k].parent) {
    const double* o = motion.joints[k].offset;
    length += std::sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2]);
  }
  return length;
}

// y-up to z-up: +90 degrees about x, (x, y, z) -> (x, -z, y).
at::Tensor y_up_to_z_up() {
  return at::tensor({1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0}, at::kDouble).reshape({3, 3});
}

}  // namespace

JointMap detect_joint_map(const io::BvhMotion& motion, const std::string& where) {
  std::set<std::string> present;
  for (const auto& joint : motion.joints) present.insert(strip_namespace(joint.name));
  const KnownNaming* closest = nullptr;
  std::vector<std::string> closest_missing;
  for (const auto& naming : kNamings) {
    std::vector<std::string> missing;
    for (const char* name : naming.joints)
      if (*name && !present.count(name)) missing.push_back(name);
    if (missing.empty()) {
      JointMap map;
      map.naming = naming.name;
      for (int j = 0; j < kNumJoints; ++j) map.source[j] = naming.joints[j];
      return map;
    }
    if (!closest || missing.size() < closest_missing.size()) {
      closest = &naming;
      closest_missing = missing;
    }
  }
  std::string list;
  for (size_t i = 0; i < closest_missing.size() && i < 6; ++i) list += (i ? ", " : "") + closest_missing[i];
  if (closest_missing.size() > 6) list += ", ...";
  fail(where, "unknown skeleton naming (closest: " + std::string(closest->name) + ", which lacks " + list +
                  "); pass a joint map with --map");
}

JointMap load_joint_map(const std::string& path) {
  nlohmann::json json;
  try {
    json = nlohmann::json::parse(read_file(path));
  } catch (const nlohmann::json::exception& e) {
    fail(path, std::string("invalid JSON: ") + e.what());
  }
  if (!json.is_object()) fail(path, "expected a JSON object {\"pelvis\": \"Hips\", ...}");
  JointMap map;
  map.naming = path;
  std::set<std::string> known(geo::smpl::kJointNames.begin(), geo::smpl::kJointNames.end());
  for (auto it = json.begin(); it != json.end(); ++it)
    if (!known.count(it.key()))
      fail(path + "[" + it.key() + "]", "not an SMPL joint name (pelvis, l_hip, ..., r_wrist)");
  for (int j = 0; j < kNumJoints; ++j) {
    const char* name = geo::smpl::kJointNames[j];
    if (!json.contains(name))
      fail(path, std::string("missing key '") + name + "' (use null for a missing joint)");
    const auto& value = json[name];
    if (value.is_null()) continue;
    if (!value.is_string()) fail(path + "[" + name + "]", "expected a source joint name or null");
    map.source[j] = value.get<std::string>();
  }
  return map;
}

UnitChoice detect_units(const io::BvhMotion& motion, const JointMap& map, const std::string& where) {
  auto index = resolve_map(motion, map, where);
  if (index[kLeftAnkle] < 0)
    fail(where, "cannot measure the skeleton height without a left ankle; pass --scale");
  const double height = chain_length(motion, index[kLeftAnkle], index[0]) +
                        chain_length(motion, index[geo::smpl::kHead], index[0]);
  struct Unit {
    double lo, hi, metres;
    const char* name;
  };
  const Unit units[] = {{0.5, 3, 1.0, "metres"},
                        {10, 50, 0.056444, "CMU units"},
                        {50, 300, 0.01, "centimetres"},
                        {500, 3000, 0.001, "millimetres"}};
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.4g", height);
  for (const auto& unit : units)
    if (height >= unit.lo && height < unit.hi)
      return {unit.metres, unit.name, std::string(unit.name) + " (auto: skeleton height " + buf + " units)"};
  fail(where, std::string("cannot tell the units from a skeleton height of ") + buf +
                  " (ankle to head along the bones); pass --scale");
}

ResampledMotion resample(const at::Tensor& local_rotations, const at::Tensor& trans, double fps_in,
                         double fps_out) {
  if (!(fps_in > 0)) fail("resample", "source frame rate must be positive");
  if (std::abs(fps_in - std::round(fps_in)) <= 1e-3 * fps_in) fps_in = std::round(fps_in);
  const int64_t T = local_rotations.size(0);
  const double ratio = fps_in / fps_out;
  char buf[64];
  if (std::abs(ratio - std::round(ratio)) < 1e-9 && std::round(ratio) >= 1) {
    const int64_t stride = int64_t(std::round(ratio));
    if (stride == 1) return {local_rotations, trans, "as is"};
    auto idx = at::arange(0, T, stride, at::kLong);
    std::snprintf(buf, sizeof buf, "stride %lld from %g fps", (long long)stride, fps_in);
    return {local_rotations.index_select(0, idx), trans.index_select(0, idx), buf};
  }
  std::snprintf(buf, sizeof buf, "slerp from %g fps", fps_in);
  if (T < 2) return {local_rotations, trans, buf};
  const int64_t n = int64_t(std::floor((T - 1) * fps_out / fps_in + 1e-9)) + 1;
  auto u = at::arange(n, at::kDouble) * ratio;
  auto i0 = at::clamp(at::floor(u).to(at::kLong), 0, T - 2);
  auto a = (u - i0.to(at::kDouble)).clamp(0, 1);
  auto i1 = i0 + 1;
  auto q = geo::matrix_to_quaternion(local_rotations.to(at::kDouble));
  auto joints = local_rotations.size(1);
  auto q_out =
      geo::quaternion_slerp(q.index_select(0, i0), q.index_select(0, i1), a.unsqueeze(1).expand({n, joints}));
  auto t = trans.to(at::kDouble);
  auto w = a.unsqueeze(1);
  auto t_out = t.index_select(0, i0) * (1 - w) + t.index_select(0, i1) * w;
  return {geo::quaternion_to_matrix(q_out), t_out, buf};
}

BvhRetargetResult retarget_bvh(const io::BvhMotion& motion, const std::string& where,
                               const BvhRetargetOptions& options) {
  BvhRetargetResult result;
  result.map = options.map ? *options.map : detect_joint_map(motion, where);
  auto index = resolve_map(motion, result.map, where);
  if (options.scale > 0) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "%g", options.scale);
    result.units = {options.scale, std::string("--scale ") + buf, std::string(buf) + " m per unit (--scale)"};
  } else {
    result.units = detect_units(motion, result.map, where);
  }
  result.source_fps = motion.fps();
  result.source_frames = motion.num_frames();
  if (result.source_frames < 2)
    fail(where, "needs at least 2 frames, has " + std::to_string(result.source_frames));
  if (!(result.source_fps > 0)) fail(where, "frame time must be positive");

  const double s = result.units.metres_per_unit;
  const int64_t T = result.source_frames;
  auto A = y_up_to_z_up();
  auto source_skeleton = motion.skeleton();
  auto source_local = motion.local_rotations().to(at::kDouble);
  auto source_global = geo::forward_kinematics(source_skeleton, source_local).global_rotations;
  auto source_positions = at::matmul(motion.joint_positions().to(at::kDouble) * s, A.t());
  auto source_rest = source_skeleton.rest_positions().to(at::kDouble) * s;

  // Global rotation and rest position per SMPL joint; a missing joint copies its parent's.
  std::vector<at::Tensor> global(kNumJoints), rest(kNumJoints), local(kNumJoints), offsets(kNumJoints);
  for (int j = 0; j < kNumJoints; ++j) {
    const int p = geo::smpl::kParents[j];
    if (index[j] >= 0) {
      global[j] = at::matmul(A, source_global.select(1, index[j]));
      rest[j] = source_rest[index[j]];
    } else {
      global[j] = global[p];
      rest[j] = rest[p];
    }
    local[j] = p < 0 ? global[j] : at::matmul(global[p].transpose(-1, -2), global[j]);
    offsets[j] = p < 0 ? at::zeros({3}, at::kDouble) : rest[j] - rest[p];
  }
  geo::Skeleton skeleton;
  skeleton.names.assign(geo::smpl::kJointNames.begin(), geo::smpl::kJointNames.end());
  skeleton.parents.assign(geo::smpl::kParents.begin(), geo::smpl::kParents.end());
  skeleton.offsets = at::stack(offsets);
  auto local_rotations = at::stack(local, 1);
  auto trans = source_positions.select(1, index[0]).clone();  // root offset is zero

  std::vector<int64_t> mapped, mapped_source;
  for (int j = 0; j < kNumJoints; ++j)
    if (index[j] >= 0) {
      mapped.push_back(j);
      mapped_source.push_back(index[j]);
    }
  auto fk = geo::forward_kinematics(skeleton, local_rotations, trans).positions;
  auto error = (fk.index_select(1, at::tensor(mapped, at::kLong)) -
                source_positions.index_select(1, at::tensor(mapped_source, at::kLong)))
                   .norm(2, -1);
  result.fk_error = error.max().item<double>();

  auto resampled = resample(local_rotations, trans, result.source_fps);
  result.resampling = resampled.method;
  if (resampled.local_rotations.size(0) < 2)
    fail(where, "too short: " + std::to_string(T) + " frames give fewer than 2 at 60 fps");
  result.sequence = build_sequence(resampled.local_rotations, resampled.trans, skeleton, kTargetFps, true);
  result.sequence.fk_error = result.fk_error;
  return result;
}

}  // namespace sage::data
