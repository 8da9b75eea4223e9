#pragma once
// The user's body: users are not the model's mean body. From a few seconds of tracked poses
// standing (or in a T-pose), estimate how tall the user is and how long their arms are, and
// scale the body the motion is placed on to them, so that with the head on the headset the feet
// reach the floor (sage calibrate, --body, TrackerOptions::body_path, sage_options.body_path).
//
// Geometry only (the networks are not run): the head's tracked height against the model body's
// standing head height, and the wrists' largest distance against its T-pose wrist span.
// Positions in the AMASS frame: z up, metres, the floor at z = 0.
#include <cstdint>
#include <string>

#include "engine/ik.h"

namespace sage::engine {

// How high the foot joints sit above the floor when standing, as a share of the head's height
// above them (Bandai-Namco's mean body: 4.3 cm under 1.30 m; SMPL's toe-base joint is about as
// high). It completes a body's standing head height, and scales with the body.
constexpr double kStandingFootShare = 0.033;
// Wrists at least this share of the scaled T-pose span apart count as a T-pose (arms out).
constexpr double kTPoseSpanShare = 0.9;

struct BodyCalibration {
  int64_t samples = 0;
  double head_height = 0;        // median height of the tracked head (m): about eye height
  double model_head_height = 0;  // the model body's standing head height (m)
  double scale = 1;              // of the whole body: head_height / model_head_height
  double wrist_span = 0;         // largest wrist-to-wrist distance seen (m, 95th percentile)
  double model_wrist_span = 0;   // the model body's in its T-pose (m)
  bool arms_measured = false;    // the recording held a T-pose: the arms take their own scale
  double arm_scale = 1;          // of the upper arms and forearms
  double height = 0;             // the user's estimated standing height (m): the scaled body's
};

// The standing head height of `body` (its T-pose head above its lowest joint, plus the foot
// joints' height) and its T-pose wrist span: both scale with the body;
// standing_foot_height is that height of its foot joints.
double standing_head_height(const Body& body);
double standing_foot_height(const Body& body);
double t_pose_wrist_span(const Body& body);

// The scales a body file holds, of the body and of the arms, written and read alike: a person
// from a fifth of the model's size to three times it.
inline constexpr double kMinBodyScale = 0.2;
inline constexpr double kMaxBodyScale = 3.0;

// From `count` samples of head and wrist positions (AMASS frame). Fails naming `where` when
// there are none, a value is not finite, the head is not above the floor, or a scale lies
// outside [kMinBodyScale, kMaxBodyScale].
BodyCalibration calibrate_body(const Body& model_body, const Vec3* head, const Vec3* left_wrist,
                               const Vec3* right_wrist, int64_t count, const std::string& where);

// `body` with every offset times scale, and the upper arms' and forearms' times arm_scale.
Body scaled_body(const Body& body, const BodyCalibration& calibration);

// The body file (JSON, docs/streaming.md "The user's body"): the measurement, the model whose
// body it scales and where the poses came from. read_body_file needs only "scale" and
// "arm_scale" (in [kMinBodyScale, kMaxBodyScale]) and fails (kind File) naming the file and the field.
std::string body_file_json(const BodyCalibration& calibration, const std::string& model,
                           const std::string& source);
BodyCalibration read_body_file(const std::string& path);

}  // namespace sage::engine
