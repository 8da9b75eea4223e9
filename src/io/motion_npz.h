#pragma once
// Motion .npz files the project writes (eval/export.h) hold a T-pose skeleton and poses relative
// to it, with the frames C_j of that T-pose (engine/t_pose.h) under engine::kModelFramesKey and
// its folded joints under engine::kFoldedJointsKey: reading them back into the model's rest
// frames.
#include <ATen/ATen.h>

#include <string>

#include "engine/t_pose.h"
#include "io/npy.h"

namespace sage::io {

// The T-pose's frames and folded joints (its body left empty), checked; fails naming the file
// and key.
engine::TPose read_t_pose(const NpzArchive& npz, const std::string& path);

// `poses` (T,66) axis-angle from the archive, relative to the model's rest: converted from the
// T-pose when the archive keeps its frames, as they are otherwise.
at::Tensor poses_in_model_frames(const NpzArchive& npz, const at::Tensor& poses, const std::string& path);

}  // namespace sage::io
