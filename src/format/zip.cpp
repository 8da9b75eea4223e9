#include "format/zip.h"

#include <zlib.h>

#include <limits>

#include "core/files.h"
#include "core/limits.h"
#include "sage/error.h"

namespace sage::format {

namespace {

constexpr uint32_t kLocalHeaderSig = 0x04034b50;
constexpr uint32_t kCentralHeaderSig = 0x02014b50;
constexpr uint32_t kEndOfCentralDirSig = 0x06054b50;
constexpr uint32_t kZip64EndSig = 0x06064b50;
constexpr uint32_t kZip64LocatorSig = 0x07064b50;
constexpr uint16_t kZip64ExtraId = 0x0001;
constexpr size_t kLocalHeaderSize = 30, kCentralHeaderSize = 46, kEndSize = 22;
constexpr size_t kZip64EndSize = 56, kZip64LocatorSize = 20;
constexpr uint16_t kStored = 0, kDeflated = 8;
// Deflate cannot compress better than about 1032:1; a larger claimed size is corruption (and
// would otherwise make us allocate whatever a broken header says).
constexpr uint64_t kMaxDeflateRatio = 1032;

// Bounds-checked little-endian reads from the archive bytes.
class Cursor {
 public:
  Cursor(const std::string& bytes, const std::string& where) : bytes_(bytes), where_(where) {}
  void need(uint64_t pos, uint64_t len, const char* what) const {
    if (pos > bytes_.size() || len > bytes_.size() - pos)
      fail(where_, std::string("truncated archive (") + what + " extends past the end of the file)");
  }
  uint64_t le(uint64_t pos, int width, const char* what) const {
    need(pos, width, what);
    uint64_t v = 0;
    for (int i = width - 1; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(bytes_[pos + i]);
    return v;
  }
  uint16_t u16(uint64_t pos, const char* what) const { return uint16_t(le(pos, 2, what)); }
  uint32_t u32(uint64_t pos, const char* what) const { return uint32_t(le(pos, 4, what)); }
  uint64_t u64(uint64_t pos, const char* what) const { return le(pos, 8, what); }

 private:
  const std::string& bytes_;
  const std::string& where_;
};

void put16(std::string& out, uint16_t v) {
  out.push_back(char(v & 0xff));
  out.push_back(char(v >> 8));
}
void put32(std::string& out, uint32_t v) {
  for (int i = 0; i < 4; ++i) out.push_back(char((v >> (8 * i)) & 0xff));
}

uint32_t crc_of(const std::string& data) {
  uLong crc = crc32(0L, Z_NULL, 0);
  const auto* p = reinterpret_cast<const Bytef*>(data.data());
  size_t left = data.size();
  while (left > 0) {  // crc32 takes uInt lengths
    uInt chunk = uInt(std::min<size_t>(left, 1u << 30));
    crc = crc32(crc, p, chunk);
    p += chunk;
    left -= chunk;
  }
  return uint32_t(crc);
}

std::string inflate_raw(const char* data, uint64_t size, uint64_t expected, const std::string& where) {
  z_stream zs{};
  if (inflateInit2(&zs, -MAX_WBITS) != Z_OK) fail(where, "zlib initialisation failed");
  std::string out(expected, '\0');
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(data));
  zs.next_out = reinterpret_cast<Bytef*>(out.data());
  uint64_t in_left = size, out_left = expected;
  int ret = Z_OK;
  // The stream must end exactly when the announced size is reached; inflate reports
  // Z_BUF_ERROR when it can make no progress (input exhausted or output full).
  while (ret == Z_OK) {
    uInt in_chunk = uInt(std::min<uint64_t>(in_left, 1u << 30));
    uInt out_chunk = uInt(std::min<uint64_t>(out_left, 1u << 30));
    zs.avail_in = in_chunk;
    zs.avail_out = out_chunk;
    ret = inflate(&zs, Z_NO_FLUSH);
    in_left -= in_chunk - zs.avail_in;
    out_left -= out_chunk - zs.avail_out;
    if (ret == Z_BUF_ERROR || (ret == Z_OK && in_chunk == zs.avail_in && out_chunk == zs.avail_out)) {
      ret = Z_BUF_ERROR;  // no progress: input exhausted or output full before the stream end
      break;
    }
  }
  inflateEnd(&zs);
  if (ret != Z_STREAM_END) {
    if (ret == Z_BUF_ERROR && out_left == 0)
      fail(where, "deflated data is longer than the size in the central directory");
    fail(where, "corrupt or truncated deflated data");
  }
  if (out_left != 0)
    fail(where, "deflated data is shorter than the size in the central directory (" +
                    std::to_string(expected - out_left) + " of " + std::to_string(expected) + " bytes)");
  return out;
}

std::string deflate_raw(const std::string& data) {
  z_stream zs{};
  if (deflateInit2(&zs, Z_DEFAULT_COMPRESSION, Z_DEFLATED, -MAX_WBITS, 8, Z_DEFAULT_STRATEGY) != Z_OK)
    throw Error("zlib deflate initialisation failed");
  std::string out(deflateBound(&zs, uLong(data.size())), '\0');
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(data.data()));
  zs.avail_in = uInt(data.size());
  zs.next_out = reinterpret_cast<Bytef*>(out.data());
  zs.avail_out = uInt(out.size());
  int ret = deflate(&zs, Z_FINISH);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  if (ret != Z_STREAM_END) throw Error("zlib deflate failed");
  return out;
}

}  // namespace

