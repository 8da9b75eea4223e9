#pragma once
// World conventions a tracker may speak, and the change of basis into the model's (AMASS: z-up,
// right-handed, metres): v_amass = W v and R_amass = W R B, B the SMPL joint axes (left, up,
// forward) expressed in the source convention's axes. OpenXR: x right, y up, forward -z.
// Unity: x right, y up, forward +z, left-handed (a mirror of x makes it right-handed).
#include <string>

#include "engine/geometry.h"

namespace sage::engine {

// The one world enum: the public WorldConvention (sage/tracker.h) and the C API's SAGE_WORLD_*
// hold the same three in the same order and are converted to it where they enter.
enum class World { Amass, OpenXR, Unity };

// "amass", "openxr", "unity" (case-insensitive); fails naming `where` otherwise.
World parse_world(const std::string& name, const std::string& where);
const char* world_name(World world);

struct WorldChange {
  Mat3 world, joint;  // W, B
};
WorldChange world_change(World world);

}  // namespace sage::engine
