#include "engine/weights.h"

#include "format/model_archive.h"
#include "sage/error.h"

namespace sage::engine {

void Weights::add(const std::string& name, Array array) {
  int64_t count = 1;
  for (int64_t d : array.shape) count *= d;
  if (count != int64_t(array.values.size()))
    fail(where_ + "[" + name + "]", "shape " + format::npy_shape_text(array.shape) + " needs " +
                                        std::to_string(count) + " values, got " +
                                        std::to_string(array.values.size()));
  arrays_[name] = std::move(array);
}

Weights Weights::stand_in() {
  Weights weights("stand-in weights");
  weights.stand_in_ = true;
  return weights;
}

const Array& Weights::get(const std::string& name, const std::vector<int64_t>& shape) const {
  auto it = arrays_.find(name);
  if (it == arrays_.end() && stand_in_) {
    int64_t count = 1;
    for (int64_t d : shape) count *= d;
    it = arrays_.emplace(name, Array{shape, std::vector<float>(static_cast<size_t>(count), 0.0f)}).first;
  }
  if (it == arrays_.end())
    fail(where_ + "[" + name + "]", "missing weight (expected shape " + format::npy_shape_text(shape) + ")",
         ErrorKind::File);
  if (it->second.shape != shape)
    fail(where_ + "[" + name + "]",
         "expected shape " + format::npy_shape_text(shape) + ", got " +
             format::npy_shape_text(it->second.shape),
         ErrorKind::File);
  return it->second;
}

ModelConfig ModelWeights::config() const {
  try {
    return parse_model_config(config_json, weights.where() + "[config]");
  } catch (const Error& e) {
    throw Error(e.what(), ErrorKind::File);
  }
}

ModelWeights read_model_weights(const std::string& path) {
  format::ModelArchive archive = format::read_model_archive(path);
  ModelWeights out{std::move(archive.config_json), std::move(archive.meta_json), Weights(path)};
  for (auto& [name, array] : archive.arrays) {
    if (array.kind != 'f') continue;
    const std::string where = path + "[" + name + "]";
    try {
      out.weights.add(name, {array.shape, format::npy_float32(array, where)});
    } catch (const Error& e) {
      throw Error(e.what(), ErrorKind::File);
    }
    array.data.clear();
    array.data.shrink_to_fit();  // the archive's copy goes as each array is converted
  }
  return out;
}

}  // namespace sage::engine
