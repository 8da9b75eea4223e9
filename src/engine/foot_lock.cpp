#include "engine/foot_lock.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "sage/error.h"

namespace sage::engine {

namespace {

// How far (metres) the knee's bend direction leans towards the toes: more than a knee straight
// or overstretched by a few degrees puts off the line, less than a bent knee does.
constexpr double kToesPull = 0.02;

double horizontal_distance(const Vec3& a, const Vec3& b) { return std::hypot(a[0] - b[0], a[1] - b[1]); }

// The toes follow their ankle (their local rotation is the network's).
void pose_toes(const Body& body, const Mat3* local, Posed& posed, int foot) {
  const int ankle = kLegs[foot].wrist, toes = kToes[foot];
  posed.global[toes] = mul(posed.global[ankle], local[toes]);
  posed.position[toes] = add(posed.position[ankle], rotate(posed.global[ankle], body.offsets[toes]));
}

Quat identity_quat() { return {1, 0, 0, 0}; }

}  // namespace

Vec3 knee_bend_direction(const Posed& posed, int leg) {
  const Limb& l = kLegs[leg];
  const Vec3 toes = sub(posed.position[kToes[leg]], posed.position[l.wrist]);
  const double toes_length = norm(toes);
  Vec3 bend = sub(posed.position[l.elbow], posed.position[l.shoulder]);
  if (toes_length > 1e-9) bend = add(bend, scale(toes, kToesPull / toes_length));
  return bend;
}

void validate(const FootLockOptions& o, const char* where) {
  const std::string w = std::string(where) + ": foot lock";
  for (double v : {o.floor_height, o.ankle_height, o.toe_height, o.plant_height, o.plant_speed, o.lift_height,
                   o.lift_speed, o.max_drift, o.plant_body_share, o.lift_body_share, o.fps})
    if (!std::isfinite(v)) fail(w, "every option must be finite");
  if (std::fabs(o.floor_height) > 1e4) fail(w, "floor_height must lie within 1e4 m");
  if (!(o.ankle_height >= 0 && o.toe_height >= 0 && o.plant_height >= 0 && o.plant_speed >= 0 &&
        o.max_drift > 0))
    fail(w, "ankle_height, toe_height, plant_height and plant_speed must be >= 0 and max_drift > 0");
  if (!(o.lift_height >= o.plant_height && o.lift_speed >= o.plant_speed))
    fail(w, "lift_height and lift_speed must be at least plant_height and plant_speed");
  if (!(o.plant_body_share >= 0 && o.lift_body_share >= o.plant_body_share && o.lift_body_share <= 10))
    fail(w, "plant_body_share and lift_body_share must satisfy 0 <= plant <= lift <= 10");
  if (o.release_frames < 0 || o.release_frames > 600) fail(w, "release_frames must be in [0, 600]");
  if (!(o.fps > 0 && o.fps <= 1000)) fail(w, "fps must be in (0, 1000]");
}

FootLock::FootLock(const Body& body, const FootLockOptions& options) : body_(body), options_(options) {
  validate(options, "FootLock");
}

void FootLock::reset() {
  for (Foot& f : feet_) f = Foot();
  has_pelvis_ = false;
}

void FootLock::apply(Mat3* local, Posed& posed) {
  IkOptions leg_options;
  leg_options.forearm_roll_share = 0;  // an ankle's rotation is set whole
  leg_options.reach_softness = 0;      // a straight leg stays straight, as long as it was
  const double floor = options_.floor_height;
  const Vec3 pelvis = posed.position[smpl::kPelvis];
  const double body_speed = has_pelvis_ ? horizontal_distance(pelvis, previous_pelvis_) * options_.fps : 0.0;
  previous_pelvis_ = pelvis;
  has_pelvis_ = true;
  const double plant_speed = std::max(options_.plant_speed, options_.plant_body_share * body_speed);
  const double lift_speed = std::max(options_.lift_speed, options_.lift_body_share * body_speed);
  for (int k = 0; k < 2; ++k) {
    Foot& f = feet_[k];
    const Limb& leg = kLegs[k];
    const Vec3 ankle = posed.position[leg.wrist];
    const Mat3 ankle_rotation = posed.global[leg.wrist];
    const double height =
        std::min(ankle[2] - options_.ankle_height, posed.position[kToes[k]][2] - options_.toe_height) - floor;
    const double speed = f.has_previous ? horizontal_distance(ankle, f.previous) * options_.fps : 0.0;
    f.previous = ankle;
    f.has_previous = true;

    if (f.planted && (height > options_.lift_height || speed > lift_speed ||
                      horizontal_distance(ankle, f.anchor) > options_.max_drift)) {
      f.planted = false;
      f.easing = options_.release_frames;
      f.ease_offset = sub(f.anchor, ankle);
      f.ease_turn = matrix_to_quaternion(mul(f.anchor_rotation, transpose(ankle_rotation)));
    }
    // A free foot: the predicted one, or on its way there from where it stood.
    TrackedPoint target{ankle_rotation, ankle};
    if (!f.planted && f.easing > 0) {
      // Smoothstep: the eased foot's speed changes gradually at both ends (less jerk).
      const double linear = double(f.easing) / double(options_.release_frames + 1);
      const double w = linear * linear * (3 - 2 * linear);
      target.position = add(ankle, scale(f.ease_offset, w));
      target.rotation = mul(quaternion_to_matrix(slerp(identity_quat(), f.ease_turn, w)), ankle_rotation);
      --f.easing;
    }
    if (!f.planted && height < options_.plant_height && speed < plant_speed) {
      f.planted = true;  // where it is shown now, so planting never jumps
      f.easing = 0;
      f.anchor = target.position;
      f.anchor_rotation = target.rotation;
    }
    if (f.planted) target = {f.anchor_rotation, f.anchor};
    // The sole above the floor.
    const Vec3 toes_from_ankle = rotate(target.rotation, body_.offsets[kToes[k]]);
    const double lowest =
        target.position[2] + std::min(-options_.ankle_height, toes_from_ankle[2] - options_.toe_height);
    if (lowest < floor - 1e-9) target.position[2] += floor - lowest;
    if (f.planted) f.anchor[2] = target.position[2];

    if (target.position == ankle && target.rotation == ankle_rotation) continue;  // nothing to do
    solve_two_bone(body_, leg, target, knee_bend_direction(posed, k), local, posed, leg_options);
    pose_toes(body_, local, posed, k);
  }
}

}  // namespace sage::engine
