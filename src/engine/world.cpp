#include "engine/world.h"

namespace sage::engine {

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
