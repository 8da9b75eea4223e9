#pragma once
// The SMPL body's joints (22, SAGE.md section 1): names and parents, in SMPL order, and every
// joint list the project uses (the model's parts, the evaluation groups, the tracked points).
#include <array>

namespace sage::engine::smpl {

constexpr int kNumJoints = 22;
constexpr std::array<const char*, 22> kJointNames = {
    "pelvis",     "l_hip",      "r_hip",   "spine1",  "l_knee",  "r_knee",   "spine2",   "l_ankle",
    "r_ankle",    "spine3",     "l_foot",  "r_foot",  "neck",    "l_collar", "r_collar", "head",
    "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist"};
constexpr std::array<int, 22> kParents = {-1, 0, 0, 0, 1,  2,  3,  4,  5,  6,  7,
                                          8,  9, 9, 9, 12, 13, 14, 16, 17, 18, 19};
constexpr int kPelvis = 0, kLeftHip = 1, kRightHip = 2, kLeftKnee = 4, kRightKnee = 5;
constexpr int kLeftAnkle = 7, kRightAnkle = 8;
constexpr int kLeftToe = 10, kRightToe = 11;  // SMPL "l_foot" / "r_foot", at the ball of the foot
constexpr int kNeck = 12, kHead = 15, kLeftWrist = 20, kRightWrist = 21;

// The tracked points, head first (it places the body): the sparse input's joints.
constexpr std::array<int, 3> kObserved = {kHead, kLeftWrist, kRightWrist};
// The model's two parts (section 3), the root in both: the defaults of ModelConfig's
// upper_joints / lower_joints.
constexpr std::array<int, 14> kUpperPart = {0, 3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21};
constexpr std::array<int, 9> kLowerPart = {0, 1, 2, 4, 5, 7, 8, 10, 11};
// The evaluation's joint groups (section 7): upper without the root, lower as the model's part.
constexpr std::array<int, 13> kEvalUpper = {3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21};
constexpr std::array<int, 9> kEvalLower = kLowerPart;
constexpr std::array<int, 2> kEvalHands = {kLeftWrist, kRightWrist};
constexpr std::array<int, 1> kEvalRoot = {kPelvis};

}  // namespace sage::engine::smpl
