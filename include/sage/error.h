#pragma once
// The one exception type the library throws for bad input or failed I/O. Its message names the
// file and the place (line, field, key) and what was expected, so the CLI prints it as is.
#include <stdexcept>
#include <string>

namespace sage {

class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Throws sage::Error("<where>: <what>") ; `where` is usually a path, "path:line" or "path[key]".
[[noreturn]] void fail(const std::string& where, const std::string& what);

}  // namespace sage
