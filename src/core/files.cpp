#include "core/files.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <regex>
#include <sstream>

#include "core/limits.h"
#include "sage/error.h"

namespace fs = std::filesystem;

namespace sage {

void require_regular_file(const std::string& path) {
  std::error_code ec;
  auto st = fs::status(path, ec);
  if (ec || !fs::exists(st)) fail(path, "no such file", ErrorKind::File);
  if (fs::is_directory(st)) fail(path, "is a directory, expected a file", ErrorKind::File);
  if (!fs::is_regular_file(st)) fail(path, "not a regular file", ErrorKind::File);
}

InputFiles::InputFiles(const std::vector<std::string>& paths) {
  for (const auto& path : paths) add(path);
}

void InputFiles::add(const std::string& path) {
  struct stat st;
  if (!path.empty() && ::stat(path.c_str(), &st) == 0)
    files_.emplace(std::make_pair(st.st_dev, st.st_ino), path);
}

const std::string* InputFiles::find(const std::string& path) const {
  struct stat st;
  if (path.empty() || ::stat(path.c_str(), &st) != 0) return nullptr;
  auto it = files_.find({st.st_dev, st.st_ino});
  return it == files_.end() ? nullptr : &it->second;
}

void require_not_an_input(const std::string& output, const InputFiles& inputs, const std::string& option) {
  if (const std::string* input = inputs.find(output))
    fail(option + " " + output, "is an input of this command (" + *input + "); choose another output path");
}

bool is_gzip(const std::string& data) {
  return data.size() >= 2 && static_cast<unsigned char>(data[0]) == 0x1f &&
         static_cast<unsigned char>(data[1]) == 0x8b;
}

std::string gunzip(const std::string& data, const std::string& where) {
  const std::string too_large = "gzip data inflates to more than " + format_bytes(kMaxInflatedBytes) +
                                " (the most any input of this project holds)";
  std::string out;
  // The trailer's ISIZE (the size inflated, mod 2^32): an honest bomb is refused before anything
  // is inflated, and the output is sized once. A trailer that lies still meets the limit below.
  if (data.size() >= 18) {
    uint32_t isize = 0;
    for (int i = 0; i < 4; ++i)
      isize |= uint32_t(static_cast<unsigned char>(data[data.size() - 4 + size_t(i)])) << (8 * i);
    if (isize > kMaxInflatedBytes) fail(where, too_large);
    out.reserve(isize);
  }
  z_stream zs{};
  if (inflateInit2(&zs, 16 + MAX_WBITS) != Z_OK) fail(where, "zlib initialisation failed");
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(data.data()));
  zs.avail_in = static_cast<uInt>(data.size());
  char buf[1 << 16];
  int ret = Z_OK;
  while (ret != Z_STREAM_END) {
    zs.next_out = reinterpret_cast<Bytef*>(buf);
    zs.avail_out = sizeof(buf);
    ret = inflate(&zs, Z_NO_FLUSH);
    if (ret != Z_OK && ret != Z_STREAM_END) {
      inflateEnd(&zs);
      fail(where, "corrupt or truncated gzip data");
    }
    const size_t produced = sizeof(buf) - zs.avail_out;
    if (out.size() + produced > kMaxInflatedBytes) {
      inflateEnd(&zs);
      fail(where, too_large);
    }
    out.append(buf, produced);
    if (ret == Z_OK && zs.avail_in == 0 && zs.avail_out != 0) {
      inflateEnd(&zs);
      fail(where, "truncated gzip data");
    }
  }
  inflateEnd(&zs);
  return out;
}

std::string gunzip_head(const std::string& path, size_t bytes) {
  gzFile gz = gzopen(path.c_str(), "rb");
  if (!gz) fail(path, "cannot open for reading", ErrorKind::File);
  std::string head(bytes, '\0');
  const int n = gzread(gz, head.data(), unsigned(bytes));
  gzclose(gz);
  if (n < 0) fail(path, "corrupt gzip data");
  head.resize(size_t(n));
  return head;
}