ZipReader::ZipReader(const std::string& path) : bytes_(read_file(path)), where_(path) { parse(); }

ZipReader::ZipReader(std::string bytes, const std::string& where) : bytes_(std::move(bytes)), where_(where) {
  parse();
}

void ZipReader::parse() {
  Cursor c(bytes_, where_);
  if (bytes_.size() < kEndSize) fail(where_, "not a zip archive (too short)");
  // The end-of-central-directory record is the last 22 bytes plus an optional comment (< 64 KiB).
  uint64_t end = std::numeric_limits<uint64_t>::max();
  uint64_t lowest = bytes_.size() > kEndSize + 0xffff ? bytes_.size() - kEndSize - 0xffff : 0;
  for (uint64_t pos = bytes_.size() - kEndSize + 1; pos-- > lowest;) {
    if (c.u32(pos, "end record") == kEndOfCentralDirSig &&
        pos + kEndSize + c.u16(pos + 20, "end record") <= bytes_.size()) {
      end = pos;
      break;
    }
  }
  if (end == std::numeric_limits<uint64_t>::max())
    fail(where_, "not a zip archive (no end-of-central-directory record)");

  uint64_t count = c.u16(end + 10, "end record");
  uint64_t dir_size = c.u32(end + 12, "end record");
  uint64_t dir_offset = c.u32(end + 16, "end record");
  if ((count == 0xffff || dir_size == 0xffffffff || dir_offset == 0xffffffff) && end >= kZip64LocatorSize &&
      c.u32(end - kZip64LocatorSize, "zip64 locator") == kZip64LocatorSig) {
    uint64_t z64 = c.u64(end - kZip64LocatorSize + 8, "zip64 locator");
    if (c.u32(z64, "zip64 end record") != kZip64EndSig)
      fail(where_, "corrupt archive (bad ZIP64 end-of-central-directory signature)");
    c.need(z64, kZip64EndSize, "zip64 end record");
    count = c.u64(z64 + 32, "zip64 end record");
    dir_size = c.u64(z64 + 40, "zip64 end record");
    dir_offset = c.u64(z64 + 48, "zip64 end record");
  }
  c.need(dir_offset, dir_size, "central directory");
  // Each central header takes at least 46 bytes: a larger count is corruption.
  if (count > dir_size / kCentralHeaderSize)
    fail(where_, "corrupt archive (central directory too small for " + std::to_string(count) + " entries)");

  entries_.clear();
  names_.clear();
  index_.clear();
  entries_.reserve(count);
  uint64_t pos = dir_offset;
  for (uint64_t i = 0; i < count; ++i) {
    if (c.u32(pos, "central directory") != kCentralHeaderSig)
      fail(where_, "corrupt archive (bad central directory entry " + std::to_string(i) + ")");
    c.need(pos, kCentralHeaderSize, "central directory");
    Entry e;
    uint16_t flags = c.u16(pos + 8, "central directory");
    e.method = c.u16(pos + 10, "central directory");
    e.crc = c.u32(pos + 16, "central directory");
    e.compressed_size = c.u32(pos + 20, "central directory");
    e.uncompressed_size = c.u32(pos + 24, "central directory");
    uint16_t name_len = c.u16(pos + 28, "central directory");
    uint16_t extra_len = c.u16(pos + 30, "central directory");
    uint16_t comment_len = c.u16(pos + 32, "central directory");
    e.local_header_offset = c.u32(pos + 42, "central directory");
    c.need(pos + kCentralHeaderSize, uint64_t(name_len) + extra_len + comment_len, "central directory entry");
    e.name = bytes_.substr(pos + kCentralHeaderSize, name_len);
    std::string entry_where = where_ + "[" + e.name + "]";
    if (flags & 1) fail(entry_where, "encrypted zip entries are not supported");

    // ZIP64 extended information: 8-byte values for exactly the fields that are saturated, in
    // the order uncompressed size, compressed size, local header offset. Other extra fields
    // (alignment padding, timestamps) are skipped.
    uint64_t extra = pos + kCentralHeaderSize + name_len, extra_end = extra + extra_len;
    while (extra + 4 <= extra_end) {
      uint16_t id = c.u16(extra, "extra field");
      uint16_t len = c.u16(extra + 2, "extra field");
      uint64_t field = extra + 4;
      if (field + len > extra_end) fail(entry_where, "corrupt archive (extra field overruns its entry)");
      if (id == kZip64ExtraId) {
        uint64_t at = field;
        auto take = [&](uint64_t& value) {
          if (at + 8 > field + len) fail(entry_where, "corrupt archive (short ZIP64 extra field)");
          value = c.u64(at, "zip64 extra field");
          at += 8;
        };
        if (e.uncompressed_size == 0xffffffff) take(e.uncompressed_size);
        if (e.compressed_size == 0xffffffff) take(e.compressed_size);
        if (e.local_header_offset == 0xffffffff) take(e.local_header_offset);
      }
      extra = field + len;
    }
    if (!index_.emplace(e.name, entries_.size()).second)
      fail(entry_where, "duplicate entry name in the archive");
    names_.push_back(e.name);
    entries_.push_back(std::move(e));
    pos += kCentralHeaderSize + name_len + extra_len + comment_len;
  }
}

