#pragma once
// The one exception type the library throws for bad input or failed I/O. Its message names the
// file and the place (line, field, key) and what was expected, so the CLI prints it as is; its
// kind says what went wrong for callers that map errors to codes (the C API's sage_status).
#include <stdexcept>
#include <string>

namespace sage {

enum class ErrorKind {
  BadInput,      // a value, argument or file content that is not what was expected
  File,          // a file missing, unreadable, or not the kind of file it should be
  ModelVersion,  // a model file of another format version
};

class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message, ErrorKind kind = ErrorKind::BadInput)
      : std::runtime_error(message), kind_(kind) {}
  ErrorKind kind() const { return kind_; }

 private:
  ErrorKind kind_;
};

// Throws sage::Error("<where>: <what>") ; `where` is usually a path, "path:line" or "path[key]".
[[noreturn]] void fail(const std::string& where, const std::string& what,
                       ErrorKind kind = ErrorKind::BadInput);

}  // namespace sage