std::string read_file(const std::string& path) {
  require_regular_file(path);
  std::error_code ec;
  const uintmax_t size = fs::file_size(path, ec);
  if (ec) fail(path, "cannot read its size: " + ec.message(), ErrorKind::File);
  if (size > kMaxFileBytes)
    fail(path, "file of " + std::to_string(size) + " bytes is larger than " + format_bytes(kMaxFileBytes) +
                   " (the most any input of this project holds)");
  std::ifstream in(path, std::ios::binary);
  if (!in) fail(path, "cannot open for reading", ErrorKind::File);
  std::string data(size, '\0');
  in.read(data.data(), std::streamsize(size));
  if (!in && !in.eof()) fail(path, "read failed", ErrorKind::File);
  data.resize(size_t(in.gcount()));
  if (is_gzip(data)) return gunzip(data, path);
  return data;
}

int remove_stale_temporaries(const std::string& folder) {
  static const std::regex temporary(R"(.+\.tmp(\d+)-\d+)");
  int removed = 0;
  std::error_code ec;
  for (fs::directory_iterator it(folder, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    std::smatch match;
    if (!std::regex_match(name, match, temporary)) continue;
    const long pid = std::strtol(match[1].str().c_str(), nullptr, 10);
    // Only a writer that no longer runs: another process's write in progress is left alone.
    if (pid > 0 && pid != long(getpid()) && kill(pid_t(pid), 0) != 0 && errno == ESRCH) {
      std::error_code remove_error;
      if (fs::remove(it->path(), remove_error)) ++removed;
    }
  }
  return removed;
}

namespace {

// Writes all of `data` to `fd`; false on an error (errno says which).
bool write_all(int fd, const std::string& data) {
  for (size_t done = 0; done < data.size();) {
    const ssize_t n = ::write(fd, data.data() + done, data.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return false;
    done += size_t(n);
  }
  return true;
}

std::string errno_text() { return std::strerror(errno); }

// A device, FIFO or socket (/dev/null, /dev/stdout's target, a named pipe) takes the data as
// a stream: replacing it by a regular file would break what it is.
void write_special_file(const std::string& path, const std::string& data) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CLOEXEC);
  if (fd < 0) fail(path, "cannot open for writing: " + errno_text());
  const bool written = write_all(fd, data);
  std::string error = written ? "" : errno_text();
  if (::close(fd) != 0 && written) error = errno_text();
  if (!error.empty()) fail(path, "write failed: " + error);
}

}  // namespace

void write_file_atomic(const std::string& path, const std::string& data) {
  fs::path target(path);
  std::error_code ec;
  const auto status = fs::status(target, ec);  // of what a link leads to
  if (fs::is_directory(status)) fail(path, "is a directory, expected a file");
  if (fs::exists(status) && !fs::is_regular_file(status)) return write_special_file(path, data);
  // A link to a file stays a link, to the new file.
  if (fs::exists(status) && fs::is_symlink(fs::symlink_status(target, ec))) {
    target = fs::canonical(target, ec);
    if (ec) fail(path, "cannot resolve the link: " + ec.message());
  }
  if (target.has_parent_path()) {
    fs::create_directories(target.parent_path(), ec);
    if (ec) fail(path, "cannot create folder: " + ec.message());
  }
  std::random_device rd;
  write_file_through(target.string(),
                     target.string() + ".tmp" + std::to_string(getpid()) + "-" + std::to_string(rd()), data);
}

void write_file_through(const std::string& path, const std::string& temporary, const std::string& data) {
  // Exclusive and not through a link: a file or link planted at the temporary's name fails the
  // write instead of being written through.
  const int fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0666);
  if (fd < 0) fail(path, "cannot create the temporary file " + temporary + ": " + errno_text());
  const bool written = write_all(fd, data);
  std::string error = written ? "" : errno_text();
  if (::close(fd) != 0 && written) error = errno_text();
  std::error_code ec;
  if (!error.empty()) {
    fs::remove(temporary, ec);
    fail(path, "write failed (disk full?): " + error);
  }
  fs::rename(temporary, path, ec);
  if (ec) {
    std::error_code remove_error;
    fs::remove(temporary, remove_error);
    fail(path, "cannot replace file: " + ec.message());
  }
}

}  // namespace sage
