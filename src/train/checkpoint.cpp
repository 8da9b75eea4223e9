#include "train/checkpoint.h"

#include <ATen/Context.h>

#include <map>
#include <sstream>

#include "core/files.h"
#include "format/zip.h"
#include "model/state_dict.h"
#include "sage/error.h"

namespace sage::train {

using json = nlohmann::json;

namespace {

constexpr const char* kFormat = "sage-training-checkpoint";

// Archive attribute names may not contain dots, so tensors are stored by position and their
// state-dict names travel in the JSON record.
std::string tensor_key(size_t i) { return "tensor_" + std::to_string(i); }

std::vector<at::Generator> generators(const torch::Device& device) {
  std::vector<at::Generator> out{at::globalContext().defaultGenerator(c10::Device(c10::kCPU))};
  if (device.is_cuda())
    out.push_back(at::globalContext().defaultGenerator(
        c10::Device(c10::kCUDA, device.has_index() ? device.index() : 0)));
  return out;
}

torch::serialize::InputArchive open_archive(const std::string& path, const torch::Device& device) {
  require_regular_file(path);
  std::string bytes = read_file(path);
  // LibTorch's reader ignores the archive's CRCs; every entry is checked here, so a damaged or
  // edited checkpoint is refused on --resume instead of training on from changed weights.
  {
    sage::format::ZipReader zip(bytes, path);
    for (const auto& name : zip.names()) zip.read(name);
  }
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(bytes.data(), bytes.size(), device);
  } catch (const c10::Error& e) {
    fail(path, std::string("not a readable training checkpoint: ") + e.what_without_backtrace());
  }
  return archive;
}

json read_info(torch::serialize::InputArchive& archive, const std::string& path) {
  c10::IValue value;
  if (!archive.try_read("info", value) || !value.isString())
    fail(path, "not a training checkpoint (no \"info\" record)");
  json info;
  try {
    info = json::parse(value.toStringRef());
  } catch (const json::exception& e) {
    fail(path, std::string("damaged checkpoint record: ") + e.what());
  }
  if (info.value("format", "") != kFormat) fail(path, "not a sage training checkpoint");
  return info;
}

}  // namespace

void save_checkpoint(const std::string& path, const NamedModules& modules, torch::optim::Optimizer& optimizer,
                     const torch::Device& device, const json& info) {
  torch::serialize::OutputArchive archive;
  json record = info;
  record["format"] = kFormat;
  json names = json::array();
  size_t i = 0;
  for (const auto& [prefix, module] : modules) {
    for (const auto& [key, tensor] : model::named_state(*module)) {
      names.push_back(prefix + "." + key);
      archive.write(tensor_key(i++), tensor.detach(), /*is_buffer=*/true);
    }
  }
  record["tensors"] = names;
  torch::serialize::OutputArchive optimizer_archive;
  optimizer.save(optimizer_archive);
  archive.write("optimizer", optimizer_archive);
  std::vector<at::Generator> gens = generators(device);
  for (size_t g = 0; g < gens.size(); ++g) {
    std::lock_guard<std::mutex> lock(gens[g].mutex());
    archive.write("generator_" + std::to_string(g), gens[g].get_state(), /*is_buffer=*/true);
  }
  archive.write("info", c10::IValue(record.dump()));
  std::ostringstream out;
  archive.save_to(out);
  write_file_atomic(path, out.str());
}

json read_checkpoint_info(const std::string& path) {
  torch::serialize::InputArchive archive = open_archive(path, torch::kCPU);
  return read_info(archive, path);
}

void load_checkpoint(const std::string& path, const NamedModules& modules, torch::optim::Optimizer& optimizer,
                     const torch::Device& device) {
  torch::serialize::InputArchive archive = open_archive(path, device);
  json info = read_info(archive, path);
  std::map<std::string, model::NamedTensors> by_module;
  const json& names = info["tensors"];
  for (size_t i = 0; i < names.size(); ++i) {
    const std::string name = names[i].get<std::string>();
    const auto dot = name.find('.');
    torch::Tensor tensor;
    if (dot == std::string::npos || !archive.try_read(tensor_key(i), tensor, /*is_buffer=*/true))
      fail(path, "damaged checkpoint: tensor " + name + " is missing");
    by_module[name.substr(0, dot)].emplace_back(name.substr(dot + 1), tensor);
  }
  for (const auto& [prefix, module] : modules)
    model::load_state_dict(*module, by_module[prefix], path + " (" + prefix + ")");
  torch::serialize::InputArchive optimizer_archive;
  if (!archive.try_read("optimizer", optimizer_archive)) fail(path, "damaged checkpoint: no optimizer state");
  try {
    optimizer.load(optimizer_archive);
  } catch (const c10::Error& e) {
    fail(path, std::string("optimizer state does not match this stage: ") + e.what_without_backtrace());
  }
  std::vector<at::Generator> gens = generators(device);
  for (size_t g = 0; g < gens.size(); ++g) {
    torch::Tensor state;
    if (!archive.try_read("generator_" + std::to_string(g), state, /*is_buffer=*/true))
      fail(path, "damaged checkpoint: generator state " + std::to_string(g) + " is missing");
    std::lock_guard<std::mutex> lock(gens[g].mutex());
    gens[g].set_state(state.cpu());
  }
}

}  // namespace sage::train
