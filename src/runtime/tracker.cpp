// sage::Tracker on the engine alone (no LibTorch): resamples pushed poses onto the model's
// 60 fps grid, builds the sparse features frame by frame, runs the online pipeline
// (engine/stream.h), locks head and wrists to the tracked points and places the body.
#include "sage/tracker.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <mutex>
#include <thread>

#include "engine/body.h"
#include "engine/calibration.h"
#include "engine/config.h"
#include "engine/foot_lock.h"
#include "engine/ik.h"
#include "engine/model.h"
#include "engine/stream.h"
#include "engine/t_pose.h"
#include "engine/weights.h"
#include "engine/world.h"
#include "core/files.h"
#include "core/limits.h"
#include "format/gltf.h"
#include "format/model_archive.h"
#include "sage/error.h"

namespace sage {
namespace {

namespace en = engine;

// The longest gap interpolated across (TrackerOptions::max_gap_seconds): 600 model frames.
constexpr double kMaxGapSeconds = 10.0;
// Timestamps beyond 1e10 s (317 years of seconds; Unix time is 1.8e9) are input errors: kept,
// one would make every later push stale, and a double no longer resolves a 60 fps tick there.
constexpr double kMaxTimestampSeconds = 1e10;

// The most threads a push may use: the cores this machine runs at once. More helpers than
// cores only take turns on them (4096 on 2 cores took seconds a push).
int max_threads() { return int(std::max(1u, std::thread::hardware_concurrency())); }

// The public enum and the C API's constants hold engine::World's conventions in its order.
static_assert(int(WorldConvention::Amass) == int(en::World::Amass) &&
              int(WorldConvention::OpenXR) == int(en::World::OpenXR) &&
              int(WorldConvention::Unity) == int(en::World::Unity));

en::World world_of(WorldConvention c) {
  switch (c) {
    case WorldConvention::Amass: return en::World::Amass;
    case WorldConvention::OpenXR: return en::World::OpenXR;
    case WorldConvention::Unity: return en::World::Unity;
  }
  fail("tracker options", "unknown world convention");
}

void check_pose(const TrackedPose& pose, const char* device) {
  for (float v : pose.position) {
    if (!std::isfinite(v)) fail(std::string("push: ") + device + " position", "not finite");
    if (std::fabs(v) > kMaxPositionMetres)
      fail(std::string("push: ") + device + " position",
           std::to_string(v) + " m is beyond the " + std::to_string(int(kMaxPositionMetres)) +
               " m a tracked space can span (positions are in metres)");
  }
  double n2 = 0;
  for (float v : pose.rotation) {
    if (!std::isfinite(v)) fail(std::string("push: ") + device + " rotation", "not finite");
    n2 += double(v) * v;
  }
  if (n2 < 1e-12) fail(std::string("push: ") + device + " rotation", "zero quaternion");
}

std::array<float, 4> xyzw(const en::Quat& q) { return {float(q[1]), float(q[2]), float(q[3]), float(q[0])}; }

std::array<float, 3> floats(const en::Vec3& v) { return {float(v[0]), float(v[1]), float(v[2])}; }

// The model file's configuration (with `diffusion_steps` DDIM steps when > 0) and weights.
en::Model load_model(const std::string& path, const TrackerOptions& options, std::string& meta_json) {
  en::ModelWeights file = en::read_model_weights(path);
  engine::ModelConfig config = file.config();
  config.override_inference_steps(options.diffusion_steps,
                                  path + " with diffusion_steps=" + std::to_string(options.diffusion_steps));
  meta_json = std::move(file.meta_json);
  return en::Model(config, file.weights, en::resolve_backend(options.backend, "tracker options: backend"));
}

// The body motion is placed on: `skeleton_path`'s when given, else the model file's meta.
en::Body model_body(const std::string& model_path, const std::string& meta_json,
                    const std::string& skeleton_path) {
  if (!skeleton_path.empty()) return en::read_body(skeleton_path);
  if (auto body = en::body_from_model_meta(meta_json, model_path)) return *body;
  fail(model_path,
       "the model file carries no skeleton (meta.skeleton_offsets); pass a "
       "skeleton npz (prepared sequence or body model) in the tracker options");
}

}  // namespace

BodyMeasurement calibrate_body(const std::string& model_path,
                               const std::vector<std::array<TrackedPose, 3>>& poses, WorldConvention frame,
                               const std::string& body_path, const std::string& skeleton_path) {
  require_not_an_input(body_path, {model_path, skeleton_path}, "calibrate_body: body_path");
  const en::Body body =
      model_body(model_path, format::read_model_header(model_path).meta_json, skeleton_path);
  const en::WorldChange change = en::world_change(world_of(frame));
  std::array<std::vector<en::Vec3>, 3> positions;  // AMASS frame
  for (const auto& sample : poses) {
    if (!sample[0].valid || !sample[1].valid || !sample[2].valid) continue;  // tracking lost
    for (size_t d = 0; d < 3; ++d) {
      const auto& p = sample[d].position;
      positions[d].push_back(en::rotate(change.world, {p[0], p[1], p[2]}));
    }
  }
  const en::BodyCalibration c =
      en::calibrate_body(body, positions[0].data(), positions[1].data(), positions[2].data(),
                         int64_t(positions[0].size()), "calibrate_body");
  write_file_atomic(body_path, en::body_file_json(c, model_path, "calibrate_body"));
  BodyMeasurement m;
  m.samples = c.samples;
  m.head_height = c.head_height;
  m.height = c.height;
  m.wrist_span = c.wrist_span;
  m.arms_measured = c.arms_measured;
  m.scale = c.scale;
  m.arm_scale = c.arm_scale;
  return m;
}

struct Tracker::Impl {
  std::optional<en::Model> model;
  std::optional<en::Stream> stream;
  std::optional<en::FootLock> foot_lock;  // when options.foot_lock
  en::Body body;                          // AMASS frame, the model's rest frames
  en::TPose t_pose;                       // the body as the caller sees it (engine/t_pose.h)
  en::WorldChange change;
  TrackerOptions options;
  double frame_time = 1.0 / 60.0;
  mutable std::mutex mutex;

