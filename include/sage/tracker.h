#pragma once
// sage::Tracker: the streaming body tracker for engines. Push the latest headset and controller
// poses each frame, read the body. No LibTorch types cross this header.
//
// Conventions: positions in metres, quaternions (x, y, z, w), both in the caller's world
// convention (TrackerOptions::frame). A controller pose stands for the wrist joint's global
// transform (apply your controller-to-wrist offset first; see docs/recording-format.md).
// Local joint rotations are relative to the skeleton's rest pose (skeleton_offsets()): a T-pose,
// standing upright, arms horizontal, facing the convention's forward axis, every joint's rest
// frame the convention's axes, bone lengths the model's body (or skeleton_path's).
//
// Thread safety: all methods of one Tracker may be called from any thread; calls on the same
// tracker are serialised by an internal mutex. Separate trackers are independent.
#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace sage {

enum class WorldConvention { Amass, OpenXR, Unity };

struct TrackedPose {
  std::array<float, 3> position{0, 0, 0};
  std::array<float, 4> rotation{0, 0, 0, 1};  // x, y, z, w
  bool valid = true;                          // false: tracking lost for this device (its last pose is held)
};

struct TrackerOptions {
  std::string device = "cpu";  // "cpu": the engine runs on the CPU (anything else fails)
  // Threads of the engine. 1 (default): all work on the thread that calls push, so the caller
  // decides where it runs (and pins it), and nothing spins between frames; beside a busy game
  // this keeps its latency (README "Performance"). N > 1: a team of N for dedicated cores, at
  // most the machine's cores (std::thread::hardware_concurrency); 0: one per core.
  int threads = 1;
  WorldConvention frame = WorldConvention::Amass;
  int diffusion_steps = 0;      // DDIM steps; 0 = the model's (the shipped model: 2)
  std::optional<bool> refiner;  // unset: the model's default (model.refiner.on_by_default)
  // The model's output smoothing (model.smoothing: a causal low-pass of the pelvis, spine and
  // leg rotations), where the model has one; false: the network's frames as they are.
  bool smoothing = true;
  double init_noise_sigma = 0.0;  // 0: deterministic; the paper's sampling uses 0.01
  uint64_t seed = 0;              // for init_noise_sigma > 0
  double max_gap_seconds = 0.5;   // a longer gap between pushes restarts the motion history;
                                  // at most 10 (gaps are interpolated tick by tick)
  std::string skeleton_path;      // optional npz skeleton overriding the model's
  // Optional body file (calibrate_body, `sage calibrate`): the skeleton scaled to the user, so
  // that with the head on the headset the feet reach the floor.
  std::string body_path;
  // The engine's backend on the CPU: "auto" (the fastest this CPU runs with the model's
  // weights), "generic", "avx2", "avx512", "avx512-bf16", "neon", "avx512-q7" (7-bit weights,
  // chosen only by name); "libtorch": the networks' LibTorch forward (the reference).
  std::string backend = "auto";
  // With threads == 1: each push runs at SCHED_FIFO at this priority (1-99; 0: off) and the
  // pushing thread's own policy comes back after it, so that a busy game's threads cannot
  // preempt a push halfway (sage-small on a loaded 2-core machine: p99 1.2-1.7x the quiet
  // median, against 2.1-3.9x without; README "Performance"). Where the process may not
  // (no root, CAP_SYS_NICE or `ulimit -r` >= this), pushes run at the caller's policy. A thread
  // the caller already made real-time at this priority or above is left as it is.
  int realtime_priority = 1;
  // Tracked-point lock (IK): the body's head and wrists put on the pushed poses (arms by
  // two-bone IK in the network's elbow plane, head and wrist rotations as tracked).
  bool ik = true;
  // Foot lock: a foot the model puts down stays where it landed until it lifts (two-bone leg
  // IK; hips, knees and ankles only, so the body stays on the head), and neither foot goes
  // under the floor at height 0 of the world convention (docs/streaming.md).
  bool foot_lock = true;
};

struct BodyPose {
  double timestamp = 0;                                    // of the 60 fps model frame this body belongs to
  int64_t frame_index = -1;                                // model frames produced since creation or reset
  std::array<std::array<float, 4>, 22> local_rotations{};  // SMPL joint order, x y z w
  std::array<std::array<float, 3>, 22> joint_positions{};  // world, metres
  std::array<float, 3> root_position{0, 0, 0};
  std::array<float, 4> root_rotation{0, 0, 0, 1};  // global rotation of the pelvis
};

enum class PushResult {
  Accepted,      // one or more model frames were produced (or the first pose was stored)
  Buffered,      // accepted, but no 60 fps tick fell before it yet
  IgnoredStale,  // timestamp not after the previous push (out of order or duplicated)
  Restarted,     // accepted after a gap longer than max_gap_seconds: history restarted
};

// The user's body as calibrate_body measured it.
struct BodyMeasurement {
  int64_t samples = 0;
  double head_height = 0;      // median height of the tracked head above the floor (m)
  double height = 0;           // estimated standing height (m)
  double wrist_span = 0;       // largest wrist-to-wrist distance (m, 95th percentile)
  bool arms_measured = false;  // the poses held a T-pose (arms out): the arms have their own scale
  double scale = 1;            // of the model's body
  double arm_scale = 1;        // of its upper arms and forearms
};

// Measures the user from a few seconds of poses standing upright (better: in a T-pose, arms
// out to the side, which measures the arms too), in `frame`'s convention with the floor at
// height 0, against the body of `model_path` (or of `skeleton_path`), and writes the body file
// `body_path` (JSON, atomic) that TrackerOptions::body_path and `sage infer --body` take. Only
// geometry: no network runs. Throws sage::Error (no poses, non-finite values, a head at floor
// level, an unwritable path, a `body_path` that is the model or skeleton file itself).
BodyMeasurement calibrate_body(const std::string& model_path,
                               const std::vector<std::array<TrackedPose, 3>>& poses, WorldConvention frame,
                               const std::string& body_path, const std::string& skeleton_path = "");

class Tracker {
 public:
  // Loads the model file; throws sage::Error (missing file, wrong format version, bad options).
  Tracker(const std::string& model_path, const TrackerOptions& options = {});
  ~Tracker();
  Tracker(const Tracker&) = delete;
  Tracker& operator=(const Tracker&) = delete;

  // `timestamp` in seconds, any origin, |timestamp| <= 1e10. Throws sage::Error on non-finite
  // values, a timestamp beyond that, a position beyond 1e4 m or a zero quaternion; such a frame
  // changes nothing.
  PushResult push(double timestamp, const TrackedPose& head, const TrackedPose& left_wrist,
                  const TrackedPose& right_wrist);
  // False until the first model frame exists.
  bool latest(BodyPose& body) const;
  void reset();

  // The skeleton in the caller's convention: parents and T-pose rest offsets (metres).
  std::vector<int> skeleton_parents() const;
  std::vector<std::array<float, 3>> skeleton_offsets() const;
  static const std::array<const char*, 22>& joint_names();

  // Writes `bodies` (as latest() returned them from this tracker, one per model frame, 60 fps)
  // as binary glTF 2.0 (.glb) for Unity, Unreal, Godot, Blender and the web: the skeleton named
  // and parented, a simple skinned body mesh, the motion. Metres, y-up: the model's world turned
  // y-up, the file `sage infer --output x.glb` writes for the same motion, whatever the
  // tracker's convention. Atomic; throws sage::Error naming `path` (no bodies, a bad value).
  void write_glb(const std::string& path, const std::vector<BodyPose>& bodies) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace sage
