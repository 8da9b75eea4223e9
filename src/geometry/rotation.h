#pragma once
// Rotation representations, batched over any leading dimensions, differentiable, CPU and CUDA.
// Conventions (SAGE.md section 1):
//   axis-angle (...,3); rotation matrix (...,3,3) acting on column vectors;
//   quaternion (...,4) as (w, x, y, z), unit norm;
//   6D (...,6) = [column 0 | column 1] of the matrix; back by Gram-Schmidt.
#include <ATen/ATen.h>

#include <string>

namespace sage::geo {

at::Tensor axis_angle_to_matrix(const at::Tensor& aa);
at::Tensor matrix_to_axis_angle(const at::Tensor& R);  // angle in [0, pi], stable near 0 and pi
at::Tensor quaternion_to_matrix(const at::Tensor& q);  // normalises q first
at::Tensor matrix_to_quaternion(const at::Tensor& R);  // w >= 0
at::Tensor axis_angle_to_quaternion(const at::Tensor& aa);
at::Tensor quaternion_to_axis_angle(const at::Tensor& q);
at::Tensor matrix_to_6d(const at::Tensor& R);
at::Tensor sixd_to_matrix(const at::Tensor& d6);
at::Tensor axis_angle_to_6d(const at::Tensor& aa);
at::Tensor sixd_to_axis_angle(const at::Tensor& d6);

// Euler angles in degrees for a BVH channel order such as "ZXY": the rotation is
// R = R_Z(a0) * R_X(a1) * R_Y(a2) (channels applied in the order listed, as BVH defines).
// `angles_deg` is (...,3) in the listed order. euler_to_matrix also takes orders of one, two or
// repeated axes (BVH joints with fewer channels: "Y" with (...,1)); axes may be lower case.
at::Tensor euler_to_matrix(const at::Tensor& angles_deg, const std::string& order);
// The inverse for the six orders of three distinct axes: middle angle in [-90, 90], the others in
// (-180, 180]; at gimbal lock (middle angle +-90) the last angle is set to 0.
at::Tensor matrix_to_euler(const at::Tensor& R, const std::string& order);

// Rotation change between consecutive frames: R_{t-1}^T R_t, for R (T,...,3,3); the first frame
// gets the identity.
at::Tensor rotation_change(const at::Tensor& R);

// Spherical interpolation of unit quaternions (shortest path), u in [0,1] broadcast.
at::Tensor quaternion_slerp(const at::Tensor& q0, const at::Tensor& q1, const at::Tensor& u);

// Normalises the last dimension (eps-safe, differentiable).
at::Tensor normalize(const at::Tensor& v, double eps = 1e-12);

}  // namespace sage::geo
