#pragma once
// The evaluation metrics of SAGE.md section 7, computed per sequence exactly as the released
// evaluation script does (utils/metrics.py and utils/evaluate.py of the reference code):
//   mpjre        mean |wrap(aa_gt - aa_pred)| over the 21 non-root joints and the 3 components, deg
//   upperre/lowerre  the same over the evaluation groups (root included in lower), deg
//   mpjpe        mean joint position error, cm (prediction placed by the observed head)
//   handpe/upperpe/lowerpe/rootpe  the same over the evaluation groups, cm
//   mpjve        mean velocity error, velocities = frame differences x fps, cm/s
//   pred_jitter/gt_jitter  mean ||third difference x fps^3|| over joints and frames, m/s^3
// and the foot metrics (docs/evaluation.md), each of the prediction beside the ground truth's:
//   pred_/gt_foot_skate   horizontal foot speed near the floor, weighted by height (EgoEgo), cm/s
//   pred_/gt_contact      share of frames with a foot in floor contact; contact_precision and
//                         contact_recall of the predicted per-foot contacts against the truth's
//   pred_/gt_penetration, pred_/gt_float_bob, pred_/gt_foot_height  the lowest foot joint's
//                         depth under the floor, its standard deviation and its mean, cm
// The floor is z = 0 of the sequence's world (z-up, metres); foot joints: ankles 7, 8 and
// toes (SMPL "foot", at the ball of the foot) 10, 11. Penetration and float take the joints'
// heights as they are: a toe joint standing on the floor sits about 4 cm above it (Bandai-Namco
// data), an ankle about 12 cm. Skating and contact, like EgoEgo's, take heights above the level
// the ground truth's toes rest at (toe_rest_level), for both bodies: their thresholds are
// heights above a resting toe, and measured from z = 0 a standing toe (4.2 cm) would never be
// under its 4 cm.
// Results over several sequences are the mean of the per-sequence values (not over frames).
#include <ATen/ATen.h>

#include <string>
#include <vector>

#include "geometry/skeleton.h"

namespace sage::eval {

struct Metrics {
  double mpjre = 0, upperre = 0, lowerre = 0, mpjpe = 0, mpjve = 0, handpe = 0, upperpe = 0, lowerpe = 0,
         rootpe = 0, pred_jitter = 0, gt_jitter = 0;
  double pred_foot_skate = 0, gt_foot_skate = 0, pred_contact = 0, gt_contact = 0, contact_precision = 0,
         contact_recall = 0, pred_penetration = 0, gt_penetration = 0, pred_float_bob = 0, gt_float_bob = 0,
         pred_foot_height = 0, gt_foot_height = 0;
};

// Every metric with its JSON key and unit: the released script's in its order, then the foot
// metrics.
struct MetricField {
  const char* key;
  const char* unit;
  double Metrics::*value;
};
const std::vector<MetricField>& metric_fields();

// The fewest frames a sequence needs (jitter uses a third difference).
constexpr int64_t kMinMetricFrames = 4;

// Building blocks; inputs (T,J,3) floating, any device. `joints` empty means every joint.
// Axis-angle difference wrapped through a rotation matrix, mean absolute component, degrees.
double rotation_error_deg(const at::Tensor& gt_axis_angle, const at::Tensor& pred_axis_angle,
                          const std::vector<int>& joints);
double position_error_cm(const at::Tensor& gt_positions, const at::Tensor& pred_positions,
                         const std::vector<int>& joints = {});
double velocity_error_cm_s(const at::Tensor& gt_positions, const at::Tensor& pred_positions, double fps);
double jitter_m_s3(const at::Tensor& positions, double fps);

// Foot joints, and the heights above the resting toe level under which each counts as near the
// floor: EgoEgo's (compute_foot_sliding_for_smpl), serving skating and contact alike.
using geo::smpl::kLeftAnkle;
using geo::smpl::kLeftToe;
using geo::smpl::kRightAnkle;
using geo::smpl::kRightToe;
constexpr double kAnkleFloorHeight = 0.08;  // m
constexpr double kToeFloorHeight = 0.04;    // m
// A foot in contact moves its toe slower than this horizontally (walking swings it at >1 m/s).
constexpr double kContactToeSpeed = 0.2;  // m/s
// The share of frames whose lower toe is at or under the resting level. A low quantile rather
// than the minimum: a single frame of noise or a stumble does not move it; a foot stands on
// the floor far more often than this in walking, running and standing alike.
constexpr double kToeRestQuantile = 0.1;

// The height (m) the toes rest at on the floor: the kToeRestQuantile quantile over frames of the
// lower toe joint's z. EgoEgo estimates its floor the same way (the resting toes' height), with
// clustering. positions (T,22,3).
double toe_rest_level(const at::Tensor& positions);

// Foot skating of Luo et al. 2021 (kinpoly) / Li et al. 2023 (EgoEgo): for each of the ankles
// (H = kAnkleFloorHeight) and toes (H = kToeFloorHeight), over frames t < T-1 where its height
// h = z - level < H, the horizontal displacement from t to t+1 weighted by (2 - 2^(h/H)), summed
// and divided by T; the mean over the 4 joints, times fps: cm/s. positions (T,22,3), z-up.
double foot_skate_cm_s(const at::Tensor& positions, double fps, double level);

// Floor contact per foot (0 left, 1 right) on frames t < T-1: (T-1,2) bool. A foot is in contact
// where its toe is under kToeFloorHeight or its ankle under kAnkleFloorHeight above `level`, and
// its toe's horizontal speed from t to t+1 is under kContactToeSpeed.
at::Tensor foot_contacts(const at::Tensor& positions, double fps, double level);

// Precision and recall of predicted contact labels against the ground truth's (same shape,
// bool), over every foot and frame. With nothing predicted, precision is 1 (no false contact);
// with no true contact, recall is 1 (none missed): both are 1 when both are empty.
struct ContactAgreement {
  double precision = 0, recall = 0;
};
ContactAgreement contact_agreement(const at::Tensor& predicted, const at::Tensor& truth);

// The lowest foot joint's height per frame (min of z over joints 7, 8, 10, 11; floor at 0), as
// its mean depth under the floor (mean of max(0, -h)), its population standard deviation and
// its mean, all in cm. positions (T,22,3).
struct FootHeight {
  double penetration_cm = 0, bob_cm = 0, mean_cm = 0;
};
FootHeight lowest_foot_height(const at::Tensor& positions);

// Global placement of a prediction: FK of local_rotations (T,J,3,3) with the root at its rest
// position, then the whole body translated so that joint `head_joint` lies on head_positions
// (T,3). Returns world joint positions (T,J,3) float64.
at::Tensor place_by_head(const geo::Skeleton& skeleton, const at::Tensor& local_rotations,
                         const at::Tensor& head_positions, int head_joint = geo::smpl::kHead);

// All metrics of one sequence of the 22-joint SMPL body. Axis-angle (T,22,3), positions
// (T,22,3) in metres. Fails (naming `where`) on shape mismatches or fewer than
// kMinMetricFrames frames.
Metrics compute_metrics(const at::Tensor& gt_axis_angle, const at::Tensor& gt_positions,
                        const at::Tensor& pred_axis_angle, const at::Tensor& pred_positions, double fps,
                        const std::string& where);

// Each sequence counts once, whatever its length. Empty input gives all zeros.
Metrics mean_over_sequences(const std::vector<Metrics>& per_sequence);

}  // namespace sage::eval
