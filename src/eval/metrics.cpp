#include "eval/metrics.h"

#include <cmath>

#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "sage/error.h"

namespace sage::eval {

namespace {

constexpr double kDegrees = 180.0 / M_PI;
constexpr double kCentimetres = 100.0;

at::Tensor as_double(const at::Tensor& t) { return t.to(at::kDouble); }

template <size_t N>
std::vector<int> joint_list(const std::array<int, N>& joints) {
  return {joints.begin(), joints.end()};
}

at::Tensor select_joints(const at::Tensor& t, const std::vector<int>& joints) {
  if (joints.empty()) return t;
  auto index = at::tensor(std::vector<int64_t>(joints.begin(), joints.end()),
                          at::TensorOptions().dtype(at::kLong).device(t.device()));
  return t.index_select(-2, index);
}

void require_joint_tensor(const at::Tensor& t, int64_t frames, const char* what, const std::string& where) {
  if (!t.defined() || t.dim() != 3 || t.size(1) != geo::smpl::kNumJoints || t.size(2) != 3)
    fail(where, std::string(what) + ": expected shape (T,22,3), got " +
                    (t.defined() ? c10::str(t.sizes()) : std::string("none")));
  if (t.size(0) != frames)
    fail(where, std::string(what) + ": " + std::to_string(t.size(0)) + " frames, expected " +
                    std::to_string(frames));
  if (!at::isFloatingType(t.scalar_type()))
    fail(where, std::string(what) + ": expected a floating-point array");
}

// Height (T) and horizontal displacement to the next frame (T-1) of one joint.
struct JointTrack {
  at::Tensor height, step;
};
JointTrack track(const at::Tensor& positions, int joint) {
  auto p = as_double(positions).select(-2, joint);
  const int64_t T = p.size(0);
  auto xy = p.narrow(-1, 0, 2);
  return {p.select(-1, 2), (xy.narrow(0, 1, T - 1) - xy.narrow(0, 0, T - 1)).norm(2, -1)};
}

}  // namespace

const std::vector<MetricField>& metric_fields() {
  static const std::vector<MetricField> fields = {
      {"mpjre", "deg", &Metrics::mpjre},
      {"upperre", "deg", &Metrics::upperre},
      {"lowerre", "deg", &Metrics::lowerre},
      {"mpjpe", "cm", &Metrics::mpjpe},
      {"mpjve", "cm/s", &Metrics::mpjve},
      {"handpe", "cm", &Metrics::handpe},
      {"upperpe", "cm", &Metrics::upperpe},
      {"lowerpe", "cm", &Metrics::lowerpe},
      {"rootpe", "cm", &Metrics::rootpe},
      {"pred_jitter", "m/s^3", &Metrics::pred_jitter},
      {"gt_jitter", "m/s^3", &Metrics::gt_jitter},
      {"pred_foot_skate", "cm/s", &Metrics::pred_foot_skate},
      {"gt_foot_skate", "cm/s", &Metrics::gt_foot_skate},
      {"pred_contact", "fraction", &Metrics::pred_contact},
      {"gt_contact", "fraction", &Metrics::gt_contact},
      {"contact_precision", "fraction", &Metrics::contact_precision},
      {"contact_recall", "fraction", &Metrics::contact_recall},
      {"pred_penetration", "cm", &Metrics::pred_penetration},
      {"gt_penetration", "cm", &Metrics::gt_penetration},
      {"pred_float_bob", "cm", &Metrics::pred_float_bob},
      {"gt_float_bob", "cm", &Metrics::gt_float_bob},
      {"pred_foot_height", "cm", &Metrics::pred_foot_height},
      {"gt_foot_height", "cm", &Metrics::gt_foot_height},
  };
  return fields;
}

double rotation_error_deg(const at::Tensor& gt_axis_angle, const at::Tensor& pred_axis_angle,
                          const std::vector<int>& joints) {
  // The componentwise difference of two axis-angle vectors is not a rotation difference; the
  // released script wraps it through a matrix so components stay within [-pi, pi].
  auto diff = select_joints(as_double(gt_axis_angle) - as_double(pred_axis_angle), joints);
  auto wrapped = geo::matrix_to_axis_angle(geo::axis_angle_to_matrix(diff));
  return wrapped.abs().mean().item<double>() * kDegrees;
}

double position_error_cm(const at::Tensor& gt_positions, const at::Tensor& pred_positions,
                         const std::vector<int>& joints) {
  auto dist = (as_double(gt_positions) - as_double(pred_positions)).norm(2, -1, true);
  return select_joints(dist, joints).mean().item<double>() * kCentimetres;
}

double velocity_error_cm_s(const at::Tensor& gt_positions, const at::Tensor& pred_positions, double fps) {
  auto velocity = [fps](const at::Tensor& p) {
    auto d = as_double(p);
    const int64_t T = d.size(0);
    return (d.narrow(0, 1, T - 1) - d.narrow(0, 0, T - 1)) * fps;
  };
  return (velocity(gt_positions) - velocity(pred_positions)).norm(2, -1).mean().item<double>() * kCentimetres;
}

double jitter_m_s3(const at::Tensor& positions, double fps) {
  auto p = as_double(positions);
  const int64_t n = p.size(0) - 3;
  auto third = p.narrow(0, 3, n) - 3 * p.narrow(0, 2, n) + 3 * p.narrow(0, 1, n) - p.narrow(0, 0, n);
  return (third * (fps * fps * fps)).norm(2, -1).mean().item<double>();
}

double toe_rest_level(const at::Tensor& positions) {
  auto toes = select_joints(as_double(positions), {kLeftToe, kRightToe}).select(-1, 2);
  return at::quantile(std::get<0>(toes.min(-1)), kToeRestQuantile).item<double>();
}

double foot_skate_cm_s(const at::Tensor& positions, double fps, double level) {
  const int64_t T = positions.size(0);
  const std::pair<int, double> joints[] = {{kLeftAnkle, kAnkleFloorHeight},
                                           {kLeftToe, kToeFloorHeight},
                                           {kRightAnkle, kAnkleFloorHeight},
                                           {kRightToe, kToeFloorHeight}};
  double sum = 0;
  for (const auto& [joint, H] : joints) {
    auto [height, step] = track(positions, joint);
    auto h = height.narrow(0, 0, T - 1) - level;  // the frame a step starts from
    auto weight = 2 - at::pow(2.0, h / H);
    sum += at::where(h < H, step * weight, at::zeros_like(step)).sum().item<double>() / double(T);
  }
  return sum / 4 * fps * kCentimetres;
}

at::Tensor foot_contacts(const at::Tensor& positions, double fps, double level) {
  const int64_t T = positions.size(0);
  std::vector<at::Tensor> feet;
  for (const auto& [ankle, toe] : {std::pair{kLeftAnkle, kLeftToe}, std::pair{kRightAnkle, kRightToe}}) {
    auto a = track(positions, ankle);
    auto t = track(positions, toe);
    auto near_floor = (t.height - level < kToeFloorHeight).logical_or(a.height - level < kAnkleFloorHeight);
    feet.push_back(near_floor.narrow(0, 0, T - 1).logical_and(t.step * fps < kContactToeSpeed));
  }
  return at::stack(feet, 1);
}

ContactAgreement contact_agreement(const at::Tensor& predicted, const at::Tensor& truth) {
  const double both = predicted.logical_and(truth).sum().item<double>();
  const double claimed = predicted.sum().item<double>(), real = truth.sum().item<double>();
  return {claimed > 0 ? both / claimed : 1.0, real > 0 ? both / real : 1.0};
}

FootHeight lowest_foot_height(const at::Tensor& positions) {
  auto feet = select_joints(as_double(positions), {kLeftAnkle, kRightAnkle, kLeftToe, kRightToe});
  auto lowest = std::get<0>(feet.select(-1, 2).min(-1));
  return {at::clamp_min(-lowest, 0).mean().item<double>() * kCentimetres,
          lowest.std(/*unbiased=*/false).item<double>() * kCentimetres,
          lowest.mean().item<double>() * kCentimetres};
}

at::Tensor place_by_head(const geo::Skeleton& skeleton, const at::Tensor& local_rotations,
                         const at::Tensor& head_positions, int head_joint) {
  if (head_joint < 0 || head_joint >= skeleton.num_joints())
    fail("place_by_head", "head joint " + std::to_string(head_joint) + " outside the skeleton");
  auto rotations = as_double(local_rotations);
  auto fk = geo::forward_kinematics(skeleton, rotations).positions;
  auto head = as_double(head_positions).to(fk.device());
  if (head.dim() != 2 || head.size(-1) != 3 || head.size(0) != fk.size(0))
    fail("place_by_head", "expected head positions of shape (" + std::to_string(fk.size(0)) + ",3), got " +
                              c10::str(head_positions.sizes()));
  auto shift = head - fk.select(-2, head_joint);
  return fk + shift.unsqueeze(-2);
}

Metrics compute_metrics(const at::Tensor& gt_axis_angle, const at::Tensor& gt_positions,
                        const at::Tensor& pred_axis_angle, const at::Tensor& pred_positions, double fps,
                        const std::string& where) {
  if (!gt_axis_angle.defined() || gt_axis_angle.dim() != 3)
    fail(where, "ground-truth rotations: expected shape (T,22,3)");
  const int64_t T = gt_axis_angle.size(0);
  require_joint_tensor(gt_axis_angle, T, "ground-truth rotations", where);
  require_joint_tensor(gt_positions, T, "ground-truth positions", where);
  require_joint_tensor(pred_axis_angle, T, "predicted rotations", where);
  require_joint_tensor(pred_positions, T, "predicted positions", where);
  if (T < kMinMetricFrames)
    fail(where, std::to_string(T) + " frames; the metrics need at least " + std::to_string(kMinMetricFrames));
  if (!(fps > 0)) fail(where, "frame rate must be positive, got " + std::to_string(fps));

  namespace smpl = geo::smpl;
  std::vector<int> non_root;
  for (int j = 1; j < smpl::kNumJoints; ++j) non_root.push_back(j);

  Metrics m;
  m.mpjre = rotation_error_deg(gt_axis_angle, pred_axis_angle, non_root);
  m.upperre = rotation_error_deg(gt_axis_angle, pred_axis_angle, joint_list(smpl::kEvalUpper));
  m.lowerre = rotation_error_deg(gt_axis_angle, pred_axis_angle, joint_list(smpl::kEvalLower));
  m.mpjpe = position_error_cm(gt_positions, pred_positions);
  m.mpjve = velocity_error_cm_s(gt_positions, pred_positions, fps);
  m.handpe = position_error_cm(gt_positions, pred_positions, joint_list(smpl::kEvalHands));
  m.upperpe = position_error_cm(gt_positions, pred_positions, joint_list(smpl::kEvalUpper));
  m.lowerpe = position_error_cm(gt_positions, pred_positions, joint_list(smpl::kEvalLower));
  m.rootpe = position_error_cm(gt_positions, pred_positions, joint_list(smpl::kEvalRoot));
  m.pred_jitter = jitter_m_s3(pred_positions, fps);
  m.gt_jitter = jitter_m_s3(gt_positions, fps);
  // The prediction is to stand where the truth stands: one resting level for both bodies, so a
  // floating prediction loses contacts instead of being measured from its own floating feet.
  const double level = toe_rest_level(gt_positions);
  m.pred_foot_skate = foot_skate_cm_s(pred_positions, fps, level);
  m.gt_foot_skate = foot_skate_cm_s(gt_positions, fps, level);
  auto pred_contacts = foot_contacts(pred_positions, fps, level);
  auto gt_contacts = foot_contacts(gt_positions, fps, level);
  m.pred_contact = pred_contacts.any(1).to(at::kDouble).mean().item<double>();
  m.gt_contact = gt_contacts.any(1).to(at::kDouble).mean().item<double>();
  const auto agreement = contact_agreement(pred_contacts, gt_contacts);
  m.contact_precision = agreement.precision;
  m.contact_recall = agreement.recall;
  const auto pred_height = lowest_foot_height(pred_positions), gt_height = lowest_foot_height(gt_positions);
  m.pred_penetration = pred_height.penetration_cm;
  m.gt_penetration = gt_height.penetration_cm;
  m.pred_float_bob = pred_height.bob_cm;
  m.gt_float_bob = gt_height.bob_cm;
  m.pred_foot_height = pred_height.mean_cm;
  m.gt_foot_height = gt_height.mean_cm;
  return m;
}

Metrics mean_over_sequences(const std::vector<Metrics>& per_sequence) {
  Metrics mean;
  if (per_sequence.empty()) return mean;
  for (const auto& field : metric_fields()) {
    double sum = 0;
    for (const auto& m : per_sequence) sum += m.*field.value;
    mean.*field.value = sum / double(per_sequence.size());
  }
  return mean;
}

}  // namespace sage::eval
