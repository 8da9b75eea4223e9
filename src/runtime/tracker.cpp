// sage::Tracker: resamples pushed poses onto the model's 60 fps grid, builds the sparse features
// incrementally and runs the online pipeline frame by frame with the refiner state carried.
#include "sage/tracker.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <mutex>

#include "model/runtime.h"
#include "data/features.h"
#include "eval/export.h"
#include "geometry/fk.h"
#include "geometry/ik.h"
#include "geometry/rotation.h"
#include "io/model_file.h"
#include "io/recording.h"
#include "engine/config.h"
#include "model/model_loading.h"
#include "sage/error.h"

namespace sage {
namespace {

// The longest gap interpolated across (TrackerOptions::max_gap_seconds): 600 model frames.
constexpr double kMaxGapSeconds = 10.0;
// Tracked positions farther from the origin are input errors (units, uninitialised memory).
constexpr double kMaxPositionMetres = 1e4;

io::TrackerFrame to_tracker_frame(WorldConvention c) {
  switch (c) {
    case WorldConvention::Amass: return io::TrackerFrame::Amass;
    case WorldConvention::OpenXR: return io::TrackerFrame::OpenXR;
    case WorldConvention::Unity: return io::TrackerFrame::Unity;
  }
  fail("tracker options", "unknown world convention");
}

// The model's skeleton: an explicit npz, else the one the model file's meta carries.
geo::Skeleton model_skeleton(const io::ModelFile& file, const std::string& model_path,
                             const std::string& skeleton_path) {
  if (!skeleton_path.empty()) return eval::read_skeleton(skeleton_path);
  auto skeleton = eval::skeleton_from_model_meta(file.meta_json, model_path);
  if (!skeleton)
    fail(model_path, "the model file carries no skeleton (meta.skeleton_offsets); pass a "
                     "skeleton npz (prepared sequence or body model) in the tracker options");
  return *skeleton;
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

std::array<float, 4> xyzw(const at::Tensor& wxyz) {
  auto q = wxyz.to(at::kDouble).contiguous();
  const double* d = q.data_ptr<double>();
  return {float(d[1]), float(d[2]), float(d[3]), float(d[0])};
}

}  // namespace

struct Tracker::Impl {
  model::SageModel model{nullptr};
  std::unique_ptr<model::SageStream> stream;
  geo::Skeleton skeleton;  // AMASS frame
  geo::IkBody ik_body;     // the same body for the tracked-point lock
  io::TrackerFrame frame = io::TrackerFrame::Amass;
  TrackerOptions options;
  double frame_time = 1.0 / 60.0;
  mutable std::mutex mutex;

  // The last pushed poses (AMASS frame, wxyz quaternions (3,4) and positions (3,3), float64).
  bool has_last = false;
  double last_time = 0;
  at::Tensor last_quats, last_positions;
  // 60 fps grid: tick n lies at grid_origin + n * frame_time. The loop works in time relative
  // to the origin, so that timestamps of any magnitude (nanoseconds since the epoch taken as
  // seconds, say) still advance tick by tick.
  double grid_origin = 0;
  int64_t next_tick = 0;
  // The previous model frame's observed joints, for the rotation and position changes.
  at::Tensor previous_rotations, previous_positions;
  bool has_body = false;
  BodyPose body;

  void restart(double time) {
    stream->reset();
    previous_rotations = at::Tensor();
    previous_positions = at::Tensor();
    grid_origin = time;
    next_tick = 0;
  }

  // The tracked-point lock of one frame's local rotations (1,22,3,3) float64 towards the
  // observed rotations (3,3,3) and positions (3,3), in place.
  void lock(at::Tensor& local_rotations, const at::Tensor& rotations,
            const at::Tensor& positions) const {
    auto R = rotations.to(torch::kDouble).contiguous();
    auto P = positions.to(torch::kDouble).contiguous();
    geo::lock_frame(ik_body, geo::tracked_frame(R.data_ptr<double>(), P.data_ptr<double>()), reinterpret_cast<geo::Mat3*>(local_rotations.data_ptr<double>()));
  }