bool ZipReader::contains(const std::string& name) const { return index_.count(name) > 0; }

std::string ZipReader::read(const std::string& name) const {
  std::string entry_where = where_ + "[" + name + "]";
  auto it = index_.find(name);
  if (it == index_.end()) fail(entry_where, "no such entry in the archive");
  const Entry& e = entries_[it->second];
  Cursor c(bytes_, entry_where);
  uint64_t local = e.local_header_offset;
  if (c.u32(local, "local header") != kLocalHeaderSig)
    fail(entry_where, "corrupt archive (bad local header signature)");
  c.need(local, kLocalHeaderSize, "local header");
  // The local header's name and extra lengths may differ from the central directory's (torch
  // pads the local extra field to align the data), so they are read here.
  uint64_t data =
      local + kLocalHeaderSize + c.u16(local + 26, "local header") + c.u16(local + 28, "local header");
  c.need(data, e.compressed_size, "entry data");

  if (e.uncompressed_size > kMaxZipEntryBytes)
    fail(entry_where, "entry of " + std::to_string(e.uncompressed_size) + " bytes is larger than " +
                          format_bytes(kMaxZipEntryBytes) + " (the most any array of this project holds)");
  std::string out;
  if (e.method == kStored) {
    if (e.compressed_size != e.uncompressed_size)
      fail(entry_where, "corrupt archive (stored entry with different compressed and uncompressed sizes)");
    out = bytes_.substr(data, e.compressed_size);
  } else if (e.method == kDeflated) {
    if (e.uncompressed_size / kMaxDeflateRatio > e.compressed_size + 1)
      fail(entry_where, "corrupt archive (impossible compression ratio)");
    out = inflate_raw(bytes_.data() + data, e.compressed_size, e.uncompressed_size, entry_where);
  } else {
    fail(entry_where, "unsupported compression method " + std::to_string(e.method) +
                          " (only stored and deflated entries are supported)");
  }
  uint32_t crc = crc_of(out);
  if (crc != e.crc) fail(entry_where, "CRC mismatch (corrupt archive)");
  return out;
}

