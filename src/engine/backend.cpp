#include "engine/backend.h"

#include <map>

#include "sage/error.h"

namespace sage::engine {

namespace {

// In Backend's order, slowest to fastest on a CPU that runs them: "auto" takes the last available
// exact one.
const std::vector<const BackendTable*>& registry() {
  static const std::vector<const BackendTable*> tables{&generic_backend(), &avx2_backend(),
                                                       &avx512_backend(),  &avx512_bf16_backend(),
                                                       &neon_backend(),    &avx512_q7_backend()};
  return tables;
}

// "a, b or c".
std::string listed(const std::vector<std::string>& items) {
  std::string out;
  for (size_t i = 0; i < items.size(); ++i)
    out += (i == 0 ? "" : i + 1 == items.size() ? " or " : ", ") + items[i];
  return out;
}

}  // namespace

const BackendTable& backend_table(Backend backend) { return *registry().at(size_t(backend)); }

std::vector<Backend> registered_backends() {
  std::vector<Backend> out;
  for (const BackendTable* t : registry()) out.push_back(t->id);
  return out;
}

const char* backend_name(Backend backend) { return backend_table(backend).name; }

bool backend_available(Backend backend) { return backend_table(backend).available(); }

std::vector<Backend> available_backends() {
  std::vector<Backend> out;
  for (Backend b : registered_backends())
    if (backend_available(b)) out.push_back(b);
  return out;
}

Backend best_backend() {
  Backend best = Backend::Generic;
  for (Backend b : available_backends())
    if (backend_table(b).exact) best = b;
  return best;
}

std::vector<std::string> backend_choices() {
  std::vector<std::string> out{"auto"};
  for (const BackendTable* t : registry()) out.push_back(t->name);
  return out;
}

std::string backend_choices_listed() { return listed(backend_choices()); }

Backend resolve_backend(const std::string& name, const std::string& where) {
  if (name == "auto") return best_backend();
  for (const BackendTable* t : registry()) {
    if (name != t->name) continue;
    if (!t->available()) {
      std::string runs;
      for (Backend a : available_backends())
        runs += (runs.empty() ? "" : ", ") + std::string(backend_name(a));
      fail(where, "backend '" + name + "' needs a CPU with " + t->needs + "; this one runs: " + runs);
    }
    return t->id;
  }
  fail(where, "unknown backend '" + name + "' (expected " + backend_choices_listed() + ")");
}

const char* backend_name_of_c_value(int32_t value) {
  if (value == 0) return "auto";
  for (const BackendTable* t : registry())
    if (t->c_value == value) return t->name;
  return nullptr;
}

std::string backend_c_values_listed() {
  std::map<int32_t, std::string> by_value{{0, "auto"}};
  for (const BackendTable* t : registry()) by_value[t->c_value] = t->name;
  std::vector<std::string> items;
  for (const auto& [value, name] : by_value) items.push_back(std::to_string(value) + " (" + name + ")");
  return listed(items);
}

}  // namespace sage::engine