  // The last pushed poses (AMASS frame): quaternions (w, x, y, z) and positions.
  bool has_last = false;
  double last_time = 0;
  std::array<en::Quat, 3> last_quats{};
  std::array<en::Vec3, 3> last_positions{};
  // 60 fps grid: tick n lies at grid_origin + n * frame_time. The loop works in time relative
  // to the origin, so that timestamps of any magnitude (nanoseconds since the epoch taken as
  // seconds, say) still advance tick by tick.
  double grid_origin = 0;
  int64_t next_tick = 0;
  // The previous model frame's observed joints, for the rotation and position changes.
  bool has_previous = false;
  en::Mat3 previous_rotations[3];
  en::Vec3 previous_positions[3];
  // Per-frame buffers.
  std::vector<float> features, motion;
  std::array<en::Mat3, 22> local, local_t_pose;
  en::Posed posed;
  bool has_body = false;
  BodyPose body_pose;

  void restart(double time) {
    stream->reset();
    if (foot_lock) foot_lock->reset();
    has_previous = false;
    grid_origin = time;
    next_tick = 0;
  }

  // Runs one model frame on the observed joints (AMASS frame).
  void step(double time, const std::array<en::Quat, 3>& quats, const std::array<en::Vec3, 3>& positions) {
    en::Mat3 rotations[3];
    for (int i = 0; i < 3; ++i) rotations[i] = en::quaternion_to_matrix(quats[size_t(i)]);
    double sparse[54];
    en::sparse_frame(rotations, positions.data(), has_previous ? previous_rotations : nullptr,
                     has_previous ? previous_positions : nullptr, sparse);
    std::copy(sparse, sparse + 54, features.begin());  // float32, as the networks take them
    std::copy(rotations, rotations + 3, previous_rotations);
    std::copy(positions.begin(), positions.end(), previous_positions);
    has_previous = true;
    stream->push(features.data(), motion.data());
    // A body the model could not compute is never kept, nor is the history that led to it.
    if (!std::all_of(motion.begin(), motion.end(), [](float v) { return std::isfinite(v); })) {
      restart(time);
      fail("push",
           "the model produced non-finite values for this pose; its motion history was "
           "restarted and the previous body kept");
    }
    for (int j = 0; j < 22; ++j) {
      double d6[6];
      std::copy(motion.begin() + j * 6, motion.begin() + j * 6 + 6, d6);
      local[size_t(j)] = en::sixd_to_matrix(d6);
    }
    if (options.ik) {
      const en::TrackedFrame targets{
          {rotations[0], positions[0]}, {rotations[1], positions[1]}, {rotations[2], positions[2]}};
      en::lock_frame(body, targets, local.data());
    }
    en::place_by_head(body, local.data(), positions[0], posed);
    if (foot_lock) foot_lock->apply(local.data(), posed);
    en::place_folded_joints(t_pose, posed.position.data());  // where get_skeleton's FK puts them

    // Relative to the T-pose, then out of the AMASS frame: positions W^T p, global rotations
    // W^T R B^T, local B L B^T.
    en::to_t_pose(t_pose, local.data(), local_t_pose.data());
    body_pose.timestamp = time;
    body_pose.frame_index += 1;
    for (int j = 0; j < 22; ++j) {
      const en::Mat3 l = en::mul(en::mul(change.joint, local_t_pose[size_t(j)]), en::transpose(change.joint));
      body_pose.local_rotations[size_t(j)] = xyzw(en::matrix_to_quaternion(l));
      body_pose.joint_positions[size_t(j)] =
          floats(en::rotate(en::transpose(change.world), posed.position[size_t(j)]));
    }
    body_pose.root_position = body_pose.joint_positions[0];
    const en::Mat3 root_global = en::mul(posed.global[0], en::transpose(t_pose.frames[0]));
    const en::Mat3 root = en::mul(en::transpose_mul(change.world, root_global), en::transpose(change.joint));
    body_pose.root_rotation = xyzw(en::matrix_to_quaternion(root));
    has_body = true;
  }
};

Tracker::Tracker(const std::string& model_path, const TrackerOptions& options)
    : impl_(std::make_unique<Impl>()) {
  auto& s = *impl_;
  s.options = options;
  s.change = en::world_change(world_of(options.frame));
  if (options.device != "cpu")
    fail("tracker options", "device '" + options.device + "': the tracker runs on the CPU (the engine)");
  if (options.threads < 0 || options.threads > max_threads())
    fail("tracker options", "threads must be in [0, " + std::to_string(max_threads()) +
                                "] (this machine's cores; 0: one per core), got " +
                                std::to_string(options.threads));
  if (options.diffusion_steps < 0) fail("tracker options", "diffusion_steps must be >= 0");
  if (options.realtime_priority < 0 || options.realtime_priority > 99)
    fail("tracker options",
         "realtime_priority must be in [0, 99] (0: off), got " + std::to_string(options.realtime_priority));
  if (!(options.init_noise_sigma >= 0 && options.init_noise_sigma <= 10))
    fail("tracker options", "init_noise_sigma must be in [0, 10] (the paper samples with 0.01), got " +
                                std::to_string(options.init_noise_sigma));
  if (!(options.max_gap_seconds > 0) || options.max_gap_seconds > kMaxGapSeconds)
    fail("tracker options", "max_gap_seconds must be in (0, " + std::to_string(int(kMaxGapSeconds)) +
                                "] (a gap is interpolated tick by tick), got " +
                                std::to_string(options.max_gap_seconds));
  std::string meta_json;
  s.model.emplace(load_model(model_path, options, meta_json));
  s.body = model_body(model_path, meta_json, options.skeleton_path);
  if (!options.body_path.empty()) s.body = en::scaled_body(s.body, en::read_body_file(options.body_path));
  s.t_pose = en::t_pose(s.body);
  if (options.foot_lock) s.foot_lock.emplace(s.body);
  const auto& config = s.model->config();
  en::Stream::Options stream;
  stream.init_noise_sigma = options.init_noise_sigma;
  stream.seed = options.seed;
  stream.refine = options.refiner.value_or(config.refiner.on_by_default);
  stream.smooth = options.smoothing;
  stream.threads = options.threads > 0 ? options.threads : max_threads();
  stream.realtime_priority = options.realtime_priority;
  s.stream.emplace(*s.model, stream);
  s.features.resize(size_t(config.sparse_dim()));
  s.motion.resize(size_t(config.motion_dim()));
}

Tracker::~Tracker() = default;

PushResult Tracker::push(double timestamp, const TrackedPose& head, const TrackedPose& left,
                         const TrackedPose& right) {
  if (!std::isfinite(timestamp)) fail("push", "timestamp is not finite");
  if (std::fabs(timestamp) > kMaxTimestampSeconds)
    fail("push", "timestamp " + format_number(timestamp) +
                     " s is beyond the 1e10 s a clock in seconds reaches (timestamps are in seconds)");
  const TrackedPose* poses[3] = {&head, &left, &right};
  const char* names[3] = {"head", "left wrist", "right wrist"};
  for (int i = 0; i < 3; ++i)
    if (poses[i]->valid) check_pose(*poses[i], names[i]);

  auto& s = *impl_;
  std::lock_guard<std::mutex> lock(s.mutex);
  if (s.has_last && timestamp <= s.last_time) return PushResult::IgnoredStale;

  // Devices that lost tracking hold their last pose; before any pose is known there is none.
  std::array<en::Quat, 3> quats;
  std::array<en::Vec3, 3> positions;
  for (int i = 0; i < 3; ++i) {
    if (!poses[i]->valid) {
      if (!s.has_last) fail("push", std::string(names[i]) + " has no valid pose yet");
      quats[size_t(i)] = s.last_quats[size_t(i)];
      positions[size_t(i)] = s.last_positions[size_t(i)];
      continue;
    }
    const auto& r = poses[i]->rotation;
    const auto& p = poses[i]->position;
    const en::Mat3 R = en::quaternion_to_matrix({double(r[3]), double(r[0]), double(r[1]), double(r[2])});
    quats[size_t(i)] = en::matrix_to_quaternion(en::mul(en::mul(s.change.world, R), s.change.joint));
    positions[size_t(i)] = en::rotate(s.change.world, {double(p[0]), double(p[1]), double(p[2])});
  }

  PushResult result = PushResult::Buffered;
  if (!s.has_last) {
    s.restart(timestamp);
  } else if (timestamp - s.last_time > s.options.max_gap_seconds) {
    s.restart(timestamp);
    result = PushResult::Restarted;
  }

  // Every 60 fps tick up to this push, interpolated between the previous push and this one.
  const double eps = en::kTickToleranceSeconds;
  const double now = timestamp - s.grid_origin;  // 0 at a (re)start
  const double last = s.last_time - s.grid_origin;
  while (double(s.next_tick) * s.frame_time <= now + eps) {
    const double t = double(s.next_tick) * s.frame_time;
    ++s.next_tick;
    if (!s.has_last || result == PushResult::Restarted || t >= now - eps) {
      s.step(s.grid_origin + t, quats, positions);
    } else {
      std::array<en::Quat, 3> q;
      std::array<en::Vec3, 3> pos;
      en::interpolate_poses(s.last_quats.data(), s.last_positions.data(), quats.data(), positions.data(), 3,
                            (t - last) / (now - last), q.data(), pos.data());
      s.step(s.grid_origin + t, q, pos);
    }
    if (result == PushResult::Buffered) result = PushResult::Accepted;
  }
  s.has_last = true;
  s.last_time = timestamp;
  s.last_quats = quats;
  s.last_positions = positions;
  return result;
}

bool Tracker::latest(BodyPose& body) const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  if (!impl_->has_body) return false;
  body = impl_->body_pose;
  return true;
}

