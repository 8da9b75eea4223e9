#include "model/state_dict.h"

#include <torch/torch.h>

#include <unordered_map>
#include <unordered_set>

#include "sage/error.h"

namespace sage::model {

namespace {

void collect(const torch::nn::Module& module, const std::string& prefix, NamedTensors& out) {
  for (const auto& p : module.named_parameters(/*recurse=*/false))
    out.emplace_back(prefix + p.key(), p.value());
  for (const auto& b : module.named_buffers(/*recurse=*/false)) out.emplace_back(prefix + b.key(), b.value());
  for (const auto& child : module.named_children()) collect(*child.value(), prefix + child.key() + ".", out);
}

// "3 missing keys (a, b, c)" listing at most kShown names.
std::string listing(const std::vector<std::string>& items, const std::string& what) {
  constexpr size_t kShown = 5;
  std::string s = std::to_string(items.size()) + " " + what + (items.size() == 1 ? "" : "s") + " (";
  for (size_t i = 0; i < items.size() && i < kShown; ++i) s += (i ? ", " : "") + items[i];
  if (items.size() > kShown) s += ", ...";
  return s + ")";
}

}  // namespace

NamedTensors named_state(const torch::nn::Module& module) {
  NamedTensors out;
  collect(module, "", out);
  return out;
}

namespace {

// `values` by name (pointers into `values`).
std::unordered_map<std::string, const torch::Tensor*> index_by_name(const NamedTensors& values) {
  std::unordered_map<std::string, const torch::Tensor*> given;
  for (const auto& [name, tensor] : values) given.emplace(name, &tensor);
  return given;
}

// How `values` differs from the module's state: keys it lacks, keys it has in excess, and keys of
// another shape ("name: file [..], model [..]").
struct Mismatches {
  std::vector<std::string> missing, unexpected, misshaped;
  bool none() const { return missing.empty() && unexpected.empty() && misshaped.empty(); }
};

Mismatches compare(const NamedTensors& targets, const NamedTensors& values) {
  const auto given = index_by_name(values);
  Mismatches m;
  std::unordered_set<std::string> known;
  for (const auto& [name, target] : targets) {
    known.insert(name);
    auto it = given.find(name);
    if (it == given.end())
      m.missing.push_back(name);
    else if (it->second->sizes() != target.sizes())
      m.misshaped.push_back(name + ": file " + c10::str(it->second->sizes()) + ", model " +
                            c10::str(target.sizes()));
  }
  for (const auto& [name, tensor] : values)
    if (!known.count(name)) m.unexpected.push_back(name);
  return m;
}

}  // namespace

bool state_dict_matches(const torch::nn::Module& module, const NamedTensors& values) {
  return compare(named_state(module), values).none();
}

void load_state_dict(torch::nn::Module& module, const NamedTensors& values, const std::string& where) {
  NamedTensors targets = named_state(module);
  const Mismatches m = compare(targets, values);
  if (!m.none()) {
    std::vector<std::string> parts;
    if (!m.missing.empty()) parts.push_back(listing(m.missing, "missing key"));
    if (!m.unexpected.empty()) parts.push_back(listing(m.unexpected, "unexpected key"));
    if (!m.misshaped.empty()) parts.push_back(listing(m.misshaped, "mis-shaped key"));
    std::string what = "state dict does not match the model:";
    for (size_t i = 0; i < parts.size(); ++i) what += (i ? "; " : " ") + parts[i];
    fail(where, what);
  }

  const auto given = index_by_name(values);
  torch::NoGradGuard no_grad;
  for (auto& [name, target] : targets) target.copy_(*given.at(name));
}

int64_t load_shared_state(torch::nn::Module& module, const NamedTensors& values) {
  NamedTensors targets = named_state(module);
  const auto given = index_by_name(values);
  std::vector<std::pair<torch::Tensor*, const torch::Tensor*>> shared;
  for (auto& [name, target] : targets) {
    auto it = given.find(name);
    if (it == given.end()) continue;
    if (it->second->sizes() != target.sizes()) return 0;
    shared.emplace_back(&target, it->second);
  }
  torch::NoGradGuard no_grad;
  for (auto& [target, value] : shared) target->copy_(*value);
  return int64_t(shared.size());
}

}  // namespace sage::model
