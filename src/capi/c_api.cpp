// The C ABI over sage::Tracker: every exception stops here and becomes a status code plus a
// per-thread message.
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <exception>
#include <iterator>
#include <memory>
#include <string>
#include <vector>

#include "engine/backend.h"
#include "sage/error.h"
#include "sage/sage.h"
#include "sage/tracker.h"

struct sage_tracker {
  std::unique_ptr<sage::Tracker> tracker;
};

namespace {

thread_local std::string last_error;

sage_status set_error(sage_status status, const std::string& message) {
  last_error = message;
  return status;
}

// File problems get their own codes so engines can tell users what to do.
sage_status status_of(sage::ErrorKind kind) {
  switch (kind) {
    case sage::ErrorKind::File: return SAGE_ERROR_FILE;
    case sage::ErrorKind::ModelVersion: return SAGE_ERROR_MODEL_VERSION;
    case sage::ErrorKind::BadInput: break;
  }
  return SAGE_ERROR_INVALID_ARGUMENT;
}

template <typename F>
sage_status guarded(F&& body) {
  try {
    return body();
  } catch (const sage::Error& e) {
    return set_error(status_of(e.kind()), e.what());
  } catch (const std::exception& e) {
    return set_error(SAGE_ERROR_INTERNAL, e.what());
  } catch (...) {
    return set_error(SAGE_ERROR_INTERNAL, "unknown error");
  }
}

// sizeof a sage_options that ends with `field`: where it ends, padded as the compiler pads it.
#define SAGE_OPTIONS_SIZE_THROUGH(field)                                                               \
  uint32_t((offsetof(sage_options, field) + sizeof(sage_options::field) + alignof(sage_options) - 1) / \
           alignof(sage_options) * alignof(sage_options))

// The sizes sage_options takes: each where an addition of fields ended (sage.h), oldest first.
constexpr uint32_t kOptionsSizes[] = {
    SAGE_OPTIONS_SIZE_THROUGH(skeleton_path), SAGE_OPTIONS_SIZE_THROUGH(use_ik),
    SAGE_OPTIONS_SIZE_THROUGH(body_path),     SAGE_OPTIONS_SIZE_THROUGH(use_smoothing),
    SAGE_OPTIONS_SIZE_THROUGH(use_foot_lock),
};
static_assert(kOptionsSizes[std::size(kOptionsSizes) - 1] == sizeof(sage_options),
              "the last size is this header's");

// The ABI the header promises, checked where libsage is built. On 64-bit targets (x86-64, arm64:
// the layouts sage.h, docs/streaming.md and the C# binding state) every struct's size and offsets
// are pinned: a failure here is an ABI change. Appending a field to sage_options is not (add its
// size to kOptionsSizes); anything else needs SAGE_ABI_VERSION + 1 (CMakeLists.txt).
#if UINTPTR_MAX == UINT64_MAX
static_assert(sizeof(sage_pose) == 32 && offsetof(sage_pose, position) == 0 &&
              offsetof(sage_pose, rotation) == 12 && offsetof(sage_pose, valid) == 28);
static_assert(sizeof(sage_body) == 664 && offsetof(sage_body, timestamp) == 0 &&
              offsetof(sage_body, frame_index) == 8 && offsetof(sage_body, local_rotations) == 16 &&
              offsetof(sage_body, joint_positions) == 368 && offsetof(sage_body, root_position) == 632 &&
              offsetof(sage_body, root_rotation) == 644);
static_assert(sizeof(sage_options) == 88 && offsetof(sage_options, size) == 0 &&
              offsetof(sage_options, threads) == 4 && offsetof(sage_options, device) == 8 &&
              offsetof(sage_options, world) == 16 && offsetof(sage_options, diffusion_steps) == 20 &&
              offsetof(sage_options, use_refiner) == 24 && offsetof(sage_options, init_noise_sigma) == 28 &&
              offsetof(sage_options, seed) == 32 && offsetof(sage_options, max_gap_seconds) == 40 &&
              offsetof(sage_options, skeleton_path) == 48 && offsetof(sage_options, backend) == 56 &&
              offsetof(sage_options, use_ik) == 60 && offsetof(sage_options, body_path) == 64 &&
              offsetof(sage_options, realtime_priority) == 72 &&
              offsetof(sage_options, use_smoothing) == 76 && offsetof(sage_options, use_foot_lock) == 80);
static_assert(kOptionsSizes[0] == 56 && kOptionsSizes[1] == 64 && kOptionsSizes[2] == 72 &&
              kOptionsSizes[3] == 80);
#endif

// Refuses a size sage_options never had, naming `what` and the sizes it takes.
sage_status check_options_size(uint32_t size, const char* what) {
  for (uint32_t known : kOptionsSizes)
    if (size == known) return SAGE_OK;
  std::string sizes = std::to_string(kOptionsSizes[0]);
  for (size_t i = 1; i < std::size(kOptionsSizes); ++i)
    sizes += (i + 1 < std::size(kOptionsSizes) ? ", " : " or ") + std::to_string(kOptionsSizes[i]);
  return set_error(SAGE_ERROR_INVALID_ARGUMENT,
                   std::string(what) + " " + std::to_string(size) + ": expected " + sizes +
                       " (sizeof(sage_options) in the caller's sage.h; sage_options_default sets it)");
}

sage::TrackedPose to_pose(const sage_pose& p) {
  sage::TrackedPose pose;
  std::memcpy(pose.position.data(), p.position, sizeof p.position);
  std::memcpy(pose.rotation.data(), p.rotation, sizeof p.rotation);
  pose.valid = p.valid != 0;
  return pose;
}

}  // namespace

