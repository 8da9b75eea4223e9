#pragma once
// The SMPL body's joints (22, SAGE.md section 1): names and parents, in SMPL order.
#include <array>

namespace sage::engine::smpl {

constexpr int kNumJoints = 22;
constexpr std::array<const char*, 22> kJointNames = {
    "pelvis",     "l_hip",      "r_hip",   "spine1",  "l_knee",  "r_knee",   "spine2",   "l_ankle",
    "r_ankle",    "spine3",     "l_foot",  "r_foot",  "neck",    "l_collar", "r_collar", "head",
    "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist"};
constexpr std::array<int, 22> kParents = {-1, 0, 0, 0, 1,  2,  3,  4,  5,  6,  7,
                                          8,  9, 9, 9, 12, 13, 14, 16, 17, 18, 19};
constexpr int kHead = 15, kLeftWrist = 20, kRightWrist = 21;

}  // namespace sage::engine::smpl
