#include "io/recording.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>

#include "core/files.h"
#include "core/limits.h"
#include "engine/geometry.h"
#include "engine/world.h"
#include "geometry/rotation.h"
#include "sage/error.h"

namespace sage::io {

namespace {

constexpr std::array<const char*, 3> kTrackers = {"head", "left", "right"};
// Per tracker in a row: position x y z, then quaternion x y z w (the OpenXR/Unity order).
constexpr std::array<const char*, 7> kComponents = {"px", "py", "pz", "qx", "qy", "qz", "qw"};
constexpr int kValuesPerRow = 21;
constexpr double kUnitTolerance = 1e-3;
constexpr int kMaxListedGaps = 5;

struct Row {
  double time = 0;
  std::array<double, kValuesPerRow> values{};
  std::string where;  // "file:line" or "file[frames.N]"
};

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

std::string trim(const std::string& s) {
  size_t b = s.find_first_not_of(" \t\r\n"), e = s.find_last_not_of(" \t\r\n");
  return b == std::string::npos ? std::string() : s.substr(b, e - b + 1);
}

std::vector<std::string> split_commas(const std::string& line) {
  std::vector<std::string> out;
  std::string field;
  std::istringstream in(line);
  while (std::getline(in, field, ',')) out.push_back(trim(field));
  if (!line.empty() && line.back() == ',') out.emplace_back();
  return out;
}

std::string format_field_value(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}

void require_finite(double v, const std::string& where, const std::string& field) {
  if (std::isnan(v)) fail(where, field + " is NaN");
  if (!std::isfinite(v)) fail(where, field + " is infinite");
}

std::string column_name(int tracker, int component) {
  return std::string(kTrackers[tracker]) + "_" + kComponents[component];
}

void check_positions(const std::vector<Row>& rows) {
  for (const auto& row : rows)
    for (int slot = 0; slot < kValuesPerRow; ++slot)
      if (slot % 7 < 3 && std::fabs(row.values[size_t(slot)]) > kMaxPositionMetres)
        fail(row.where, column_name(slot / 7, slot % 7) + " = " +
                            format_field_value(row.values[size_t(slot)]) + " m is beyond the " +
                            format_field_value(kMaxPositionMetres) +
                            " m a tracked position may lie from the origin (metres expected)");
}

std::vector<Row> parse_csv(const std::string& text, const std::string& path) {
  std::vector<Row> rows;
  std::vector<int> column_of;  // value slot -> CSV column
  int time_column = -1;
  size_t num_columns = 0;
  std::istringstream in(text);
  std::string line;
  for (int line_no = 1; std::getline(in, line); ++line_no) {
    std::string content = trim(line);
    if (content.empty() || content[0] == '#') continue;
    const std::string where = path + ":" + std::to_string(line_no);
    auto fields = split_commas(content);
    if (column_of.empty()) {  // the header row
      num_columns = fields.size();
      auto find = [&](const std::string& name) {
        for (size_t c = 0; c < fields.size(); ++c)
          if (lower(fields[c]) == name) return int(c);
        fail(where, "missing column '" + name +
                        "' in the header (docs/recording-format.md: "
                        "timestamp, then head_/left_/right_ px py pz qx qy qz qw)");
      };
      time_column = find("timestamp");
      for (int t = 0; t < 3; ++t)
        for (int c = 0; c < 7; ++c) column_of.push_back(find(column_name(t, c)));
      continue;
    }
    if (fields.size() != num_columns)
      fail(where, std::to_string(fields.size()) + " fields, expected " + std::to_string(num_columns) +
                      " as in the header");
    auto number = [&](int column, const std::string& name) {
      const std::string& s = fields[size_t(column)];
      char* end = nullptr;
      double v = std::strtod(s.c_str(), &end);
      if (s.empty() || end != s.c_str() + s.size())
        fail(where, "column '" + name + "': '" + s + "' is not a number");
      require_finite(v, where, "column '" + name + "'");
      return v;
    };
    Row row;
    row.where = where;
    row.time = number(time_column, "timestamp");
    for (int slot = 0; slot < kValuesPerRow; ++slot)
      row.values[size_t(slot)] = number(column_of[size_t(slot)], column_name(slot / 7, slot % 7));
    rows.push_back(std::move(row));
  }
  if (column_of.empty()) fail(path, "empty recording: no header row");
  return rows;
}

std::vector<Row> parse_json(const std::string& text, const std::string& path,
                            std::optional<engine::World>& file_frame) {
  nlohmann::json doc;
  try {
    doc = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {  // also numbers out of range, e.g. 1e400
    fail(path, std::string("invalid JSON: ") + e.what());
  }
  if (!doc.is_object()) fail(path, "expected a JSON object with a \"frames\" array");
  if (doc.contains("frame")) {
    if (!doc["frame"].is_string()) fail(path + "[frame]", "expected a string");
    file_frame = engine::parse_world(doc["frame"].get<std::string>(), path + "[frame]");
  }
  if (!doc.contains("frames") || !doc["frames"].is_array())
    fail(path, "expected a \"frames\" array (docs/recording-format.md)");
  std::vector<Row> rows;
  const auto& frames = doc["frames"];
  for (size_t i = 0; i < frames.size(); ++i) {
    const std::string where = path + "[frames." + std::to_string(i) + "]";
    const auto& f = frames[i];
    if (!f.is_object()) fail(where, "expected an object with t, head, left, right");
    auto number = [&](const nlohmann::json& v, const std::string& field) {
      // JSON has no NaN; some writers emit null or a string for it.
      if (v.is_null()) fail(where, field + " is null (NaN?)");
      if (!v.is_number()) fail(where, field + " is not a number");
      double x = v.get<double>();
      require_finite(x, where, field);
      return x;
    };
    if (!f.contains("t")) fail(where, "missing \"t\" (timestamp in seconds)");
    Row row;
    row.where = where;
    row.time = number(f["t"], "t");
    for (int t = 0; t < 3; ++t) {
      const std::string name = kTrackers[size_t(t)];
      if (!f.contains(name) || !f[name].is_object())
        fail(where, "missing \"" + name + "\" {position, orientation}");
      const auto& tracker = f[name];
      const std::pair<const char*, size_t> parts[2] = {{"position", 3}, {"orientation", 4}};
      int slot = t * 7;
      for (const auto& [key, count] : parts) {
        const std::string field = name + "." + key;
        if (!tracker.contains(key) || !tracker[key].is_array() || tracker[key].size() != count)
          fail(where, field + ": expected an array of " + std::to_string(count) + " numbers" +
                          (count == 4 ? " (x, y, z, w)" : ""));
        for (size_t k = 0; k < count; ++k)
          row.values[size_t(slot++)] = number(tracker[key][k], field + "[" + std::to_string(k) + "]");
      }
    }
    rows.push_back(std::move(row));
  }
  return rows;
}

// Normalises the quaternions in place; warns once per tracker with the count of rows.
void check_quaternions(std::vector<Row>& rows, std::vector<std::string>& warnings) {
  for (int t = 0; t < 3; ++t) {
    int count = 0;
    std::string first;
    for (auto& row : rows) {
      double* q = &row.values[size_t(t * 7 + 3)];
      double norm = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
      if (norm < 1e-6) fail(row.where, std::string(kTrackers[t]) + " quaternion is zero");
      if (std::abs(norm - 1) > kUnitTolerance) {
        if (count++ == 0)
          first = row.where + ": " + kTrackers[t] + " quaternion has norm " + format_field_value(norm);
        for (int k = 0; k < 4; ++k) q[k] /= norm;
      }
    }
    if (count > 0)
      warnings.push_back(first + " (normalised" +
                         (count > 1 ? "; " + std::to_string(count - 1) + " more rows too" : "") + ")");
  }
}

double check_timestamps(const std::vector<Row>& rows, const std::string& path,
                        const RecordingOptions& options, std::vector<std::string>& warnings) {
  if (rows.size() < 2)
    fail(path, std::to_string(rows.size()) + " frame" + (rows.size() == 1 ? "" : "s") +
                   "; a recording needs at least 2");
  std::vector<double> intervals;
  for (size_t i = 1; i < rows.size(); ++i) {
    double dt = rows[i].time - rows[i - 1].time;
    if (dt < 0)
      fail(rows[i].where, "timestamp " + format_field_value(rows[i].time) + " goes backwards (" +
                              format_field_value(rows[i - 1].time) + " at " + rows[i - 1].where + ")");
    if (dt == 0)
      fail(rows[i].where, "timestamp " + format_field_value(rows[i].time) + " repeats the previous one");
    intervals.push_back(dt);
  }
  auto sorted = intervals;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double median = sorted[sorted.size() / 2];
  if (median > 0.5)
    fail(path, "median frame interval " + format_field_value(median) +
                   " s: timestamps must be in seconds (milliseconds or nanoseconds?)");
  int gaps = 0;
  for (size_t i = 0; i < intervals.size(); ++i) {
    if (intervals[i] <= options.gap_factor * median || intervals[i] > options.max_gap_seconds) continue;
    if (gaps++ < kMaxListedGaps)
      warnings.push_back(rows[i + 1].where + ": gap of " + format_field_value(intervals[i]) +
                         " s before this frame (median interval " + format_field_value(median) +
                         " s), filled by interpolation");
  }
  if (gaps > kMaxListedGaps)
    warnings.push_back(path + ": " + std::to_string(gaps - kMaxListedGaps) + " more gaps");
  return 1.0 / median;
}

bool uniform_at(const std::vector<Row>& rows, double fps) {
  for (size_t i = 1; i < rows.size(); ++i)
    if (std::abs((rows[i].time - rows[i - 1].time) * fps - 1.0) > 1e-3) return false;
  return true;
}

// Row values -> positions (N,3,3) and quaternions (N,3,4) as (w,x,y,z).
void rows_to_tensors(const std::vector<Row>& rows, at::Tensor& positions, at::Tensor& quats) {
  const int64_t N = int64_t(rows.size());
  positions = at::empty({N, 3, 3}, at::kDouble);
  quats = at::empty({N, 3, 4}, at::kDouble);
  auto p = positions.accessor<double, 3>();
  auto q = quats.accessor<double, 3>();
  for (int64_t i = 0; i < N; ++i) {
    const auto& v = rows[size_t(i)].values;
    for (int t = 0; t < 3; ++t) {
      const double* s = &v[size_t(t * 7)];
      p[i][t][0] = s[0], p[i][t][1] = s[1], p[i][t][2] = s[2];
      q[i][t][0] = s[6], q[i][t][1] = s[3], q[i][t][2] = s[4], q[i][t][3] = s[5];
    }
  }
}

// Uniform samples at `fps` from the first timestamp to the last, each between the rows around
// it by the engine's rule (engine::interpolate_poses): positions (N,3,3), quaternions (N,3,4)
// (w,x,y,z) in, the samples' out.
void resample(const std::vector<Row>& rows, double fps, at::Tensor& positions, at::Tensor& quats) {
  const double t0 = rows.front().time, span = rows.back().time - t0;
  const int64_t M = int64_t(std::floor((span + engine::kTickToleranceSeconds) * fps)) + 1;
  const at::Tensor p_in = positions.contiguous(), q_in = quats.contiguous();
  const double *p_rows = p_in.data_ptr<double>(), *q_rows = q_in.data_ptr<double>();
  positions = at::empty({M, 3, 3}, at::kDouble);
  quats = at::empty({M, 3, 4}, at::kDouble);
  double *p_out = positions.data_ptr<double>(), *q_out = quats.data_ptr<double>();
  size_t seg = 0;
  for (int64_t k = 0; k < M; ++k) {
    double tau = t0 + double(k) / fps;
    while (seg + 2 < rows.size() && rows[seg + 1].time <= tau) ++seg;
    const double w = (tau - rows[seg].time) / (rows[seg + 1].time - rows[seg].time);
    engine::Quat qa[3], qb[3];
    engine::Vec3 pa[3], pb[3];
    for (int t = 0; t < 3; ++t) {
      std::copy_n(q_rows + (seg * 3 + size_t(t)) * 4, 4, qa[t].begin());
      std::copy_n(q_rows + ((seg + 1) * 3 + size_t(t)) * 4, 4, qb[t].begin());
      std::copy_n(p_rows + (seg * 3 + size_t(t)) * 3, 3, pa[t].begin());
      std::copy_n(p_rows + ((seg + 1) * 3 + size_t(t)) * 3, 3, pb[t].begin());
    }
    engine::Quat q[3];
    engine::Vec3 p[3];
    engine::interpolate_poses(qa, pa, qb, pb, 3, std::clamp(w, 0.0, 1.0), q, p);
    for (int t = 0; t < 3; ++t) {
      std::copy_n(q[t].begin(), 4, q_out + (k * 3 + t) * 4);
      std::copy_n(p[t].begin(), 3, p_out + (k * 3 + t) * 3);
    }
  }
}

// engine/world.h's change of basis (R_amass = W R B, v_amass = W v) as tensors.
struct FrameChange {
  at::Tensor world, joint;
};

FrameChange frame_change(engine::World frame) {
  const engine::WorldChange change = engine::world_change(frame);
  auto matrix = [](const engine::Mat3& m) {
    return at::tensor(std::vector<double>(m.begin(), m.end()), at::kDouble).view({3, 3});
  };
  return {matrix(change.world), matrix(change.joint)};
}

}  // namespace

at::Tensor rotation_to_amass(const at::Tensor& rotations, engine::World frame) {
  auto change = frame_change(frame);
  auto R = rotations.to(at::kDouble);
  return at::matmul(at::matmul(change.world, R), change.joint);
}

at::Tensor position_to_amass(const at::Tensor& positions, engine::World frame) {
  auto change = frame_change(frame);
  return at::matmul(change.world, positions.to(at::kDouble).unsqueeze(-1)).squeeze(-1);
}

at::Tensor rotation_from_amass(const at::Tensor& rotations, engine::World frame) {
  auto change = frame_change(frame);
  auto R = rotations.to(at::kDouble);
  return at::matmul(at::matmul(change.world.t(), R), change.joint.t());
}

at::Tensor position_from_amass(const at::Tensor& positions, engine::World frame) {
  auto change = frame_change(frame);
  return at::matmul(change.world.t(), positions.to(at::kDouble).unsqueeze(-1)).squeeze(-1);
}

at::Tensor local_rotation_from_amass(const at::Tensor& local_rotations, engine::World frame) {
  auto change = frame_change(frame);
  return at::matmul(at::matmul(change.joint, local_rotations.to(at::kDouble)), change.joint.t());
}

at::Tensor joint_offset_from_amass(const at::Tensor& offsets, engine::World frame) {
  auto change = frame_change(frame);
  return at::matmul(change.joint, offsets.to(at::kDouble).unsqueeze(-1)).squeeze(-1);
}

std::pair<int64_t, int64_t> segment_bounds(const std::vector<int64_t>& segment_starts, size_t i,
                                           int64_t frames) {
  return {segment_starts[i], i + 1 < segment_starts.size() ? segment_starts[i + 1] : frames};
}

TrackerRecording read_recording(const std::string& path, const RecordingOptions& options) {
  require_regular_file(path);
  return parse_recording(read_file(path), path, options);
}

TrackerRecording parse_recording(const std::string& text, const std::string& path,
                                 const RecordingOptions& options) {
  std::string ext =
      lower(path.substr(path.find_last_of('.') == std::string::npos ? path.size() : path.find_last_of('.')));
  if (ext == ".gz") {
    std::string stem = path.substr(0, path.size() - 3);
    auto dot = stem.find_last_of('.');
    ext = dot == std::string::npos ? "" : lower(stem.substr(dot));
  }
  std::optional<engine::World> file_frame;
  std::vector<Row> rows;
  if (ext == ".csv")
    rows = parse_csv(text, path);
  else if (ext == ".json")
    rows = parse_json(text, path, file_frame);
  else
    fail(path, "unknown recording format '" + ext + "', expected .csv or .json");

  TrackerRecording rec;
  if (options.frame && file_frame && *options.frame != *file_frame)
    fail(path, "the file says frame '" + std::string(engine::world_name(*file_frame)) + "' but '" +
                   engine::world_name(*options.frame) + "' was asked for");
  rec.frame = options.frame ? *options.frame : file_frame.value_or(engine::World::Amass);

  check_positions(rows);
  check_quaternions(rows, rec.warnings);
  rec.source_fps = check_timestamps(rows, path, options, rec.warnings);
  rec.fps = options.target_fps;

  if (!(options.max_gap_seconds > 0) || !std::isfinite(options.max_gap_seconds))
    fail(path, "max_gap_seconds must be a positive number of seconds");
  // Segments end at gaps longer than max_gap_seconds; each is made uniform on its own.
  std::vector<at::Tensor> segment_positions, segment_quats;
  rec.segment_starts.clear();
  int64_t frames = 0;
  for (size_t begin = 0; begin < rows.size();) {
    size_t end = begin + 1;
    while (end < rows.size() && rows[end].time - rows[end - 1].time <= options.max_gap_seconds) ++end;
    const std::vector<Row> segment(rows.begin() + std::ptrdiff_t(begin), rows.begin() + std::ptrdiff_t(end));
    at::Tensor positions, quats;
    rows_to_tensors(segment, positions, quats);
    if (segment.size() > 1 && !uniform_at(segment, rec.fps)) {
      resample(segment, rec.fps, positions, quats);
      rec.resampled = true;
    }
    rec.segment_starts.push_back(frames);
    frames += positions.size(0);
    if (end < rows.size() && rec.segment_starts.size() <= size_t(kMaxListedGaps))
      rec.warnings.push_back(
          rows[end].where + ": gap of " + format_field_value(rows[end].time - rows[end - 1].time) +
          " s, longer than " + format_field_value(options.max_gap_seconds) +
          " s: the motion restarts here (a new segment from output frame " + std::to_string(frames) + ")");
    segment_positions.push_back(positions);
    segment_quats.push_back(quats);
    begin = end;
  }
  if (rec.segment_starts.size() > size_t(kMaxListedGaps) + 1)
    rec.warnings.push_back(path + ": " + std::to_string(rec.segment_starts.size() - 1 - kMaxListedGaps) +
                           " more gaps longer than " + format_field_value(options.max_gap_seconds) + " s");
  at::Tensor positions = at::cat(segment_positions), quats = at::cat(segment_quats);
  if (rec.resampled)
    rec.warnings.push_back(path + ": resampled from " + format_field_value(rec.source_fps) + " fps to " +
                           format_field_value(rec.fps) + " fps (" + std::to_string(rows.size()) + " -> " +
                           std::to_string(positions.size(0)) + " frames)");
  rec.rotations = rotation_to_amass(geo::quaternion_to_matrix(quats), rec.frame);
  rec.positions = position_to_amass(positions, rec.frame);
  if (rec.num_frames() < options.window)
    rec.warnings.push_back(path + ": " + std::to_string(rec.num_frames()) +
                           " frames, shorter than the model window of " + std::to_string(options.window) +
                           "; the window is padded with copies of the first frame");
  return rec;
}

void write_recording_csv(const std::string& path, const at::Tensor& rotations, const at::Tensor& positions,
                         double fps) {
  if (!rotations.defined() || rotations.dim() != 4 || rotations.size(1) != 3 || rotations.size(2) != 3 ||
      rotations.size(3) != 3)
    fail(path, "expected rotations of shape (T,3,3,3)");
  const int64_t T = rotations.size(0);
  if (!positions.defined() || positions.sizes() != at::IntArrayRef({T, 3, 3}))
    fail(path, "expected positions of shape (" + std::to_string(T) + ",3,3)");
  auto q = geo::matrix_to_quaternion(rotations.to(at::kDouble)).contiguous();  // (w,x,y,z)
  auto p = positions.to(at::kDouble).contiguous();
  auto qa = q.accessor<double, 3>();
  auto pa = p.accessor<double, 3>();
  std::string out = "# sage tracker recording, frame amass (z-up, metres)\ntimestamp";
  for (int t = 0; t < 3; ++t)
    for (int c = 0; c < 7; ++c) out += "," + column_name(t, c);
  out += "\n";
  char buf[64];
  for (int64_t i = 0; i < T; ++i) {
    std::snprintf(buf, sizeof buf, "%.12f", double(i) / fps);
    out += buf;
    for (int t = 0; t < 3; ++t) {
      const double values[7] = {pa[i][t][0], pa[i][t][1], pa[i][t][2], qa[i][t][1],
                                qa[i][t][2], qa[i][t][3], qa[i][t][0]};
      for (double v : values) {
        std::snprintf(buf, sizeof buf, ",%.9g", v);
        out += buf;
      }
    }
    out += "\n";
  }
  write_file_atomic(path, out);
}

}  // namespace sage::io
