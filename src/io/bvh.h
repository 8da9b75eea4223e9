#pragma once
// BVH motion files: any channel count and order per joint, End Site, `.bvh` and `.bvh.gz`.
#include <ATen/ATen.h>

#include <string>
#include <vector>

#include "geometry/skeleton.h"

namespace sage::io {

struct BvhJoint {
  std::string name;
  int parent = -1;
  double offset[3] = {0, 0, 0};
  std::vector<std::string> channels;  // e.g. "Xposition", "Zrotation", in file order
  bool has_end_site = false;
  double end_site[3] = {0, 0, 0};
};

struct BvhMotion {
  std::vector<BvhJoint> joints;  // in file order (parents before children)
  double frame_time = 0;         // seconds
  at::Tensor channels;           // (T, total channel count) float64, raw values from the file
  int num_frames() const { return channels.defined() ? int(channels.size(0)) : 0; }
  double fps() const { return frame_time > 0 ? 1.0 / frame_time : 0; }
  int num_channels() const;
  // Per joint: local rotation (T,J,3,3) float64 from its rotation channels (identity if none),
  // and local translation (T,J,3) = position channels if present, else the static offset.
  at::Tensor local_rotations() const;
  at::Tensor local_translations() const;
  // The skeleton (names, parents, offsets) in the file's units.
  geo::Skeleton skeleton() const;
  // World positions (T,J,3) by FK with each joint's local translation and rotation.
  at::Tensor joint_positions() const;
};

// Errors (sage::Error) name "<where>:<line>" and what was expected; the frame section must have
// one line of num_channels() finite values per frame and exactly `Frames:` lines.
BvhMotion read_bvh(const std::string& path);
BvhMotion parse_bvh(const std::string& text, const std::string& where);

// Writes a BVH whose joints are the skeleton's, rotation channels in `order` ("ZXY"...), the
// root with position channels. local_rotations (T,J,3,3), root_positions (T,3) = world position
// of the root joint. Joints appear depth-first (BVH nesting), which may differ from the
// skeleton's order (SMPL's is not depth-first): match joints read back by name. Leaves end in an
// End Site along their bone (engine::end_site_offset). Atomic.
void write_bvh(const std::string& path, const geo::Skeleton& skeleton, const at::Tensor& local_rotations,
               const at::Tensor& root_positions, double fps, const std::string& order = "ZXY");

}  // namespace sage::io
