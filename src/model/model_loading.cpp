#include "model/model_loading.h"

#include "model/state_dict.h"
#include "sage/error.h"

namespace sage::model {

SageModel sage_model_from_file(const io::ModelFile& file, const c10::Device& device,
                               const std::string& where) {
  SageModel model(nullptr);
  try {
    model = SageModel(engine::parse_model_config(file.config_json, where + "[config]"));
    load_state_dict(*model, file.tensors, where);
  } catch (const sage::Error& e) {
    // A configuration or tensor that does not fit is a damaged model file.
    throw sage::Error(e.what(), e.kind() == ErrorKind::BadInput ? ErrorKind::File : e.kind());
  }
  model->to(device);
  model->eval();
  return model;
}

SageModel load_sage_model(const std::string& path, const c10::Device& device) {
  return sage_model_from_file(io::load_model_file(path), device, path);
}

io::ModelFile model_file_of(SageModelImpl& model, const std::string& meta_json) {
  io::ModelFile file;
  file.config_json = engine::model_config_document(model.config());
  file.meta_json = meta_json;
  for (const auto& [name, tensor] : named_state(model))
    file.tensors.emplace_back(name, tensor.detach().to(torch::kCPU).contiguous());
  return file;
}

}  // namespace sage::model
