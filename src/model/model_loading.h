#pragma once
// Between the project's model file (io/model_file.h) and a SageModel.
#include <string>

#include "io/model_file.h"
#include "model/sage_model.h"

namespace sage::model {

// Builds the model of the file's configuration, loads its tensors strictly, moves it to
// `device` and puts it in eval mode. `where` names the file in errors.
SageModel sage_model_from_file(const io::ModelFile& file, const c10::Device& device,
                               const std::string& where);
// load_model_file + sage_model_from_file.
SageModel load_sage_model(const std::string& path, const c10::Device& device);

// The model file of a model: its configuration document and its state dict (CPU copies).
io::ModelFile model_file_of(SageModelImpl& model, const std::string& meta_json = "{}");

}  // namespace sage::model
