#pragma once
// Tracker recordings: timestamped world poses of the headset and both controllers, as CSV or
// JSON (docs/recording-format.md), in the AMASS, OpenXR or Unity world convention. Reading
// checks every value, converts to the AMASS frame (z-up, right-handed, metres) and resamples to
// a uniform 60 fps, so that the sparse features can be built exactly as for training data.
//
// Convention: each pose stands for an SMPL joint's global transform (head 15, left wrist 20,
// right wrist 21), the "controller" of AMASS-based training. In OpenXR and Unity recordings the
// identity rotation means the joint in the rest (T-) pose with the body facing the convention's
// forward direction (OpenXR -z, Unity +z) and y up; applications apply their own
// controller-to-wrist offset before writing. See docs/recording-format.md.
#include <ATen/ATen.h>

#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "engine/world.h"

namespace sage::io {

struct RecordingOptions {
  std::optional<engine::World> frame;  // unset: the file's own "frame" (JSON), else AMASS
  double target_fps = 60.0;
  int64_t window = 20;      // shorter recordings are accepted with a warning
  double gap_factor = 2.5;  // an interval above this many median intervals is a gap
  // A gap longer than this is not interpolated: the recording splits there into segments whose
  // motion history restarts, as the streaming tracker restarts (TrackerOptions::max_gap_seconds).
  double max_gap_seconds = 0.5;
};

struct TrackerRecording {
  // Observed joints in SMPL order (head, left wrist, right wrist), AMASS frame, float64.
  at::Tensor rotations;  // (T,3,3,3) global rotation matrices
  at::Tensor positions;  // (T,3,3) metres
  double fps = 60.0;
  double source_fps = 0;                       // median rate of the file's timestamps
  bool resampled = false;                      // timestamps were not already uniform at `fps`
  engine::World frame = engine::World::Amass;  // the convention the file was read in
  // First frame of each segment (ascending, the first is 0): the frames of a segment are
  // uniform in time; between segments lies a gap longer than max_gap_seconds, left out.
  std::vector<int64_t> segment_starts{0};
  std::vector<std::string> warnings;  // each "file:line: ..." (or "file[frames.N]: ...")
  int64_t num_frames() const { return rotations.defined() ? rotations.size(0) : 0; }
};

// Frames [first, second) of segment `i` of `frames` frames cut at `segment_starts`.
std::pair<int64_t, int64_t> segment_bounds(const std::vector<int64_t>& segment_starts, size_t i,
                                           int64_t frames);

// Reads a `.csv` or `.json` recording (chosen by extension). Fails with "file:line: ..." on
// unreadable input: missing columns, non-numbers, NaN/Inf, zero quaternions, timestamps that go
// backwards or repeat, fewer than 2 frames. Warns (returned in `warnings`) on non-unit
// quaternions (normalised), gaps, resampling and recordings shorter than the window. Gaps
// longer than `max_gap_seconds` split the recording into segments (each resampled on its own),
// so the output never grows with the length of a gap.
TrackerRecording read_recording(const std::string& path, const RecordingOptions& options = {});
// The same from the file's (inflated) text; `path` gives the format by its extension and names
// the file in errors.
TrackerRecording parse_recording(const std::string& text, const std::string& path,
                                 const RecordingOptions& options = {});

// Conversion of one world convention to the AMASS frame, exposed for tests and for callers with
// poses in memory: rotations (...,3,3), positions (...,3), float64.
at::Tensor rotation_to_amass(const at::Tensor& rotations, engine::World frame);
at::Tensor position_to_amass(const at::Tensor& positions, engine::World frame);
// The inverses, for results given back in the caller's convention: global rotations, world
// positions, and joint-local rotations (a local rotation L becomes B L B^T).
at::Tensor rotation_from_amass(const at::Tensor& rotations, engine::World frame);
at::Tensor position_from_amass(const at::Tensor& positions, engine::World frame);
at::Tensor local_rotation_from_amass(const at::Tensor& local_rotations, engine::World frame);
// Skeleton rest offsets (vectors in the parent joint's frame) become B v, so that FK with the
// converted local rotations and offsets gives the converted world positions.
at::Tensor joint_offset_from_amass(const at::Tensor& offsets, engine::World frame);

// Writes a recording (AMASS frame) as CSV with the documented columns, e.g. to export the
// observed joints of a prepared sequence as a test input for `sage infer`. Atomic.
void write_recording_csv(const std::string& path, const at::Tensor& rotations, const at::Tensor& positions,
                         double fps);

}  // namespace sage::io