void ZipWriter::add(const std::string& name, const std::string& data, bool deflate) {
  if (name.empty() || name.size() > 0xffff) throw Error("zip entry name must have 1..65535 bytes");
  for (const auto& e : entries_)
    if (e.name == name) throw Error("duplicate zip entry name: " + name);
  if (data.size() >= 0xffffffffu) throw Error(name + ": zip entries of 4 GiB or more are not supported");
  Entry e;
  e.name = name;
  e.crc = crc_of(data);
  e.uncompressed_size = data.size();
  e.method = deflate ? kDeflated : kStored;
  e.data = deflate ? deflate_raw(data) : data;
  entries_.push_back(std::move(e));
}

std::string ZipWriter::finish() const {
  // A fixed timestamp (1980-01-01 00:00) keeps the output reproducible.
  constexpr uint16_t kDosTime = 0, kDosDate = (1 << 5) | 1;
  constexpr uint16_t kVersion = 20;
  if (entries_.size() >= 0xffff) throw Error("too many zip entries (ZIP64 writing is not supported)");
  std::string out, dir;
  for (const auto& e : entries_) {
    uint64_t offset = out.size();
    if (offset >= 0xffffffffu) throw Error("zip archive of 4 GiB or more is not supported");
    auto common = [&](std::string& s) {
      put16(s, kVersion);  // version needed
      put16(s, 0);         // flags
      put16(s, e.method);
      put16(s, kDosTime);
      put16(s, kDosDate);
      put32(s, e.crc);
      put32(s, uint32_t(e.data.size()));
      put32(s, uint32_t(e.uncompressed_size));
      put16(s, uint16_t(e.name.size()));
      put16(s, 0);  // extra length
    };
    put32(out, kLocalHeaderSig);
    common(out);
    out += e.name;
    out += e.data;

    put32(dir, kCentralHeaderSig);
    put16(dir, kVersion);  // version made by
    common(dir);
    put16(dir, 0);  // comment length
    put16(dir, 0);  // disk number
    put16(dir, 0);  // internal attributes
    put32(dir, 0);  // external attributes
    put32(dir, uint32_t(offset));
    dir += e.name;
  }
  if (out.size() + dir.size() >= 0xffffffffu) throw Error("zip archive of 4 GiB or more is not supported");
  uint32_t dir_offset = uint32_t(out.size());
  out += dir;
  put32(out, kEndOfCentralDirSig);
  put16(out, 0);  // this disk
  put16(out, 0);  // disk with the directory
  put16(out, uint16_t(entries_.size()));
  put16(out, uint16_t(entries_.size()));
  put32(out, uint32_t(dir.size()));
  put32(out, dir_offset);
  put16(out, 0);  // comment length
  return out;
}

void ZipWriter::write(const std::string& path) const {
  std::string bytes;
  try {
    bytes = finish();
  } catch (const Error& e) {
    fail(path, e.what());
  }
  write_file_atomic(path, bytes);
}

}  // namespace sage::format
