#pragma once
// Foot lock: feet that plant where they land. A window-by-window network lets a standing foot
// drift a little every frame, and placing the body by the head carries every error of the
// trunk down to the feet, so predicted feet slide, sink into the floor and bob. After the
// network and the tracked-point lock, per frame and causally (the current frame and the state
// of the last ones, no look-ahead):
//   1. Contact: each foot is planted while its sole (from the ankle and toe joints) is near the floor
//      and the foot as predicted moves slowly, for a walking body slower than the body (a
//      network's stance foot slides with the body, placed by the head); it lifts when the
//      predicted foot rises, moves fast or has drifted too far from where it was planted
//      (hysteresis: the thresholds to lift are wider than those to plant, so a foot does not
//      flicker between the two).
//   2. A planted foot keeps the world position and global rotation of its ankle from the frame
//      it planted (so ankle and toes stand still); a lifted foot eases from where it stood to
//      the predicted foot over `release_frames` frames (smoothstep: no sudden change of speed).
//   3. No sole goes under the floor: the ankle target rises by what the sole lacks.
//   4. Two-bone IK of hip, knee and ankle (solve_two_bone) puts each ankle on its target with
//      the knee in the network's bend plane. The pelvis and everything above it are left as
//      they are, so the body stays on the tracked head.
// Frames: the body's world frame (AMASS: z-up, metres), the floor at `floor_height`. No
// allocation: the state is a few numbers per foot.
#include "engine/ik.h"

namespace sage::engine {

// The defaults were chosen on the validation split with bench/foot_lock_sweep (the most
// contacts in common with the ground truth's, Lower PE within 0.05 cm of the best):
// models/README.md.
struct FootLockOptions {
  double floor_height = 0;  // world z of the floor, metres (the tracked space's floor: 0)
  // Where the sole is: the ankle and toe joints stand this high above the floor when the
  // foot is flat (motion capture's joints sit inside the foot: in the Bandai-Namco data
  // 11.7 and 4.2 cm); the sole's height is the lower of ankle - ankle_height and
  // toes - toe_height.
  double ankle_height = 0.11;
  double toe_height = 0.04;
  // Plant: the sole within plant_height of the floor and the predicted ankle's horizontal
  // speed under plant_speed (or plant_body_share x the body's). Lift: the sole above
  // lift_height, the ankle faster than lift_speed (or lift_body_share x the body's), or farther
  // than max_drift (horizontally) from where it was planted.
  double plant_height = 0.05;
  double plant_speed = 0.9;  // m/s
  double lift_height = 0.06;
  double lift_speed = 1.1;  // m/s
  double max_drift = 0.08;  // metres
  // The body's horizontal speed (the pelvis's) raises both speed limits to these multiples of
  // it: a stance foot that the network lets slide along with the body moves about as fast as
  // the body, a swinging foot about twice as fast and then faster. 0: the fixed limits alone.
  double plant_body_share = 1.5;
  double lift_body_share = 2.0;
  int release_frames = 3;  // frames a lifted foot takes to reach the predicted one
  double fps = 60;         // model frames per second (the speeds' time base)
};

// Fails naming `where` on options no lock can use (non-finite, negative, lift below plant).
void validate(const FootLockOptions& options, const char* where);

class FootLock {
 public:
  explicit FootLock(const Body& body, const FootLockOptions& options = {});
  // One frame: `local` (22 local rotations, SMPL order) and `posed` (the body placed in the
  // world, e.g. by place_by_head) are corrected in place: hips, knees, ankles and the toes'
  // positions. Call once per model frame, in order.
  void apply(Mat3* local, Posed& posed);
  // Forget the motion's history (a new take, a restart after a gap).
  void reset();
  bool planted(int foot) const { return feet_[foot].planted; }  // 0 left, 1 right

 private:
  struct Foot {
    bool planted = false;
    bool has_previous = false;
    Vec3 previous{};  // the predicted ankle's last position (world)
    Vec3 anchor{};    // planted: the ankle's position and global rotation
    Mat3 anchor_rotation{};
    int easing = 0;              // frames left of the release
    Vec3 ease_offset{};          // at the release: anchor minus predicted ankle
    Quat ease_turn{1, 0, 0, 0};  // at the release: anchor rotation times predicted's inverse
  };
  Body body_;
  FootLockOptions options_;
  Foot feet_[2];
  bool has_pelvis_ = false;
  Vec3 previous_pelvis_{};  // the pelvis's last position (world)
};

// The legs of the SMPL body: pelvis, hip, knee, ankle of the left and right leg, and each
// foot's toe joint.
constexpr Limb kLegs[2] = {{smpl::kPelvis, smpl::kLeftHip, smpl::kLeftKnee, smpl::kLeftAnkle},
                           {smpl::kPelvis, smpl::kRightHip, smpl::kRightKnee, smpl::kRightAnkle}};
constexpr int kToes[2] = {smpl::kLeftToe, smpl::kRightToe};

// The direction a knee bends out in (world): the predicted knee's, pulled a little towards the
// toes, so that a straight or overstretched leg folds forward as a knee does.
Vec3 knee_bend_direction(const Posed& posed, int leg);

}  // namespace sage::engine
