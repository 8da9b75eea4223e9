#pragma once
// Minimal ZIP archive support (what npz files and torch.save archives use): stored and deflated
// entries, ZIP64 sizes on read. Errors name the archive and the entry.
#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace sage::format {

class ZipReader {
 public:
  // Reads the archive's central directory; the path is kept for error messages.
  explicit ZipReader(const std::string& path);
  // From bytes already in memory (`where` names them in errors).
  ZipReader(std::string bytes, const std::string& where);
  const std::vector<std::string>& names() const { return names_; }
  bool contains(const std::string& name) const;
  std::string read(const std::string& name) const;  // inflates deflated entries, checks CRC
  const std::string& where() const { return where_; }

 private:
  struct Entry {
    std::string name;
    uint64_t local_header_offset, compressed_size, uncompressed_size;
    uint16_t method;
    uint32_t crc;
  };
  void parse();
  std::string bytes_, where_;
  std::vector<Entry> entries_;
  std::vector<std::string> names_;
  std::map<std::string, size_t> index_;  // name -> position in entries_
};

class ZipWriter {
 public:
  void add(const std::string& name, const std::string& data, bool deflate = false);
  std::string finish() const;  // the archive's bytes
  // Writes the archive atomically (temp file + rename).
  void write(const std::string& path) const;

 private:
  struct Entry {
    std::string name, data;  // data already compressed when method == 8
    uint16_t method;
    uint32_t crc;
    uint64_t uncompressed_size;
  };
  std::vector<Entry> entries_;
};

}  // namespace sage::format