  // Runs one model frame on observed joints (3,4) quaternions and (3,3) positions, AMASS frame.
  void step(double time, const at::Tensor& quats, const at::Tensor& positions) {
    at::Tensor rotations = geo::quaternion_to_matrix(quats);
    at::Tensor features =
        previous_rotations.defined()
            ? data::sparse_features(rotations.unsqueeze(0), positions.unsqueeze(0),
                                    previous_rotations, previous_positions)
            : data::sparse_features(rotations.unsqueeze(0), positions.unsqueeze(0));
    previous_rotations = rotations;
    previous_positions = positions;
    at::Tensor motion = stream->push(features.squeeze(0).to(torch::kFloat)).to(torch::kCPU);
    // A body the model could not compute is never kept, nor is the history that led to it.
    if (!at::isfinite(motion).all().item<bool>()) {
      restart(time);
      fail("push", "the model produced non-finite values for this pose; its motion history was "
                   "restarted and the previous body kept");
    }

    at::Tensor local_rotations =
        geo::sixd_to_matrix(motion.to(torch::kDouble).view({1, 22, 6})).contiguous();
    if (options.ik) lock(local_rotations, rotations, positions);
    eval::PlacedMotion placed = eval::place_rotations(
        local_rotations, positions.select(0, 0).unsqueeze(0), skeleton);
    at::Tensor local = io::local_rotation_from_amass(placed.local_rotations.squeeze(0), frame);
    at::Tensor world = io::position_from_amass(placed.positions.squeeze(0), frame).contiguous();
    at::Tensor root_global = io::rotation_from_amass(placed.local_rotations.select(1, 0).squeeze(0), frame);
    at::Tensor local_q = geo::matrix_to_quaternion(local);
    at::Tensor root_q = geo::matrix_to_quaternion(root_global);

    body.timestamp = time;
    body.frame_index += 1;
    const double* p = world.data_ptr<double>();
    for (int j = 0; j < 22; ++j) {
      body.local_rotations[j] = xyzw(local_q[j]);
      for (int k = 0; k < 3; ++k) body.joint_positions[j][k] = float(p[j * 3 + k]);
    }
    body.root_position = body.joint_positions[0];
    body.root_rotation = xyzw(root_q);
    has_body = true;
  }
};

Tracker::Tracker(const std::string& model_path, const TrackerOptions& options)
    : impl_(std::make_unique<Impl>()) {
  auto& s = *impl_;
  s.options = options;
  s.frame = to_tracker_frame(options.frame);
  if (options.threads > 0) configure_threads(options.threads);
  if (options.diffusion_steps < 0) fail("tracker options", "diffusion_steps must be >= 0");
  if (!(options.init_noise_sigma >= 0 && options.init_noise_sigma <= 10))
    fail("tracker options", "init_noise_sigma must be in [0, 10] (the paper samples with 0.01), got " +
                                std::to_string(options.init_noise_sigma));
  if (!(options.max_gap_seconds > 0) || options.max_gap_seconds > kMaxGapSeconds)
    fail("tracker options", "max_gap_seconds must be in (0, " + std::to_string(int(kMaxGapSeconds)) +
                                "] (a gap is interpolated tick by tick), got " +
                                std::to_string(options.max_gap_seconds));
  c10::Device device = parse_device(options.device);
  io::ModelFile file = io::load_model_file(model_path);
  if (options.diffusion_steps > 0) {
    model::ModelConfig config = model::parse_model_config(file.config_json, model_path);
    config.diffusion.inference_steps = options.diffusion_steps;
    config.validate(model_path + " with diffusion_steps=" + std::to_string(options.diffusion_steps));
    file.config_json = model::model_config_document(config);
  }
  s.model = model::sage_model_from_file(file, device, model_path);
  s.skeleton = model_skeleton(file, model_path, options.skeleton_path);
  s.skeleton.offsets = s.skeleton.offsets.to(torch::kDouble);
  if (options.ik) s.ik_body = geo::ik_body(s.skeleton, model_path.c_str());
  model::InferenceOptions inference;
  inference.init_noise_sigma = options.init_noise_sigma;
  inference.refine = options.refiner;
  inference.backend = options.backend;
  if (options.init_noise_sigma > 0) inference.generator = model::make_generator(options.seed);
  s.stream = std::make_unique<model::SageStream>(s.model, inference);
}

Tracker::~Tracker() = default;

PushResult Tracker::push(double timestamp, const TrackedPose& head, const TrackedPose& left,
                         const TrackedPose& right) {
  if (!std::isfinite(timestamp)) fail("push", "timestamp is not finite");
  const TrackedPose* poses[3] = {&head, &left, &right};
  const char* names[3] = {"head", "left wrist", "right wrist"};
  for (int i = 0; i < 3; ++i)
    if (poses[i]->valid) check_pose(*poses[i], names[i]);

  auto& s = *impl_;
  std::lock_guard<std::mutex> lock(s.mutex);
  c10::InferenceMode guard;
  if (s.has_last && timestamp <= s.last_time) return PushResult::IgnoredStale;

  // Devices that lost tracking hold their last pose; before any pose is known there is none.
  at::Tensor quats = torch::empty({3, 4}, torch::kDouble);
  at::Tensor positions = torch::empty({3, 3}, torch::kDouble);
  for (int i = 0; i < 3; ++i) {
    if (!poses[i]->valid) {
      if (!s.has_last) fail("push", std::string(names[i]) + " has no valid pose yet");
      quats[i] = s.last_quats[i];
      positions[i] = s.last_positions[i];
      continue;
    }
    const auto& r = poses[i]->rotation;
    const auto& p = poses[i]->position;
    at::Tensor R = geo::quaternion_to_matrix(
        torch::tensor({double(r[3]), double(r[0]), double(r[1]), double(r[2])}, torch::kDouble));
    quats[i] = geo::matrix_to_quaternion(io::rotation_to_amass(R, s.frame));
    positions[i] = io::position_to_amass(
        torch::tensor({double(p[0]), double(p[1]), double(p[2])}, torch::kDouble), s.frame);
  }

  PushResult result = PushResult::Buffered;
  if (!s.has_last) {
    s.restart(timestamp);
  } else if (timestamp - s.last_time > s.options.max_gap_seconds) {
    s.restart(timestamp);
    result = PushResult::Restarted;
  }

  // Every 60 fps tick up to this push, interpolated between the previous push and this one.
  // Timestamps written with fewer digits than a double holds still land on their tick.
  const double eps = 1e-6;
  const double now = timestamp - s.grid_origin;  // 0 at a (re)start
  const double last = s.last_time - s.grid_origin;
  while (double(s.next_tick) * s.frame_time <= now + eps) {
    const double t = double(s.next_tick) * s.frame_time;
    ++s.next_tick;
    if (!s.has_last || result == PushResult::Restarted || t >= now - eps) {
      s.step(s.grid_origin + t, quats, positions);
    } else {
      const double u = (t - last) / (now - last);
      at::Tensor uu = torch::full({3}, u, torch::kDouble);  // one fraction per device
      at::Tensor q = geo::quaternion_slerp(s.last_quats, quats, uu);
      at::Tensor pos = s.last_positions + (positions - s.last_positions) * u;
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
  body = impl_->body;
  return true;
}

void Tracker::reset() {
  auto& s = *impl_;
  std::lock_guard<std::mutex> lock(s.mutex);
  s.stream->reset();
  s.has_last = false;
  s.has_body = false;
  s.previous_rotations = at::Tensor();
  s.previous_positions = at::Tensor();
  s.body = BodyPose();
}

std::vector<int> Tracker::skeleton_parents() const { return impl_->skeleton.parents; }

std::vector<std::array<float, 3>> Tracker::skeleton_offsets() const {
  // Joint offsets live in their parent's frame; the root's is a rest position in the world.
  at::Tensor offsets = io::joint_offset_from_amass(impl_->skeleton.offsets, impl_->frame);
  offsets[0] = io::position_from_amass(impl_->skeleton.offsets[0], impl_->frame);
  offsets = offsets.contiguous();
  std::vector<std::array<float, 3>> out(22);
  const double* d = offsets.data_ptr<double>();
  for (int j = 0; j < 22; ++j)
    for (int k = 0; k < 3; ++k) out[j][k] = float(d[j * 3 + k]);
  return out;
}

const std::array<const char*, 22>& Tracker::joint_names() { return geo::smpl::kJointNames; }

}  // namespace sage
