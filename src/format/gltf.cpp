#include "format/gltf.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <nlohmann/json.hpp>

#include "core/files.h"
#include "sage/error.h"

namespace sage::format {

namespace {

using json = nlohmann::json;
using Vec3 = std::array<double, 3>;

constexpr int kFloat = 5126, kUnsignedByte = 5121, kUnsignedShort = 5123;
constexpr int kArrayBuffer = 34962, kElementArrayBuffer = 34963;
constexpr double kBoneHalfWidth = 0.03;  // metres: the boxes read as limbs at a human's scale
constexpr double kHeadHalfSize = 0.09;
constexpr double kShortestBone = 0.01;  // shorter bones (SMPL's near-coincident joints) get no box

Vec3 sub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
Vec3 add_scaled(const Vec3& a, const Vec3& d, double s) {
  return {a[0] + s * d[0], a[1] + s * d[1], a[2] + s * d[2]};
}
Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
double norm(const Vec3& a) { return std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]); }
Vec3 normalized(const Vec3& a) {
  const double n = norm(a);
  return {a[0] / n, a[1] / n, a[2] / n};
}

// The mesh, in the bind (rest) pose: flat-shaded boxes, each bound rigidly to one joint.
struct Mesh {
  std::vector<float> positions, normals, weights;
  std::vector<uint8_t> joints;
  std::vector<uint16_t> indices;

  // A box spanning `center - axis*half_length` .. `center + axis*half_length`, `half_width` wide.
  void add_box(const Vec3& center, const Vec3& axis, double half_length, double half_width, int joint) {
    const Vec3 helper = std::abs(axis[1]) < 0.9 ? Vec3{0, 1, 0} : Vec3{1, 0, 0};
    const Vec3 side = normalized(cross(helper, axis)), up = cross(axis, side);  // right-handed
    const std::array<Vec3, 3> frame{side, up, axis};
    const std::array<double, 3> half{half_width, half_width, half_length};
    for (int face = 0; face < 6; ++face) {
      const int k = face / 2;
      const double s = face % 2 ? -1.0 : 1.0;
      const Vec3& n = frame[size_t(k)];
      const Vec3& a = frame[size_t((k + 1) % 3)];
      const Vec3& b = frame[size_t((k + 2) % 3)];
      const double ha = half[size_t((k + 1) % 3)], hb = half[size_t((k + 2) % 3)];
      const uint16_t first = uint16_t(positions.size() / 3);
      // Corners counter-clockwise seen from outside (n * s).
      const double corners[4][2] = {{-1, -1}, {1, -1}, {1, 1}, {-1, 1}};
      for (const auto& c : corners) {
        Vec3 p = add_scaled(center, n, s * half[size_t(k)]);
        p = add_scaled(p, a, s * c[0] * ha);
        p = add_scaled(p, b, c[1] * hb);
        for (int i = 0; i < 3; ++i) {
          positions.push_back(float(p[size_t(i)]));
          normals.push_back(float(s * n[size_t(i)]));
        }
        joints.insert(joints.end(), {uint8_t(joint), 0, 0, 0});
        weights.insert(weights.end(), {1.0f, 0.0f, 0.0f, 0.0f});
      }
      indices.insert(indices.end(), {first, uint16_t(first + 1), uint16_t(first + 2), first,
                                     uint16_t(first + 2), uint16_t(first + 3)});
    }
  }
};

// The binary buffer and the JSON that describes its pieces.
struct Builder {
  std::vector<uint8_t> bin;
  json buffer_views = json::array(), accessors = json::array();

  template <typename T>
  int view(const std::vector<T>& values, int target) {
    while (bin.size() % 4) bin.push_back(0);
    json v = {{"buffer", 0}, {"byteOffset", bin.size()}, {"byteLength", values.size() * sizeof(T)}};
    if (target) v["target"] = target;
    const auto* bytes = reinterpret_cast<const uint8_t*>(values.data());
    bin.insert(bin.end(), bytes, bytes + values.size() * sizeof(T));
    buffer_views.push_back(v);
    return int(buffer_views.size()) - 1;
  }

  template <typename T>
  int accessor(const std::vector<T>& values, int component, const char* type, int components, int target,
               bool bounds) {
    json a = {{"bufferView", view(values, target)},
              {"componentType", component},
              {"count", values.size() / size_t(components)},
              {"type", type}};
    if (bounds) {  // POSITION and animation inputs must carry them
      std::vector<double> lo(size_t(components), INFINITY), hi(size_t(components), -INFINITY);
      for (size_t i = 0; i < values.size(); ++i) {
        lo[i % size_t(components)] = std::min(lo[i % size_t(components)], double(values[i]));
        hi[i % size_t(components)] = std::max(hi[i % size_t(components)], double(values[i]));
      }
      a["min"] = lo;
      a["max"] = hi;
    }
    accessors.push_back(a);
    return int(accessors.size()) - 1;
  }
};

