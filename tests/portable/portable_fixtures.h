#pragma once
// What the portable tests share: the shipped model they run, and the body of its training data
// as the engine holds it.
#include <string>

#include "engine/ik.h"
#include "lying_body.h"

namespace sage::test {

inline const std::string kShippedModel = std::string(SAGE_SOURCE_DIR) + "/models/sage-small.sage";

// models/sage-small.sage's body, every bone along its joint's local x (see lying_body.h).
inline engine::Body lying_ik_body() {
  engine::Body body;
  for (size_t j = 0; j < 22; ++j) body.offsets[j] = kLyingBodyOffsets[j];
  return body;
}

// Rest positions (offsets summed along the chain).
inline std::array<engine::Vec3, 22> rest_positions(const engine::Body& body) {
  std::array<engine::Vec3, 22> p;
  for (size_t j = 0; j < 22; ++j)
    p[j] = body.parents[j] < 0 ? body.offsets[j] : engine::add(p[size_t(body.parents[j])], body.offsets[j]);
  return p;
}

}  // namespace sage::test
