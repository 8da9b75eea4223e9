#pragma once
// A model's weights as the engine takes them: float32 arrays by their state-dict names
// ("diffusion_upper.denoiser_upper.blocks.0.attn.qkv.weight", ...), from a model file or
// exported by the LibTorch modules (model/engine_bridge.h).
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "engine/config.h"

namespace sage::engine {

struct Array {
  std::vector<int64_t> shape;
  std::vector<float> values;  // C order
};

class Weights {
 public:
  // `where` names the source in errors (a path, or "model").
  explicit Weights(std::string where = "model") : where_(std::move(where)) {}
  // Weights that hand out zeros of the asked shape for every name they lack, and keep them:
  // after the networks are built from it, arrays() lists what they need (expected_weights).
  static Weights stand_in();
  void add(const std::string& name, Array array);
  bool contains(const std::string& name) const { return arrays_.count(name) > 0; }
  // The array `name`, checked to have `shape`; fails naming the source, the name and both shapes.
  const Array& get(const std::string& name, const std::vector<int64_t>& shape) const;
  const float* values(const std::string& name, const std::vector<int64_t>& shape) const {
    return get(name, shape).values.data();
  }
  const std::string& where() const { return where_; }
  const std::map<std::string, Array>& arrays() const { return arrays_; }

 private:
  std::string where_;
  bool stand_in_ = false;
  mutable std::map<std::string, Array> arrays_;  // a stand-in adds what it is asked for
};

// The float arrays of a model file (integer buffers, which inference does not use, left out),
// with its configuration document.
struct ModelWeights {
  std::string config_json, meta_json;
  Weights weights;
  // The configuration, parsed and validated; a bad one is a damaged file (ErrorKind::File).
  ModelConfig config() const;
};
ModelWeights read_model_weights(const std::string& path);

}  // namespace sage::engine
