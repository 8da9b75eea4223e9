#include "engine/calibration.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

#include "core/files.h"
#include "core/limits.h"
#include "engine/t_pose.h"
#include "sage/error.h"

namespace sage::engine {
namespace {

// The head joint lies at about this share of standing height (the crown above it).
constexpr double kHeadShareOfHeight = 0.9;

double quantile(std::vector<double> values, double q) {
  std::sort(values.begin(), values.end());
  const double at = q * double(values.size() - 1);
  const size_t below = size_t(std::floor(at));
  const size_t above = std::min(below + 1, values.size() - 1);
  return values[below] + (at - double(below)) * (values[above] - values[below]);
}

bool finite(const Vec3& v) { return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]); }

std::array<Vec3, 22> t_pose_rest(const Body& body) {
  const TPose pose = t_pose(body);
  std::array<Vec3, 22> p;
  for (size_t j = 0; j < 22; ++j) {
    const int parent = pose.body.parents[j];
    p[j] = parent < 0 ? Vec3{0, 0, 0} : add(p[size_t(parent)], pose.body.offsets[j]);
  }
  return p;
}

// The T-pose head above the body's lowest joint.
double head_above_feet(const Body& body) {
  const auto rest = t_pose_rest(body);  // SMPL's axes: y up
  double lowest = rest[0][1];
  for (const Vec3& p : rest) lowest = std::min(lowest, p[1]);
  return rest[size_t(smpl::kHead)][1] - lowest;
}

// "[0.2, 3]": the range of body scales, for messages.
std::string scale_range() {
  return "[" + format_number(kMinBodyScale) + ", " + format_number(kMaxBodyScale) + "]";
}

bool valid_scale(double v) { return v >= kMinBodyScale && v <= kMaxBodyScale; }

}  // namespace

double standing_head_height(const Body& body) { return head_above_feet(body) * (1 + kStandingFootShare); }

double standing_foot_height(const Body& body) { return head_above_feet(body) * kStandingFootShare; }

double t_pose_wrist_span(const Body& body) {
  const auto rest = t_pose_rest(body);
  return norm(sub(rest[size_t(smpl::kLeftWrist)], rest[size_t(smpl::kRightWrist)]));
}

BodyCalibration calibrate_body(const Body& model_body, const Vec3* head, const Vec3* left_wrist,
                               const Vec3* right_wrist, int64_t count, const std::string& where) {
  if (count < 1) fail(where, "no poses to calibrate the body from");
  std::vector<double> heights, spans;
  for (int64_t i = 0; i < count; ++i) {
    if (!finite(head[i]) || !finite(left_wrist[i]) || !finite(right_wrist[i]))
      fail(where, "sample " + std::to_string(i) + " holds a value that is not finite");
    heights.push_back(head[i][2]);
    spans.push_back(norm(sub(left_wrist[i], right_wrist[i])));
  }
  BodyCalibration c;
  c.samples = count;
  c.head_height = quantile(heights, 0.5);
  if (!(c.head_height > 0.3))
    fail(where, "the tracked head is " + std::to_string(c.head_height) +
                    " m above the floor (z = 0 in the AMASS frame): calibration needs the user "
                    "standing, with the floor at height 0 (a stage/floor-level tracking space)");
  c.model_head_height = standing_head_height(model_body);
  c.scale = c.head_height / c.model_head_height;
  c.wrist_span = quantile(spans, 0.95);
  c.model_wrist_span = t_pose_wrist_span(model_body);
  c.arms_measured = c.wrist_span >= kTPoseSpanShare * c.scale * c.model_wrist_span;
  // The span is wrist to wrist across the shoulders: the arms' own bones (both upper arms and
  // forearms) take what the scaled shoulders leave.
  if (c.arms_measured) {
    const auto rest = t_pose_rest(model_body);
    const double shoulders = norm(sub(rest[16], rest[17]));
    c.arm_scale = (c.wrist_span - c.scale * shoulders) / (c.model_wrist_span - shoulders);
  } else {
    c.arm_scale = c.scale;
  }
  c.height = c.head_height / kHeadShareOfHeight;
  // What read_body_file refuses is never written.
  char what[256];
  if (!valid_scale(c.scale)) {
    std::snprintf(what, sizeof what,
                  "the tracked head is %.3f m above the floor: the body x%.3g of the model's (standing "
                  "head height %.3f m), outside ",
                  c.head_height, c.scale, c.model_head_height);
    fail(where, what + scale_range() + " (is the floor at height 0 and the user standing?)");
  }
  if (!valid_scale(c.arm_scale)) {
    std::snprintf(what, sizeof what,
                  "the wrists are %.3f m apart: the arms x%.3g of the model's (a T-pose span of %.3f m), "
                  "outside ",
                  c.wrist_span, c.arm_scale, c.model_wrist_span);
    fail(where, what + scale_range() + " (are the tracked points the head and the wrists?)");
  }
  return c;
}

Body scaled_body(const Body& body, const BodyCalibration& calibration) {
  Body out = body;
  for (size_t j = 0; j < 22; ++j) {
    const bool arm = j == 18 || j == 19 || j == 20 || j == 21;  // elbows and wrists: arm bones
    out.offsets[j] = scale(body.offsets[j], arm ? calibration.arm_scale : calibration.scale);
  }
  return out;
}

std::string body_file_json(const BodyCalibration& c, const std::string& model, const std::string& source) {
  nlohmann::ordered_json doc;
  doc["format"] = "sage-body";
  doc["model"] = model;
  doc["source"] = source;
  doc["samples"] = c.samples;
  doc["head_height_m"] = c.head_height;
  doc["height_m"] = c.height;
  doc["wrist_span_m"] = c.wrist_span;
  doc["arms_measured"] = c.arms_measured;
  doc["model_head_height_m"] = c.model_head_height;
  doc["model_wrist_span_m"] = c.model_wrist_span;
  doc["scale"] = c.scale;
  doc["arm_scale"] = c.arm_scale;
  return doc.dump(2) + "\n";
}

BodyCalibration read_body_file(const std::string& path) {
  nlohmann::json doc;
  try {
    doc = nlohmann::json::parse(read_file(path));
  } catch (const nlohmann::json::exception& e) {
    fail(path, std::string("not a body file (JSON from sage calibrate): ") + e.what(), ErrorKind::File);
  }
  if (!doc.is_object())
    fail(path, "expected a JSON object (a body file from sage calibrate)", ErrorKind::File);
  BodyCalibration c;
  auto number = [&](const char* key) {
    if (!doc.contains(key) || !doc[key].is_number())
      fail(path + "[" + key + "]", "expected a number (a body file from sage calibrate)", ErrorKind::File);
    const double v = doc[key].get<double>();
    if (!valid_scale(v))
      fail(path + "[" + key + "]", "expected a scale in " + scale_range() + ", got " + format_number(v),
           ErrorKind::File);
    return v;
  };
  c.scale = number("scale");
  c.arm_scale = number("arm_scale");
  return c;
}

}  // namespace sage::engine
