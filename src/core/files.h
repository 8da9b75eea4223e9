#pragma once
// File helpers shared by every reader and writer: whole-file reads with clear errors, gzip
// transparently, and atomic writes (temporary file in the same folder, then rename) so that an
// interrupted program never leaves a half-written checkpoint or output behind.
#include <cstdint>
#include <initializer_list>
#include <map>
#include <string>
#include <utility>
#include <vector>

namespace sage {

// Reads a whole file; `.gz` files (detected by their magic bytes) are inflated.
std::string read_file(const std::string& path);

// Writes `data` to `path` atomically, creating parent folders as needed. The temporary file
// is `<path>.tmp<pid>-<n>`, created exclusively (never through a link planted there) and
// removed on failure. A link to a file is written through and stays a link; a device, FIFO or
// socket (/dev/null, /dev/stdout, a named pipe) is written to directly, never replaced.
void write_file_atomic(const std::string& path, const std::string& data);
// write_file_atomic's last step, `temporary` named: written, then renamed to `path`.
void write_file_through(const std::string& path, const std::string& temporary, const std::string& data);

// Removes the temporary files write_file_atomic left in `folder` (not below it) when its
// process was killed mid-write: those whose writer no longer runs. Returns how many.
int remove_stale_temporaries(const std::string& folder);

// Fails with a clear message unless `path` names an existing regular file.
void require_regular_file(const std::string& path);

// The files a command reads, by identity (device and inode: links and other names of a file
// are that file), so that each output is checked against all of them at once.
class InputFiles {
 public:
  InputFiles() = default;
  InputFiles(const std::vector<std::string>& paths);
  InputFiles(std::initializer_list<std::string> paths) : InputFiles(std::vector<std::string>(paths)) {}
  void add(const std::string& path);  // a missing or empty path is no input
  // The name that `path`'s file was added under, or null when it is no input.
  const std::string* find(const std::string& path) const;

 private:
  std::map<std::pair<uint64_t, uint64_t>, std::string> files_;
};

// Fails, naming `option`, when the output path is one of the inputs (the same file, through
// links too): a command never replaces what it reads. Empty paths are ignored.
void require_not_an_input(const std::string& output, const InputFiles& inputs, const std::string& option);

// gzip helpers (zlib).
bool is_gzip(const std::string& data);
std::string gunzip(const std::string& data, const std::string& where);
// The first `bytes` bytes a gzip file inflates to (fewer if it is shorter), without inflating
// the rest: for sniffing a file's kind.
std::string gunzip_head(const std::string& path, size_t bytes);

}  // namespace sage
