#pragma once
// The body the tracker places motion on (SMPL's 22-joint tree with rest offsets, engine/ik.h),
// from where users keep one: a model file's meta, a skeleton npz, or an SMPL body model npz.
#include <optional>
#include <string>

#include "engine/ik.h"

namespace sage::engine {

// The body a model file's meta carries ("skeleton_offsets", 22x3, which `sage train all`
// stores): unset when the meta has none; fails naming `where` when it is malformed.
std::optional<IkBody> body_from_model_meta(const std::string& meta_json, const std::string& where);

// An npz with skeleton_parents (22) and skeleton_offsets (22,3) (a prepared sequence or an
// exported motion), or an SMPL/SMPL-H body model (v_template, J_regressor, kintree_table): its
// first 22 joints at zero shape. Fails naming the file and the entry.
IkBody read_body(const std::string& path);

}  // namespace sage::engine
