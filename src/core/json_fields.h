#pragma once
// Reading configuration documents field by field (the model configuration, engine/config.h, and
// the training configuration, train/train_config.h), with one wording of errors. Each error
// names `where` (the document) and the field's path:
//   "<path>: expected an integer, got a string", "<path>: unknown key",
//   "<path>: expected an object, got an array".
#include <nlohmann/json.hpp>

#include <set>
#include <string>
#include <vector>

#include "sage/error.h"

namespace sage::json_fields {

// What a value is, for messages: "an integer", "a number", "an array", "a string", "an object",
// "a boolean" or "null".
std::string type_word(const nlohmann::json& value);

// `value` into `out`, which keeps its type: a number (double), an integer (int64_t), a
// non-negative integer (uint64_t), true or false, a string, an array of any of these.
void read(const nlohmann::json& value, const std::string& where, const std::string& path, double& out);
void read(const nlohmann::json& value, const std::string& where, const std::string& path, int64_t& out);
void read(const nlohmann::json& value, const std::string& where, const std::string& path, uint64_t& out);
void read(const nlohmann::json& value, const std::string& where, const std::string& path, bool& out);
void read(const nlohmann::json& value, const std::string& where, const std::string& path, std::string& out);
template <class T>
void read(const nlohmann::json& value, const std::string& where, const std::string& path,
          std::vector<T>& out) {
  if (!value.is_array()) fail(where, path + ": expected an array, got " + type_word(value));
  out.clear();
  for (size_t i = 0; i < value.size(); ++i) {
    T item{};
    read(value[i], where, path + "[" + std::to_string(i) + "]", item);
    out.push_back(std::move(item));
  }
}

// Fails unless `value` is an object (a section of fields).
void require_object(const nlohmann::json& value, const std::string& where, const std::string& path);
// Fails naming the first key of `object` that `known` lacks, as `prefix` + key ("model.vqvae.").
void reject_unknown(const nlohmann::json& object, const std::set<std::string>& known,
                    const std::string& where, const std::string& prefix);

}  // namespace sage::json_fields