void append_chunk(std::string& out, uint32_t type, const std::string& data, char pad) {
  std::string chunk = data;
  while (chunk.size() % 4) chunk.push_back(pad);
  const uint32_t header[2] = {uint32_t(chunk.size()), type};
  out.append(reinterpret_cast<const char*>(header), sizeof header);
  out += chunk;
}

bool finite(const double* v, int n) {
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(v[i])) return false;
  return true;
}

}  // namespace

void write_glb(const std::string& path, const GltfMotion& motion) {
  const int64_t J = int64_t(motion.parents.size());
  if (J < 1 || J > 255 || motion.names.size() != size_t(J) || motion.offsets.size() != size_t(J))
    fail(path, "glTF export: expected 1..255 joints with a name, a parent and an offset each, got " +
                   std::to_string(motion.names.size()) + " names, " + std::to_string(J) + " parents, " +
                   std::to_string(motion.offsets.size()) + " offsets");
  for (int64_t j = 0; j < J; ++j) {
    const int p = motion.parents[size_t(j)];
    if ((j == 0) != (p < 0) || p >= j)
      fail(path, "glTF export: joint " + std::to_string(j) + " (" + motion.names[size_t(j)] +
                     ") has parent " + std::to_string(p) +
                     "; expected the root first (-1), every other joint after its parent");
    if (!finite(motion.offsets[size_t(j)].data(), 3))
      fail(path, "glTF export: joint " + motion.names[size_t(j)] + "'s offset is not finite");
  }
  const int64_t T = int64_t(motion.root_positions.size());
  if (T < 1 || motion.rotations.size() != size_t(T * J))
    fail(path, "glTF export: expected T >= 1 root positions and T x " + std::to_string(J) +
                   " rotations, got " + std::to_string(T) + " and " +
                   std::to_string(motion.rotations.size()));
  for (int64_t t = 0; t < T; ++t) {
    bool ok = finite(motion.root_positions[size_t(t)].data(), 3);
    for (int64_t j = 0; j < J && ok; ++j) ok = finite(motion.rotations[size_t(t * J + j)].data(), 4);
    if (!ok) fail(path, "glTF export: frame " + std::to_string(t) + " holds a non-finite value");
  }
  const double fps = motion.fps;
  if (!(fps > 0 && fps <= 1000)) fail(path, "glTF export: fps must be in (0, 1000]");

  // Rest positions: the offsets accumulated down the tree (rest rotations are the identity).
  std::vector<Vec3> rest(static_cast<size_t>(J));
  for (int64_t j = 0; j < J; ++j) {
    const Vec3& o = motion.offsets[size_t(j)];
    rest[size_t(j)] = j == 0 ? o : add_scaled(rest[size_t(motion.parents[size_t(j)])], o, 1.0);
  }
  auto rest_at = [&](int64_t j) { return rest[size_t(j)]; };

  Mesh mesh;
  std::vector<std::vector<int>> children(static_cast<size_t>(J));
  for (int64_t j = 1; j < J; ++j) {
    const int p = motion.parents[size_t(j)];
    children[size_t(p)].push_back(int(j));
    const Vec3 a = rest_at(p), b = rest_at(j), d = sub(b, a);
    const double length = norm(d);
    if (length < kShortestBone) continue;
    mesh.add_box(add_scaled(a, d, 0.5), normalized(d), 0.5 * length, kBoneHalfWidth, p);
  }
  // The head as a box beyond the head joint, along the neck-to-head direction.
  const auto named_head = std::find(motion.names.begin(), motion.names.end(), "head");
  const int head = named_head == motion.names.end() ? -1 : int(named_head - motion.names.begin());
  if (head > 0 && children[size_t(head)].empty()) {
    const Vec3 d = sub(rest_at(head), rest_at(motion.parents[size_t(head)]));
    if (norm(d) >= kShortestBone)
      mesh.add_box(add_scaled(rest_at(head), normalized(d), kHeadHalfSize), normalized(d), kHeadHalfSize,
                   kHeadHalfSize * 0.8, head);
  }

  Builder b;
  json attributes = {{"POSITION", b.accessor(mesh.positions, kFloat, "VEC3", 3, kArrayBuffer, true)},
                     {"NORMAL", b.accessor(mesh.normals, kFloat, "VEC3", 3, kArrayBuffer, false)},
                     {"JOINTS_0", b.accessor(mesh.joints, kUnsignedByte, "VEC4", 4, kArrayBuffer, false)},
                     {"WEIGHTS_0", b.accessor(mesh.weights, kFloat, "VEC4", 4, kArrayBuffer, false)}};
  const int indices = b.accessor(mesh.indices, kUnsignedShort, "SCALAR", 1, kElementArrayBuffer, false);

  // Rest rotations are the identity, so each bind matrix is a translation (column-major).
  std::vector<float> inverse_binds;
  for (int64_t j = 0; j < J; ++j) {
    const Vec3 p = rest_at(j);
    const float m[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, float(-p[0]), float(-p[1]), float(-p[2]), 1};
    inverse_binds.insert(inverse_binds.end(), m, m + 16);
  }
  const int binds = b.accessor(inverse_binds, kFloat, "MAT4", 16, 0, false);

  std::vector<float> times(static_cast<size_t>(T));
  for (int64_t t = 0; t < T; ++t) times[size_t(t)] = float(double(t) / fps);
  const int input = b.accessor(times, kFloat, "SCALAR", 1, 0, true);

  // glTF quaternions are (x, y, z, w); consecutive keys on the same hemisphere, so that linear
  // interpolation between them takes the short way.
  json samplers = json::array(), channels = json::array();
  for (int64_t j = 0; j < J; ++j) {
    std::vector<float> keys;
    keys.reserve(size_t(T) * 4);
    double previous[4] = {0, 0, 0, 1};
    for (int64_t t = 0; t < T; ++t) {
      const std::array<double, 4>& q = motion.rotations[size_t(t * J + j)];
      double xyzw[4] = {q[0], q[1], q[2], q[3]};
      double dot = 0;
      for (int k = 0; k < 4; ++k) dot += xyzw[k] * previous[k];
      if (t > 0 && dot < 0)
        for (double& v : xyzw) v = -v;
      for (int k = 0; k < 4; ++k) keys.push_back(float(previous[k] = xyzw[k]));
    }
    samplers.push_back({{"input", input},
                        {"output", b.accessor(keys, kFloat, "VEC4", 4, 0, false)},
                        {"interpolation", "LINEAR"}});
    channels.push_back({{"sampler", samplers.size() - 1}, {"target", {{"node", j}, {"path", "rotation"}}}});
  }
  std::vector<float> root_keys;
  for (const Vec3& p : motion.root_positions) root_keys.insert(root_keys.end(), p.begin(), p.end());
  samplers.push_back({{"input", input},
                      {"output", b.accessor(root_keys, kFloat, "VEC3", 3, 0, false)},
                      {"interpolation", "LINEAR"}});
  channels.push_back({{"sampler", samplers.size() - 1}, {"target", {{"node", 0}, {"path", "translation"}}}});

  json nodes = json::array();
  for (int64_t j = 0; j < J; ++j) {
    const Vec3& o = motion.offsets[size_t(j)];
    json node = {{"name", motion.names[size_t(j)]}, {"translation", {o[0], o[1], o[2]}}};
    if (!children[size_t(j)].empty()) node["children"] = children[size_t(j)];
    nodes.push_back(node);
  }
  nodes.push_back({{"name", "body"}, {"mesh", 0}, {"skin", 0}});
  std::vector<int> skin_joints(static_cast<size_t>(J));
  for (int64_t j = 0; j < J; ++j) skin_joints[size_t(j)] = int(j);

  json document = {
      {"asset", {{"version", "2.0"}, {"generator", "sage"}}},
      {"scene", 0},
      {"scenes", {{{"name", "sage"}, {"nodes", {0, int(J)}}}}},
      {"nodes", nodes},
      {"skins",
       {{{"name", "skeleton"}, {"joints", skin_joints}, {"skeleton", 0}, {"inverseBindMatrices", binds}}}},
      {"materials",
       {{{"name", "body"},
         {"pbrMetallicRoughness",
          {{"baseColorFactor", {0.88, 0.45, 0.15, 1.0}},
           {"metallicFactor", 0.0},
           {"roughnessFactor", 0.8}}}}}},
      {"meshes",
       {{{"name", "body"},
         {"primitives", {{{"attributes", attributes}, {"indices", indices}, {"material", 0}}}}}}},
      {"animations", {{{"name", "motion"}, {"samplers", samplers}, {"channels", channels}}}},
      {"accessors", b.accessors},
      {"bufferViews", b.buffer_views},
      {"buffers", {{{"byteLength", 0}}}},
  };
  while (b.bin.size() % 4) b.bin.push_back(0);
  document["buffers"][0]["byteLength"] = b.bin.size();

  std::string body;
  append_chunk(body, 0x4E4F534A, document.dump(), ' ');                           // "JSON"
  append_chunk(body, 0x004E4942, std::string(b.bin.begin(), b.bin.end()), '\0');  // "BIN"
  const uint32_t header[3] = {0x46546C67, 2, uint32_t(12 + body.size())};         // "glTF", version 2
  std::string file(reinterpret_cast<const char*>(header), sizeof header);
  write_file_atomic(path, file + body);
}

}  // namespace sage::format