void Tracker::reset() {
  auto& s = *impl_;
  std::lock_guard<std::mutex> lock(s.mutex);
  s.stream->reset();
  if (s.foot_lock) s.foot_lock->reset();
  s.has_last = false;
  s.has_body = false;
  s.has_previous = false;
  s.body_pose = BodyPose();
}

std::vector<int> Tracker::skeleton_parents() const {
  return std::vector<int>(impl_->body.parents.begin(), impl_->body.parents.end());
}

std::vector<std::array<float, 3>> Tracker::skeleton_offsets() const {
  // Joint offsets live in their parent's frame (B o); the root's is a rest position in the
  // world (W^T o).
  const auto& s = *impl_;
  std::vector<std::array<float, 3>> out(22);
  const auto& offsets = s.t_pose.body.offsets;
  out[0] = floats(en::rotate(en::transpose(s.change.world), offsets[0]));
  for (size_t j = 1; j < 22; ++j) out[j] = floats(en::rotate(s.change.joint, offsets[j]));
  return out;
}

const std::array<const char*, 22>& Tracker::joint_names() { return en::smpl::kJointNames; }

void Tracker::write_glb(const std::string& path, const std::vector<BodyPose>& bodies) const {
  const auto& s = *impl_;
  if (bodies.empty()) fail(path, "glTF export: no bodies to write");
  // Back into the model's (AMASS) frame: local B^T L B, positions W p; then y-up, as `sage
  // infer` writes: only the root's rotation and position see the world.
  const en::Mat3 y_up{1, 0, 0, 0, 0, 1, 0, -1, 0};  // (x, y, z) -> (x, z, -y)
  auto quaternion = [](const std::array<float, 4>& q) { return en::Quat{q[3], q[0], q[1], q[2]}; };
  format::GltfMotion motion;
  for (size_t j = 0; j < 22; ++j) {
    motion.names.emplace_back(en::smpl::kJointNames[j]);
    motion.parents.push_back(s.body.parents[j]);
    motion.offsets.push_back(s.t_pose.body.offsets[j]);
  }
  motion.fps = 1.0 / s.frame_time;
  for (const BodyPose& body : bodies) {
    for (size_t j = 0; j < 22; ++j) {
      en::Mat3 local = en::mul(
          en::transpose_mul(s.change.joint, en::quaternion_to_matrix(quaternion(body.local_rotations[j]))),
          s.change.joint);
      if (j == 0) local = en::mul(y_up, local);
      const en::Quat q = en::matrix_to_quaternion(local);
      motion.rotations.push_back({q[1], q[2], q[3], q[0]});
    }
    const en::Vec3 root{body.root_position[0], body.root_position[1], body.root_position[2]};
    motion.root_positions.push_back(en::rotate(y_up, en::rotate(s.change.world, root)));
  }
  format::write_glb(path, motion);
}

}  // namespace sage
