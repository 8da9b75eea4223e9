#include "io/gltf.h"

#include "format/gltf.h"
#include "geometry/rotation.h"
#include "sage/error.h"

namespace sage::io {

void write_glb(const std::string& path, const geo::Skeleton& skeleton, const at::Tensor& local_rotations,
               const at::Tensor& root_positions, double fps) {
  const int64_t J = skeleton.num_joints();
  skeleton.validate(path);
  if (!local_rotations.defined() || local_rotations.dim() != 4 || local_rotations.size(1) != J ||
      local_rotations.size(0) < 1)
    fail(path, "glTF export: expected local rotations (T>=1," + std::to_string(J) + ",3,3)");
  const int64_t T = local_rotations.size(0);
  if (!root_positions.defined() || root_positions.sizes() != at::IntArrayRef({T, 3}))
    fail(path, "glTF export: expected root positions (" + std::to_string(T) + ",3)");

  format::GltfMotion motion;
  motion.names = skeleton.names;
  motion.parents.assign(skeleton.parents.begin(), skeleton.parents.end());
  const at::Tensor offsets = skeleton.offsets.to(at::kCPU, at::kDouble).contiguous();
  for (int64_t j = 0; j < J; ++j) {
    const double* o = offsets.data_ptr<double>() + 3 * j;
    motion.offsets.push_back({o[0], o[1], o[2]});
  }
  const at::Tensor q = geo::matrix_to_quaternion(local_rotations.to(at::kCPU, at::kDouble)).contiguous();
  const double* wxyz = q.data_ptr<double>();
  motion.rotations.resize(size_t(T * J));
  for (int64_t i = 0; i < T * J; ++i, wxyz += 4)
    motion.rotations[size_t(i)] = {wxyz[1], wxyz[2], wxyz[3], wxyz[0]};
  const at::Tensor root = root_positions.to(at::kCPU, at::kDouble).contiguous();
  for (int64_t t = 0; t < T; ++t) {
    const double* p = root.data_ptr<double>() + 3 * t;
    motion.root_positions.push_back({p[0], p[1], p[2]});
  }
  motion.fps = fps;
  format::write_glb(path, motion);
}

}  // namespace sage::io
