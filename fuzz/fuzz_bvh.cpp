// BVH text (hierarchy and motion), and forward kinematics of what it parsed.
#include "fuzz_target.h"
#include "io/bvh.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return sage::fuzz::refuse_only_with_sage_errors([&] {
    sage::io::BvhMotion motion = sage::io::parse_bvh(sage::fuzz::bytes_of(data, size), "fuzz.bvh");
    if (motion.num_frames() > 0 && motion.num_frames() < 64) motion.joint_positions();
  });
}
