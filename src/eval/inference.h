#pragma once
// Whole-sequence inference of a model file, and the one path from an input to the body that
// `sage infer`, `sage eval` and Python's Model.infer share: read -> infer -> lock -> place ->
// write. CPU inference runs on the engine (engine::infer_sequence), built straight from the
// model file; the LibTorch modules (the reference) are built only for the backend "libtorch"
// and for CUDA devices.
#include <ATen/ATen.h>
#include <c10/core/Device.h>

#include <optional>
#include <string>

#include "engine/model.h"
#include "engine/weights.h"
#include "eval/export.h"
#include "geometry/skeleton.h"
#include "model/sage_model.h"

namespace sage::eval {

class InferenceModel {
 public:
  // The model file `path`, with `steps` DDIM steps instead of its own when > 0, for inference on
  // `device`. Fails naming the file when it is damaged (ErrorKind::File).
  InferenceModel(const std::string& path, const c10::Device& device, int64_t steps = 0);

  const std::string& path() const { return path_; }
  const engine::ModelConfig& config() const { return config_; }
  const std::string& config_json() const { return file_.config_json; }
  // The body the model file carries (skeleton_from_model_meta); unset when it has none.
  const std::optional<geo::Skeleton>& skeleton() const { return skeleton_; }

  // One motion: sparse (T,54) feature-major, T > 0 -> (T,132) 6D, CPU float32, by the online
  // protocol (model::SageModelImpl::infer_sequence), on the engine with options.backend unless
  // that is "libtorch" or the device is CUDA. Noise is drawn from options.generator as the
  // LibTorch modules draw it, so a seed gives the same motion on every backend.
  at::Tensor infer_sequence(const at::Tensor& sparse, const model::InferenceOptions& options);
  // Whether inference with `options` runs the refiner, and the model's output smoothing.
  bool refines(const model::InferenceOptions& options) const { return options.refines(config_); }
  bool smooths(const model::InferenceOptions& options) const;

 private:
  std::string path_;
  c10::Device device_;
  engine::ModelWeights file_;
  engine::ModelConfig config_;  // the file's, with the steps asked for
  std::optional<geo::Skeleton> skeleton_;
  std::optional<engine::Model> engine_;  // built for the backend asked for last
  model::SageModel reference_{nullptr};  // built when first asked for
};

// What `sage infer` (and Model.infer) does with an input besides inferring it.
struct MotionRequest {
  std::string frame;                       // a recording's world convention ("" = the file's, else amass)
  std::string skeleton, body;              // prediction_skeleton's paths ("" = none)
  bool ik = true;                          // the tracked-point lock, where there is a skeleton
  bool foot_lock = true;                   // the foot lock, where there is a skeleton
  std::string output;                      // written by write_prediction when not empty
  std::string output_option = "--output";  // names `output` in errors
  model::InferenceOptions options;
};

struct MotionPrediction {
  SparseInput input;
  // (T,132) 6D: float32 as the model gives it, float64 after a lock.
  at::Tensor rotation_6d;
  std::optional<geo::Skeleton> skeleton;  // the body it was placed on, unset when none
  std::optional<PlacedMotion> placed;     // on `skeleton`, when there is one
  bool locked = false;                    // hands and head on the tracked poses
  bool feet_locked = false;               // planted feet held, no sole under the floor
};

// An input file (read_sparse_input) to the motion: the output checked first (format, not one of
// the inputs), each segment inferred on its own so that after a long gap the motion history
// restarts as in streaming (its noise draws too), then the locks request asks for, the placement
// on the skeleton and the output file.
MotionPrediction predict_motion(InferenceModel& model, const std::string& input_path,
                                const MotionRequest& request);
// The same from an input in memory (one segment, or the segments it names); `where` names it in
// errors.
MotionPrediction predict_motion(InferenceModel& model, SparseInput input, const std::string& where,
                                const MotionRequest& request);

}  // namespace sage::eval
