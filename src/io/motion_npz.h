#pragma once
// Motion .npz files the project writes (eval/export.h) hold a T-pose skeleton and poses relative
// to it, with the frames C_j of that T-pose (engine/t_pose.h) under engine::kModelFramesKey:
// reading them back into the model's rest frames.
#include <ATen/ATen.h>

#include <string>

#include "io/npy.h"

namespace sage::io {

// The frames (22,3,3), checked; fails naming the file and key.
at::Tensor read_model_frames(const NpzArchive& npz, const std::string& path);

// `poses` (T,66) axis-angle from the archive, relative to the model's rest: converted from the
// T-pose when the archive keeps its frames, as they are otherwise.
at::Tensor poses_in_model_frames(const NpzArchive& npz, const at::Tensor& poses, const std::string& path);

}  // namespace sage::io
