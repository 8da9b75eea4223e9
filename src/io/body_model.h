#pragma once
// SMPL / SMPL-H body-model npz (v_template, shapedirs, J_regressor, kintree_table, ...) and AMASS
// motion npz files.
#include <ATen/ATen.h>

#include <string>

#include "geometry/skeleton.h"

namespace sage::io {

struct BodyModel {
  at::Tensor rest_joints;    // (J,3) float64 = J_regressor @ (v_template + shapedirs @ betas)
  std::vector<int> parents;  // from kintree_table row 0 (root: -1), J entries
  int num_vertices = 0;
  int num_betas = 0;
  std::string where;
  // The first 22 joints as an SMPL body skeleton (SAGE uses the body joints only).
  geo::Skeleton body_skeleton() const;
};

// betas: (num_betas) or undefined (zero shape, SAGE's convention). J_regressor may be dense or
// stored as a scipy-sparse-free dense array in the npz; fails clearly otherwise.
BodyModel load_body_model(const std::string& path, const at::Tensor& betas = at::Tensor());

struct AmassMotion {
  at::Tensor poses;  // (T,156) or (T,165) etc. float64 axis-angle, root first
  at::Tensor trans;  // (T,3) float64
  at::Tensor betas;  // (B) float64
  std::string gender;
  double fps = 0;  // mocap_framerate or mocap_frame_rate
  std::string where;
};

AmassMotion load_amass(const std::string& path);

}  // namespace sage::io
