#pragma once
// The CLI suites' fixture: a tiny random model file and a folder of synthetic prepared
// sequences with their manifest (data/{A,B}/seq*.npz).
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <fstream>
#include <string>

#include <nlohmann/json.hpp>

#include "data/sequence.h"
#include "engine/config.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "geometry/skeleton.h"
#include "io/model_file.h"
#include "io/recording.h"
#include "model/model_loading.h"
#include "test_util.h"

namespace sage::test {

inline constexpr const char* kTinyModel = R"({
  "name": "tiny-eval",
  "model": {
    "vqvae": {"width": 32, "heads": 4, "encoder_layers": 1, "decoder_layers": 1,
              "latent_dim": 48, "codebooks": 4, "codebook_size": 16, "max_length": 64},
    "diffusion": {"width": 32, "heads": 4, "upper_layers": 1, "lower_layers": 1,
                  "timestep_frequencies": 32},
    "decoder": {"width": 32, "heads": 4, "layers": 1, "condition_dim": 24, "max_length": 64},
    "refiner": {"hidden": 16, "layers": 1}
  }})";

inline std::string sage_binary() { return SAGE_BINARY; }

inline at::Tensor rest_joints() {
  auto j = at::zeros({22, 3}, at::kDouble);
  // a rough T-pose, y-up, as SMPL's rest frame
  const double y[22] = {0.93, 0.84, 0.84, 1.04, 0.46, 0.46, 1.17, 0.06, 0.06, 1.22, 0.0,
                        0.0,  1.44, 1.35, 1.35, 1.53, 1.38, 1.38, 1.37, 1.37, 1.37, 1.37};
  const double x[22] = {0,     0.06, -0.06, 0,     0.1, -0.1, 0,     0.09, -0.09, 0,    0.11,
                        -0.11, 0,    0.08,  -0.08, 0,   0.18, -0.18, 0.44, -0.44, 0.69, -0.69};
  for (int i = 0; i < 22; ++i) j[i][0] = x[i], j[i][1] = y[i];
  return j;
}

inline sage::data::PreparedSequence make_sequence(int64_t T, int64_t seed) {
  auto skeleton = sage::geo::smpl::skeleton_from_rest_joints(rest_joints());
  auto t = at::arange(T + 1, at::kDouble).view({T + 1, 1, 1}) / 60.0;
  auto phase = at::arange(66, at::kDouble).view({1, 22, 3}) * 0.37 + double(seed);
  auto aa = 0.3 * at::sin(2.0 * t + phase);
  auto R = sage::geo::axis_angle_to_matrix(aa);
  auto trans = at::cat({0.4 * t.view({T + 1, 1}), at::zeros({T + 1, 2}, at::kDouble)}, 1);
  return sage::data::build_sequence(R, trans, skeleton, 60.0, true);
}

class EvalCli : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::manual_seed(3);
    auto config = sage::engine::parse_model_config(kTinyModel, "tiny");
    sage::model::SageModel model(config);
    model_path = dir.file("tiny.sage");
    sage::io::save_model_file(model_path, sage::model::model_file_of(*model));
    data_dir = dir.file("data");
    nlohmann::json list = nlohmann::json::array();
    for (int i = 0; i < 3; ++i) {
      std::string rel = std::string(i < 2 ? "A" : "B") + "/seq" + std::to_string(i) + ".npz";
      sage::data::write_sequence(data_dir + "/" + rel, make_sequence(24 + 6 * i, i));
      list.push_back({{"path", rel}, {"split", i == 1 ? "train" : "test"}});
    }
    std::ofstream(data_dir + "/manifest.json") << nlohmann::json{{"sequences", list}}.dump();
  }
  // The observed joints of a prepared sequence as an AMASS-frame CSV recording; its frames.
  static int64_t write_observed_recording(const std::string& sequence_path, const std::string& csv) {
    auto seq = sage::data::read_sequence(sequence_path);
    const int64_t T = seq.num_frames();
    auto R = sage::geo::sixd_to_matrix(seq.rotation_local.to(at::kDouble).view({T, 22, 6}));
    auto fk = sage::geo::forward_kinematics(seq.skeleton, R, seq.trans.to(at::kDouble));
    auto observed = at::tensor({15, 20, 21}, at::kLong);
    sage::io::write_recording_csv(csv, fk.global_rotations.index_select(1, observed),
                                  fk.positions.index_select(1, observed), 60);
    return T;
  }
  TempDir dir;
  std::string model_path, data_dir;
};

}  // namespace sage::test
