#pragma once
// The evaluation metrics of SAGE.md section 7, computed per sequence exactly as the released
// evaluation script does (utils/metrics.py and utils/evaluate.py of the reference code):
//   mpjre        mean |wrap(aa_gt - aa_pred)| over the 21 non-root joints and the 3 components, deg
//   upperre/lowerre  the same over the evaluation groups (root included in lower), deg
//   mpjpe        mean joint position error, cm (prediction placed by the observed head)
//   handpe/upperpe/lowerpe/rootpe  the same over the evaluation groups, cm
//   mpjve        mean velocity error, velocities = frame differences x fps, cm/s
//   pred_jitter/gt_jitter  mean ||third difference x fps^3|| over joints and frames, m/s^3
// Results over several sequences are the mean of the per-sequence values (not over frames).
#include <ATen/ATen.h>

#include <string>
#include <vector>

#include "geometry/skeleton.h"

namespace sage::eval {

struct Metrics {
  double mpjre = 0, upperre = 0, lowerre = 0, mpjpe = 0, mpjve = 0, handpe = 0, upperpe = 0, lowerpe = 0,
         rootpe = 0, pred_jitter = 0, gt_jitter = 0;
};

// Every metric with its JSON key and unit, in the released script's order.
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
