#pragma once
// World conventions a tracker may speak, and the change of basis into the model's (AMASS: z-up,
// right-handed, metres): v_amass = W v and R_amass = W R B, B the SMPL joint axes (left, up,
// forward) expressed in the source convention's axes. OpenXR: x right, y up, forward -z.
// Unity: x right, y up, forward +z, left-handed (a mirror of x makes it right-handed).
#include "engine/geometry.h"

namespace sage::engine {

enum class World { Amass, OpenXR, Unity };

struct WorldChange {
  Mat3 world, joint;  // W, B
};
WorldChange world_change(World world);

}  // namespace sage::engine
