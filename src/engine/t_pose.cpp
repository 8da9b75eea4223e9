#include "engine/t_pose.h"

#include <algorithm>

namespace sage::engine {
namespace {

// SMPL's body axes.
constexpr Vec3 kLeft{1, 0, 0}, kUp{0, 1, 0}, kForward{0, 0, 1};
constexpr Vec3 kRight{-1, 0, 0}, kDown{0, -1, 0};

// The T-pose direction of the bone from each joint's parent to it, where the parent has that
// one child (the children of pelvis and spine3 are placed by level_frame: kUp marks them).
constexpr std::array<Vec3, 22> kBoneDirection = {
    kUp,   kUp,    kUp,      kUp,       // pelvis, l_hip, r_hip, spine1
    kDown, kDown,  kUp,      kDown,     // l_knee, r_knee, spine2, l_ankle
    kDown, kUp,    kForward, kForward,  // r_ankle, spine3, l_foot, r_foot
    kUp,   kUp,    kUp,      kUp,       // neck, l_collar, r_collar, head
    kLeft, kRight, kLeft,    kRight,    // l_shoulder, r_shoulder, l_elbow, r_elbow
    kLeft, kRight};                     // l_wrist, r_wrist

// The rotation taking direction `up` to kUp and then `lateral` (its part across `up`) to kLeft;
// identity when either is degenerate.
Mat3 level_frame(const Vec3& up, const Vec3& lateral) {
  const double nu = norm(up);
  if (nu < kTiny) return kIdentity;
  const Vec3 e1 = scale(up, 1 / nu);
  const Vec3 across = sub(lateral, scale(e1, dot(lateral, e1)));
  const double na = norm(across);
  if (na < kTiny) return rotation_between(up, kUp);
  const Vec3 e2 = scale(across, 1 / na), e3 = cross(e1, e2);
  // R = F E^T with E = [e1 e2 e3] (old axes) and F = [kUp kLeft kUp x kLeft] (new ones).
  const Vec3 f3 = cross(kUp, kLeft);
  Mat3 r{};
  for (int i = 0; i < 3; ++i)
    for (int k = 0; k < 3; ++k) r[i * 3 + k] = kUp[i] * e1[k] + kLeft[i] * e2[k] + f3[i] * e3[k];
  return r;
}

}  // namespace

TPose t_pose(const Body& body) {
  std::array<int, 22> only_child;
  only_child.fill(-1);
  std::array<int, 22> children{};
  for (int j = 1; j < 22; ++j) {
    children[size_t(body.parents[j])] += 1;
    only_child[size_t(body.parents[j])] = j;
  }
  const auto& o = body.offsets;
  TPose pose;
  pose.body = body;
  for (int j = 0; j < 22; ++j) {
    const int p = body.parents[size_t(j)];
    const Mat3 parent = p < 0 ? kIdentity : pose.frames[size_t(p)];
    Mat3& frame = pose.frames[size_t(j)];
    if (j == 0) {  // pelvis: spine up from the middle of the hips, hips level
      const Vec3 hips = scale(add(o[1], o[2]), 0.5);
      frame = level_frame(sub(o[3], hips), sub(o[1], o[2]));
    } else if (j == 9) {  // spine3: neck up, collars level
      frame = mul(level_frame(rotate(parent, o[12]), rotate(parent, sub(o[13], o[14]))), parent);
    } else if (children[size_t(j)] == 1) {
      const int c = only_child[size_t(j)];
      frame = mul(rotation_between(rotate(parent, o[size_t(c)]), kBoneDirection[size_t(c)]), parent);
    } else {
      frame = parent;
    }
    if (p >= 0) pose.body.offsets[size_t(j)] = rotate(parent, o[size_t(j)]);
  }
  auto& t = pose.body.offsets;
  for (int j = 1; j < 22; ++j) {
    const int p = body.parents[size_t(j)], c = only_child[size_t(j)];
    const bool in_a_chain = children[size_t(j)] == 1 && p > 0 && children[size_t(p)] == 1;
    if (!in_a_chain || pose.folded[size_t(p)] || norm(o[size_t(j)]) >= kFoldLength ||
        norm(o[size_t(c)]) < kFoldLength)
      continue;
    pose.folded[size_t(j)] = true;
    t[size_t(j)] = t[size_t(c)] = scale(t[size_t(c)], 0.5);
  }
  return pose;
}

void to_t_pose(const TPose& pose, const Mat3* in, Mat3* out) {
  for (int j = 0; j < 22; ++j) {
    const int p = pose.body.parents[size_t(j)];
    const Mat3 l = mul(in[j], transpose(pose.frames[size_t(j)]));
    out[j] = p < 0 ? l : mul(pose.frames[size_t(p)], l);
  }
  // C_pp L_p C_p^T C_p L_j C_j^T: the parent's and the folded joint's rotations in one.
  for (int j = 1; j < 22; ++j) {
    if (!pose.folded[size_t(j)]) continue;
    Mat3& parent = out[pose.body.parents[size_t(j)]];
    parent = mul(parent, out[j]);
    out[j] = kIdentity;
  }
}

void from_t_pose(const TPose& pose, const Mat3* in, Mat3* out) {
  // A folded pair's rotations go back as one, on the parent (L_p = C_pp^T L'_p L'_j C_j), and
  // the folded joint's as the identity: the product, all its zero-length bone can show.
  std::array<Mat3, 22> local;
  std::array<int, 22> frame_of;
  for (int j = 0; j < 22; ++j) local[size_t(j)] = in[j], frame_of[size_t(j)] = j;
  for (int j = 1; j < 22; ++j) {
    if (!pose.folded[size_t(j)]) continue;
    const int p = pose.body.parents[size_t(j)];
    local[size_t(p)] = mul(local[size_t(p)], local[size_t(j)]);
    frame_of[size_t(p)] = j;
  }
  for (int j = 0; j < 22; ++j) {
    if (pose.folded[size_t(j)]) {
      out[j] = kIdentity;
      continue;
    }
    const int p = pose.body.parents[size_t(j)];
    const Mat3 l = mul(local[size_t(j)], pose.frames[size_t(frame_of[size_t(j)])]);
    out[j] = p < 0 ? l : transpose_mul(pose.frames[size_t(p)], l);
  }
}

void place_folded_joints(const TPose& pose, Vec3* positions) {
  for (int j = 1; j < 22; ++j) {
    if (!pose.folded[size_t(j)]) continue;
    int child = -1;
    for (int c = j + 1; c < 22 && child < 0; ++c)
      if (pose.body.parents[size_t(c)] == j) child = c;
    if (child > 0) positions[j] = scale(add(positions[pose.body.parents[size_t(j)]], positions[child]), 0.5);
  }
}

Body body_from_t_pose(const TPose& pose) {
  Body body = pose.body;
  const auto& t = pose.body.offsets;
  for (int j = 1; j < 22; ++j) {
    const int p = body.parents[size_t(j)];
    if (pose.folded[size_t(j)])
      body.offsets[size_t(j)] = {0, 0, 0};
    else if (p > 0 && pose.folded[size_t(p)])
      body.offsets[size_t(j)] = rotate(transpose(pose.frames[size_t(p)]), add(t[size_t(p)], t[size_t(j)]));
    else
      body.offsets[size_t(j)] = rotate(transpose(pose.frames[size_t(p)]), t[size_t(j)]);
  }
  return body;
}

Vec3 end_site_offset(const Vec3& offset) {
  const double length = norm(offset);
  if (length < kTiny) return {0, 0, 0};
  return scale(offset, std::max(0.5 * length, 0.05) / length);
}

}  // namespace sage::engine