extern "C" {

const char* sage_version(void) { return SAGE_VERSION; }

int32_t sage_abi_version(void) { return SAGE_ABI_VERSION; }

uint32_t sage_struct_size(int32_t kind) {
  switch (kind) {
    case SAGE_STRUCT_POSE: return sizeof(sage_pose);
    case SAGE_STRUCT_BODY: return sizeof(sage_body);
    case SAGE_STRUCT_OPTIONS: return sizeof(sage_options);
  }
  return 0;
}

sage_status sage_options_init(sage_options* options, uint32_t size) {
  if (!options) return set_error(SAGE_ERROR_INVALID_ARGUMENT, "options is NULL");
  return guarded([&] {
    if (check_options_size(size, "sage_options_init: size") != SAGE_OK) return SAGE_ERROR_INVALID_ARGUMENT;
    sage_options defaults{};
    defaults.size = size;
    defaults.device = "cpu";
    defaults.threads = 1;
    defaults.world = SAGE_WORLD_AMASS;
    defaults.use_refiner = -1;
    defaults.use_ik = 1;
    defaults.use_smoothing = 1;
    defaults.use_foot_lock = 1;
    defaults.realtime_priority = 1;
    defaults.max_gap_seconds = 0.5f;
    std::memcpy(options, &defaults, size);
    return SAGE_OK;
  });
}

sage_status sage_tracker_create(const char* model_path, const sage_options* options,
                                sage_tracker** out_tracker) {
  if (!out_tracker) return set_error(SAGE_ERROR_INVALID_ARGUMENT, "out_tracker is NULL");
  *out_tracker = nullptr;
  if (!model_path) return set_error(SAGE_ERROR_INVALID_ARGUMENT, "model_path is NULL");
  return guarded([&] {
    // The caller's fields over the defaults: only the bytes its size covers are read.
    sage_options o;
    sage_options_default(&o);
    if (options) {
      uint32_t size;
      std::memcpy(&size, options, sizeof size);
      if (check_options_size(size, "options.size") != SAGE_OK) return SAGE_ERROR_INVALID_ARGUMENT;
      std::memcpy(&o, options, size);
    }
    if (o.world < SAGE_WORLD_AMASS || o.world > SAGE_WORLD_UNITY)
      return set_error(SAGE_ERROR_INVALID_ARGUMENT,
                       "options.world: expected 0 (AMASS), 1 (OpenXR) or 2 (Unity)");
    const char* backend = sage::engine::backend_name_of_c_value(o.backend);
    if (!backend)
      return set_error(SAGE_ERROR_INVALID_ARGUMENT,
                       "options.backend: expected " + sage::engine::backend_c_values_listed());
    sage::TrackerOptions to;
    to.device = o.device ? o.device : "cpu";
    to.threads = o.threads;
    to.frame = static_cast<sage::WorldConvention>(o.world);
    to.diffusion_steps = o.diffusion_steps;
    if (o.use_refiner >= 0) to.refiner = o.use_refiner != 0;
    to.ik = o.use_ik != 0;
    to.smoothing = o.use_smoothing != 0;
    to.foot_lock = o.use_foot_lock != 0;
    to.init_noise_sigma = o.init_noise_sigma;
    to.seed = o.seed;
    // 0 (a zeroed struct) is the default; anything else the tracker checks, NaN and negatives
    // refused rather than replaced.
    to.max_gap_seconds = o.max_gap_seconds == 0 ? 0.5 : o.max_gap_seconds;
    if (o.skeleton_path) to.skeleton_path = o.skeleton_path;
    if (o.body_path) to.body_path = o.body_path;
    to.backend = backend;
    to.realtime_priority = o.realtime_priority;
    auto handle = std::make_unique<sage_tracker>();
    handle->tracker = std::make_unique<sage::Tracker>(model_path, to);
    *out_tracker = handle.release();
    return SAGE_OK;
  });
}

void sage_tracker_destroy(sage_tracker* tracker) { delete tracker; }

sage_status sage_tracker_push(sage_tracker* tracker, double timestamp, const sage_pose* head,
                              const sage_pose* left_wrist, const sage_pose* right_wrist) {
  if (!tracker) return set_error(SAGE_ERROR_INVALID_ARGUMENT, "tracker is NULL");
  if (!head || !left_wrist || !right_wrist)
    return set_error(SAGE_ERROR_INVALID_ARGUMENT, "a pose pointer is NULL");
  return guarded([&] {
    switch (tracker->tracker->push(timestamp, to_pose(*head), to_pose(*left_wrist), to_pose(*right_wrist))) {
      case sage::PushResult::Accepted: return SAGE_OK;
      case sage::PushResult::Buffered: return SAGE_BUFFERED;
      case sage::PushResult::IgnoredStale: return SAGE_IGNORED_STALE;
      case sage::PushResult::Restarted: return SAGE_RESTARTED;
    }
    return SAGE_OK;
  });
}

sage_status sage_tracker_get_body(sage_tracker* tracker, sage_body* out_body) {
  if (!tracker || !out_body) return set_error(SAGE_ERROR_INVALID_ARGUMENT, "NULL argument");
  return guarded([&] {
    sage::BodyPose body;
    if (!tracker->tracker->latest(body))
      return set_error(SAGE_ERROR_NOT_READY, "no body yet: push poses first");
    out_body->timestamp = body.timestamp;
    out_body->frame_index = body.frame_index;
    for (int j = 0; j < SAGE_NUM_JOINTS; ++j) {
      std::memcpy(out_body->local_rotations[j], body.local_rotations[j].data(), 4 * sizeof(float));
      std::memcpy(out_body->joint_positions[j], body.joint_positions[j].data(), 3 * sizeof(float));
    }
    std::memcpy(out_body->root_position, body.root_position.data(), 3 * sizeof(float));
    std::memcpy(out_body->root_rotation, body.root_rotation.data(), 4 * sizeof(float));
    return SAGE_OK;
  });
}

sage_status sage_tracker_reset(sage_tracker* tracker) {
  if (!tracker) return set_error(SAGE_ERROR_INVALID_ARGUMENT, "tracker is NULL");
  return guarded([&] {
    tracker->tracker->reset();
    return SAGE_OK;
  });
}

sage_status sage_tracker_get_skeleton(sage_tracker* tracker, int32_t* parents, float* offsets) {
  if (!tracker || !parents || !offsets) return set_error(SAGE_ERROR_INVALID_ARGUMENT, "NULL argument");
  return guarded([&] {
    auto p = tracker->tracker->skeleton_parents();
    auto o = tracker->tracker->skeleton_offsets();
    for (int j = 0; j < SAGE_NUM_JOINTS; ++j) {
      parents[j] = p[j];
      for (int k = 0; k < 3; ++k) offsets[j * 3 + k] = o[j][k];
    }
    return SAGE_OK;
  });
}

sage_status sage_calibrate(const char* model_path, int32_t world, const sage_pose* poses, int32_t count,
                           const char* body_path) {
  if (!model_path || !body_path) return set_error(SAGE_ERROR_INVALID_ARGUMENT, "NULL path");
  if (world < SAGE_WORLD_AMASS || world > SAGE_WORLD_UNITY)
    return set_error(SAGE_ERROR_INVALID_ARGUMENT, "world: expected 0 (AMASS), 1 (OpenXR) or 2 (Unity)");
  if (count <= 0 || !poses)
    return set_error(SAGE_ERROR_INVALID_ARGUMENT, "poses: expected count > 0 frames of 3 poses");
  return guarded([&] {
    std::vector<std::array<sage::TrackedPose, 3>> frames(static_cast<size_t>(count));
    for (size_t i = 0; i < frames.size(); ++i)
      for (size_t d = 0; d < 3; ++d) frames[i][d] = to_pose(poses[3 * i + d]);
    sage::calibrate_body(model_path, frames, static_cast<sage::WorldConvention>(world), body_path);
    return SAGE_OK;
  });
}

const char* sage_joint_name(int32_t joint) {
  if (joint < 0 || joint >= SAGE_NUM_JOINTS) return nullptr;
  return sage::Tracker::joint_names()[joint];
}

const char* sage_status_string(sage_status status) {
  switch (status) {
    case SAGE_OK: return "ok";
    case SAGE_BUFFERED: return "buffered";
    case SAGE_IGNORED_STALE: return "ignored: timestamp not after the previous push";
    case SAGE_RESTARTED: return "restarted after a tracking gap";
    case SAGE_ERROR_INVALID_ARGUMENT: return "invalid argument";
    case SAGE_ERROR_FILE: return "a file missing, unreadable or damaged (model or skeleton)";
    case SAGE_ERROR_MODEL_VERSION: return "model file of another format version";
    case SAGE_ERROR_NOT_READY: return "no body yet";
    case SAGE_ERROR_INTERNAL: return "internal error";
  }
  return "unknown status";
}

const char* sage_last_error(void) { return last_error.c_str(); }

}  // extern "C"
