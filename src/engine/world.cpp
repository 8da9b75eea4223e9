#include "engine/world.h"

#include <algorithm>
#include <cctype>

#include "sage/error.h"

namespace sage::engine {

World parse_world(const std::string& name, const std::string& where) {
  std::string n = name;
  std::transform(n.begin(), n.end(), n.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  if (n == "amass") return World::Amass;
  if (n == "openxr") return World::OpenXR;
  if (n == "unity") return World::Unity;
  fail(where, "unknown frame '" + name + "', expected amass, openxr or unity");
}

const char* world_name(World world) {
  switch (world) {
    case World::OpenXR: return "openxr";
    case World::Unity: return "unity";
    case World::Amass: break;
  }
  return "amass";
}

WorldChange world_change(World world) {
  const Mat3 y_up_to_z_up{1, 0, 0, 0, 0, -1, 0, 1, 0};  // +90 degrees about x
  const Mat3 mirror_x{-1, 0, 0, 0, 1, 0, 0, 0, 1};
  switch (world) {
    case World::OpenXR:  // SMPL's joint axes are (-x, y, -z) in OpenXR: a half turn about y
      return {y_up_to_z_up, {-1, 0, 0, 0, 1, 0, 0, 0, -1}};
    case World::Unity: return {mul(y_up_to_z_up, mirror_x), mirror_x};
    case World::Amass: break;
  }
  return {kIdentity, kIdentity};
}

}  // namespace sage::engine
