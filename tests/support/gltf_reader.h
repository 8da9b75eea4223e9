#pragma once
// A GLB reader for tests, independent of the writer (io/gltf.h): its own parsing of the binary
// container and accessors, and forward kinematics with glTF's own quaternions (x, y, z, w).
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstring>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace sage::test {

using json = nlohmann::json;
using Quat = std::array<double, 4>;  // x, y, z, w
using Vec3 = std::array<double, 3>;

struct Glb {
  json document;
  std::string bin;
};

inline uint32_t u32(const std::string& s, size_t at) {
  uint32_t v;
  std::memcpy(&v, s.data() + at, 4);
  return v;
}

inline Glb parse_glb(const std::string& bytes) {
  Glb glb;
  EXPECT_EQ(u32(bytes, 0), 0x46546C67u);  // "glTF"
  EXPECT_EQ(u32(bytes, 4), 2u);
  EXPECT_EQ(u32(bytes, 8), bytes.size());
  const uint32_t json_length = u32(bytes, 12);
  EXPECT_EQ(u32(bytes, 16), 0x4E4F534Au);  // "JSON"
  EXPECT_EQ(json_length % 4, 0u);
  glb.document = json::parse(bytes.substr(20, json_length));
  const size_t bin_at = 20 + json_length;
  const uint32_t bin_length = u32(bytes, bin_at);
  EXPECT_EQ(u32(bytes, bin_at + 4), 0x004E4942u);  // "BIN"
  EXPECT_EQ(bin_at + 8 + bin_length, bytes.size());
  glb.bin = bytes.substr(bin_at + 8, bin_length);
  return glb;
}

// An accessor's values as doubles (float and unsigned byte/short components).
inline std::vector<double> read_accessor(const Glb& glb, int index) {
  const json& a = glb.document["accessors"][index];
  const json& view = glb.document["bufferViews"][a["bufferView"].get<int>()];
  const std::map<std::string, int> widths = {{"SCALAR", 1}, {"VEC3", 3}, {"VEC4", 4}, {"MAT4", 16}};
  const size_t n = a["count"].get<size_t>() * size_t(widths.at(a["type"]));
  const size_t offset = view["byteOffset"].get<size_t>();
  EXPECT_EQ(offset % 4, 0u);
  std::vector<double> out(n);
  const int component = a["componentType"];
  const size_t size = component == 5126 ? 4 : component == 5123 ? 2 : 1;
  EXPECT_EQ(view["byteLength"].get<size_t>(), n * size);
  for (size_t i = 0; i < n; ++i) {
    const char* p = glb.bin.data() + offset + i * size;
    if (component == 5126) {
      float f;
      std::memcpy(&f, p, 4);
      out[i] = f;
    } else if (component == 5123) {
      uint16_t s;
      std::memcpy(&s, p, 2);
      out[i] = s;
    } else {
      out[i] = uint8_t(*p);
    }
  }
  return out;
}

inline Quat multiply(const Quat& a, const Quat& b) {
  return {a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1],
          a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0],
          a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3],
          a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2]};
}

inline Vec3 rotate(const Quat& q, const Vec3& v) {
  const Quat p = multiply(multiply(q, {v[0], v[1], v[2], 0}), {-q[0], -q[1], -q[2], q[3]});
  return {p[0], p[1], p[2]};
}

// World positions of the joint nodes (0..J-1) at every animation key: (T, J) of xyz, from the
// nodes' hierarchy and rest translations and the animation's rotation and translation tracks.
struct GlbMotion {
  std::vector<std::string> names;
  std::vector<int> parents;
  std::vector<double> times;
  std::vector<std::vector<Vec3>> positions;
};

inline GlbMotion glb_motion(const Glb& glb, int joints) {
  const json& doc = glb.document;
  GlbMotion m;
  m.parents.assign(size_t(joints), -1);
  for (int j = 0; j < joints; ++j) {
    m.names.push_back(doc["nodes"][j]["name"]);
    for (int c : doc["nodes"][j].value("children", std::vector<int>{})) m.parents[size_t(c)] = j;
  }
  const json& animation = doc["animations"][0];
  std::vector<std::vector<double>> rotations(static_cast<size_t>(joints)),
      translations(static_cast<size_t>(joints));
  for (const json& channel : animation["channels"]) {
    const json& sampler = animation["samplers"][channel["sampler"].get<int>()];
    EXPECT_EQ(sampler["interpolation"], "LINEAR");
    m.times = read_accessor(glb, sampler["input"]);
    const int node = channel["target"]["node"];
    auto values = read_accessor(glb, sampler["output"]);
    (channel["target"]["path"] == "rotation" ? rotations : translations)[size_t(node)] = values;
  }
  const size_t T = m.times.size();
  for (size_t t = 0; t < T; ++t) {
    std::vector<Quat> global(static_cast<size_t>(joints));
    std::vector<Vec3> position(static_cast<size_t>(joints));
    for (int j = 0; j < joints; ++j) {
      const auto& keys = rotations[size_t(j)];
      EXPECT_EQ(keys.size(), T * 4) << "rotation track of node " << j;
      if (keys.size() != T * 4) return m;
      const Quat q{keys[4 * t], keys[4 * t + 1], keys[4 * t + 2], keys[4 * t + 3]};
      EXPECT_NEAR(std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]), 1.0, 1e-6);
      const json& node = doc["nodes"][j];
      Vec3 offset{node["translation"][0], node["translation"][1], node["translation"][2]};
      if (translations[size_t(j)].size() == T * 3)
        offset = {translations[size_t(j)][3 * t], translations[size_t(j)][3 * t + 1],
                  translations[size_t(j)][3 * t + 2]};
      const int p = m.parents[size_t(j)];
      if (p < 0) {
        global[size_t(j)] = q;
        position[size_t(j)] = offset;
      } else {
        global[size_t(j)] = multiply(global[size_t(p)], q);
        const Vec3 r = rotate(global[size_t(p)], offset);
        position[size_t(j)] = {position[size_t(p)][0] + r[0], position[size_t(p)][1] + r[1],
                               position[size_t(p)][2] + r[2]};
      }
    }
    m.positions.push_back(position);
  }
  return m;
}

}  // namespace sage::test
