#pragma once
// Tensor helpers the LibTorch suites share.
#include <torch/torch.h>

#include <cmath>

namespace sage::test {

const auto kF64 = torch::TensorOptions().dtype(torch::kDouble);

// Largest absolute difference, or +inf when the shapes differ.
inline double max_abs_diff(const torch::Tensor& a, const torch::Tensor& b) {
  if (a.sizes() != b.sizes()) return INFINITY;
  return (a.to(torch::kDouble) - b.to(torch::kDouble)).abs().max().item<double>();
}

// The rotation by `angle` radians about z, (3, 3) float64.
inline at::Tensor rot_z(double angle) {
  const double c = std::cos(angle), s = std::sin(angle);
  return at::tensor({c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0}, at::kDouble).reshape({3, 3});
}

// The rotation by `degrees` about the axis 'X', 'Y' or 'Z', (3, 3) float64.
inline torch::Tensor elementary(char axis, double degrees) {
  const double a = degrees * M_PI / 180, c = std::cos(a), s = std::sin(a);
  if (axis == 'X') return torch::tensor({1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c}, kF64).view({3, 3});
  if (axis == 'Y') return torch::tensor({c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c}, kF64).view({3, 3});
  return rot_z(a);
}

}  // namespace sage::test
