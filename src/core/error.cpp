#include "sage/error.h"

namespace sage {

void fail(const std::string& where, const std::string& what, ErrorKind kind) {
  throw Error(where.empty() ? what : where + ": " + what, kind);
}

}  // namespace sage
