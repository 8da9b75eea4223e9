#include "core/json_fields.h"

namespace sage::json_fields {

using nlohmann::json;

std::string type_word(const json& value) {
  if (value.is_number_integer()) return "an integer";
  if (value.is_number()) return "a number";
  if (value.is_array()) return "an array";
  if (value.is_string()) return "a string";
  if (value.is_object()) return "an object";
  if (value.is_boolean()) return "a boolean";
  return "null";
}

void read(const json& value, const std::string& where, const std::string& path, double& out) {
  if (!value.is_number()) fail(where, path + ": expected a number, got " + type_word(value));
  out = value.get<double>();
}

void read(const json& value, const std::string& where, const std::string& path, int64_t& out) {
  if (!value.is_number_integer()) fail(where, path + ": expected an integer, got " + type_word(value));
  out = value.get<int64_t>();
}

void read(const json& value, const std::string& where, const std::string& path, uint64_t& out) {
  const bool negative = value.is_number_integer() && !value.is_number_unsigned() && value.get<int64_t>() < 0;
  if (!value.is_number_integer() || negative)
    fail(where, path + ": expected a non-negative integer, got " +
                    (negative ? std::string("a negative one") : type_word(value)));
  out = value.get<uint64_t>();
}

void read(const json& value, const std::string& where, const std::string& path, bool& out) {
  if (!value.is_boolean()) fail(where, path + ": expected true or false, got " + type_word(value));
  out = value.get<bool>();
}

void read(const json& value, const std::string& where, const std::string& path, std::string& out) {
  if (!value.is_string()) fail(where, path + ": expected a string, got " + type_word(value));
  out = value.get<std::string>();
}

void require_object(const json& value, const std::string& where, const std::string& path) {
  if (!value.is_object()) fail(where, path + ": expected an object, got " + type_word(value));
}

void reject_unknown(const json& object, const std::set<std::string>& known, const std::string& where,
                    const std::string& prefix) {
  for (const auto& item : object.items())
    if (!known.count(item.key())) fail(where, prefix + item.key() + ": unknown key");
}

}  // namespace sage::json_fields
