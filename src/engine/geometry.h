#pragma once
// Small rigid-body math on doubles for the engine's per-frame geometry (the tracker, the
// tracked-point lock): 3-vectors, 3x3 rotation matrices (row-major, acting on column vectors),
// quaternions (w, x, y, z) and the networks' 6D rotations. No allocation.
#include <array>

namespace sage::engine {

using Vec3 = std::array<double, 3>;
using Mat3 = std::array<double, 9>;  // row-major
using Quat = std::array<double, 4>;  // w, x, y, z

constexpr double kPi = 3.14159265358979323846;
constexpr double kTiny = 1e-12;
constexpr Mat3 kIdentity{1, 0, 0, 0, 1, 0, 0, 0, 1};

Vec3 add(const Vec3& a, const Vec3& b);
Vec3 sub(const Vec3& a, const Vec3& b);
Vec3 scale(const Vec3& a, double s);
double dot(const Vec3& a, const Vec3& b);
double norm(const Vec3& a);
Vec3 cross(const Vec3& a, const Vec3& b);
Mat3 mul(const Mat3& a, const Mat3& b);
Mat3 transpose_mul(const Mat3& a, const Mat3& b);  // a^T b
Mat3 transpose(const Mat3& m);
Vec3 rotate(const Mat3& m, const Vec3& v);
// Rodrigues: rotation by `angle` about the unit `axis`.
Mat3 axis_angle(const Vec3& axis, double angle);
// A unit vector perpendicular to unit `u`.
Vec3 any_perpendicular(const Vec3& u);
// The smallest rotation taking the direction of `from` to that of `to` (identity when either
// is zero).
Mat3 rotation_between(const Vec3& from, const Vec3& to);
// The rotation R scaled to `share` of its angle (about the same axis).
Mat3 partial_rotation(const Mat3& R, double share);
// The angle of the twist part of R about the unit `axis` (R = twist * swing), in (-pi, pi].
double twist_angle(const Mat3& R, const Vec3& axis);

// The rotation of a quaternion (normalised first; the zero quaternion is the caller's error).
Mat3 quaternion_to_matrix(const Quat& q);
// Shepperd's method, well conditioned everywhere; w >= 0.
Quat matrix_to_quaternion(const Mat3& R);
// Spherical interpolation along the shortest path, u in [0, 1].
Quat slerp(const Quat& a, const Quat& b, double u);
// `n` poses a fraction u in [0, 1] of the way from (qa, pa) to (qb, pb): rotations by slerp,
// positions linearly. The one resampling rule between two timestamps, of recordings
// (io/recording.h) and of the tracker (sage/tracker.h) alike.
void interpolate_poses(const Quat* qa, const Vec3* pa, const Quat* qb, const Vec3* pb, int n, double u,
                       Quat* q, Vec3* p);
// A timestamp this close before a tick of the 60 fps grid lands on it (seconds): timestamps
// written with fewer digits than a double holds (6 decimals: within 5e-7 s) keep their tick, in
// recordings and in the tracker alike.
constexpr double kTickToleranceSeconds = 1e-6;
// The networks' 6D rotation (the first two columns, column by column) to its matrix by
// Gram-Schmidt, and back.
Mat3 sixd_to_matrix(const double* d6);
void matrix_to_6d(const Mat3& R, double* d6);

}  // namespace sage::engine
