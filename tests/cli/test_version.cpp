// `sage version`: the facts a bug report needs, the engine's backends among them.
#include <gtest/gtest.h>

#include <string>

#include "engine/backend.h"
#include "test_util.h"

namespace {

TEST(Version, NamesTheEngineBackendsThisCpuRuns) {
  auto r = sage::test::run_command(std::string(SAGE_BINARY) + " version");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  std::string backends;
  for (sage::engine::Backend b : sage::engine::available_backends())
    backends += (backends.empty() ? "" : ", ") + std::string(sage::engine::backend_name(b));
  EXPECT_CONTAINS(r.out, "sage " SAGE_VERSION "\n");
  EXPECT_CONTAINS(r.out, "engine backends " + backends +
                             " (auto: " + sage::engine::backend_name(sage::engine::best_backend()) + ")\n");
  EXPECT_EQ(backends.rfind("generic", 0), 0u) << "generic runs everywhere and comes first";
}

}  // namespace
