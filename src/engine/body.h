#pragma once
// The body the tracker places motion on (SMPL's 22-joint tree with rest offsets),
// from where users keep one: a model file's meta, a skeleton npz, or an SMPL body model npz.
#include <array>
#include <optional>
#include <string>

#include "engine/geometry.h"
#include "engine/smpl.h"

namespace sage::engine {

// The SMPL body: parents (SMPL's) and rest offsets of each joint from its parent.
struct Body {
  std::array<int, 22> parents = smpl::kParents;
  std::array<Vec3, 22> offsets{};  // offsets[0]: rest position of the root
};

// The body a model file's meta carries ("skeleton_offsets", 22x3, which `sage train all`
// stores): unset when the meta has none; fails naming `where` when it is malformed.
std::optional<Body> body_from_model_meta(const std::string& meta_json, const std::string& where);

// An npz with skeleton_parents (22) and skeleton_offsets (22,3) (a prepared sequence or an
// exported motion), or an SMPL/SMPL-H body model (v_template, J_regressor, kintree_table): its
// first 22 joints at zero shape. Fails naming the file and the entry.
Body read_body(const std::string& path);

// SMPL's rest pose: the frames the released networks' rotations are relative to (standing
// upright on flat feet, arms out to the side; SMPL's axes: x left, y up, z forward).
//
// `body` in it, with its own bone lengths. A body whose T-pose frames (engine/t_pose.h) all lie
// within kSmplRestDegrees of the identity is in it already (an SMPL body model, a prepared AMASS
// sequence) and stays as it is. Any other (Bandai-Namco's lying rest, say) becomes its T-pose,
// zero-length bones folded, with each foot pitched down by kRestFootPitchDegrees as a planted
// foot is; the root's rest position stays.
constexpr double kSmplRestDegrees = 25.0;
// The median pitch of the ankle-to-toe bone below the floor's plane while the foot is planted
// (toes slower than 0.2 m/s) in the Bandai-Namco training data: 39.6 degrees.
constexpr double kRestFootPitchDegrees = 40.0;
Body in_smpl_rest(const Body& body);

// The body an imported model of the released networks carries unless it is given one: the mean
// training skeleton of models/sage-small.sage in SMPL's rest, with two changes for the released
// networks. The pelvis (which their root rotation turns about) is raised to 9 cm above the
// hips as SMPL's is; Bandai-Namco's root lies 2 cm above them. Its rest position is SMPL's
// pelvis relative to AMASS's translation, (0, -0.21, 0.03) m, as the waist markers of
// ../shared/reference/amass_sample.npz place it (their centroid lies 21 cm along -y and 7 cm
// above the translation; the joint, below them). Bone lengths (cm): pelvis to hips 11.1, thighs
// 39.1, shins 41.0, feet 11.7, spine 8.9 + 4.5 + 4.5, neck 16.4, head 6.5, collars 13.9,
// shoulders 5.4, upper arms 24.3, forearms 22.3.
Body default_smpl_rest_body();

}  // namespace sage::engine
