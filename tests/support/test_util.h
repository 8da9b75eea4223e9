#pragma once
// Helpers shared by the test suites: a temporary folder removed at scope exit, running a
// reference Python snippet (/usr/bin/python3 with numpy/torch), and running the `sage` binary.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <random>
#include <string>
#include <sys/wait.h>

#include "sage/error.h"

namespace sage::test {

class TempDir {
 public:
  TempDir() {
    std::random_device rd;
    path_ =
        std::filesystem::temp_directory_path() / ("sage_test_" + std::to_string(rd()) + std::to_string(rd()));
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  std::string file(const std::string& name) const { return (path_ / name).string(); }
  std::string path() const { return path_.string(); }

 private:
  std::filesystem::path path_;
};

inline bool python_available() { return std::filesystem::exists("/usr/bin/python3"); }

// Runs `script` with /usr/bin/python3 (numpy imported as np); returns its exit status.
inline int run_python(const std::string& script) {
  TempDir dir;
  std::string file = dir.file("script.py");
  std::ofstream(file) << "import sys\nimport numpy as np\n" << script << "\n";
  int status = std::system(("/usr/bin/python3 " + file).c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

struct CommandResult {
  int exit_code = -1;
  std::string out;  // stdout and stderr together
};

// Runs a shell command, capturing its output (stderr merged into stdout).
inline CommandResult run_command(const std::string& command) {
  CommandResult result;
  FILE* pipe = popen((command + " 2>&1").c_str(), "r");
  if (!pipe) return result;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof(buf), pipe)) > 0) result.out.append(buf, n);
  int status = pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return result;
}

inline std::string read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

inline void write_bytes(const std::string& path, const std::string& data) {
  std::ofstream(path, std::ios::binary) << data;
}

// The message of the sage::Error `fn` throws, "(no error)" when it throws none.
template <class Error>
std::string message_of(const std::function<void()>& fn) {
  try {
    fn();
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

// The message of the sage::Error `fn` throws (the suites' usual case).
inline std::string error_of(const std::function<void()>& fn) { return message_of<Error>(fn); }

}  // namespace sage::test

#define EXPECT_CONTAINS(haystack, needle) \
  EXPECT_NE(std::string(haystack).find(needle), std::string::npos) << "in: " << (haystack)

#define SKIP_WITHOUT_PYTHON() \
  if (!sage::test::python_available()) GTEST_SKIP() << "/usr/bin/python3 not available"
