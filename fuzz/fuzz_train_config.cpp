// Training configurations: a preset's "train" object (or the object itself), every key's
// type and range, then command-line style overrides taken from its "set" array.
#include <nlohmann/json.hpp>

#include "fuzz_target.h"
#include "train/train_config.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  nlohmann::json doc = nlohmann::json::parse(data, data + size, nullptr, /*allow_exceptions=*/false);
  if (!doc.is_object()) return 0;  // JSON syntax itself is nlohmann's, fuzzed upstream
  return sage::fuzz::refuse_only_with_sage_errors([&] {
    nlohmann::json train = doc.contains("train") ? doc["train"] : doc;
    std::vector<std::string> sets;
    if (doc.contains("set") && doc["set"].is_array())
      for (const auto& s : doc["set"])
        if (s.is_string()) sets.push_back(s.get<std::string>());
    using namespace sage::train;
    TrainConfig config = train_config_from_json(train, "fuzz.json");
    train_config_from_json(apply_overrides(train_config_to_json(config), sets), "--set");
  });
}
