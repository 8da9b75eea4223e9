// ZIP reader/writer: round trips, archives made by Python's zipfile, hand-made ZIP64 and
// torch-style (padded local extra field) archives, and clear errors on damaged archives.
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>

#include <unistd.h>

#include "core/files.h"
#include "core/limits.h"
#include "format/zip.h"
#include "sage/error.h"
#include "test_util.h"

using sage::format::ZipReader;
using sage::format::ZipWriter;
using sage::test::TempDir;

namespace {

std::string pseudo_random_bytes(size_t n, uint32_t seed) {
  std::string s(n, '\0');
  std::mt19937 rng(seed);
  for (auto& c : s) c = char(rng() % 7);  // compressible but not trivial
  return s;
}

TEST(Zip, RoundTripStoredAndDeflated) {
  sage::format::ZipWriter w;
  std::string big = pseudo_random_bytes(100000, 1);
  w.add("a.txt", "hello");
  w.add("dir/b.bin", big, /*deflate=*/true);
  w.add("empty", "");
  w.add("empty_deflated", "", true);
  sage::format::ZipReader r(w.finish(), "mem.zip");
  ASSERT_EQ(r.names(), (std::vector<std::string>{"a.txt", "dir/b.bin", "empty", "empty_deflated"}));
  EXPECT_EQ(r.read("a.txt"), "hello");
  EXPECT_EQ(r.read("dir/b.bin"), big);
  EXPECT_EQ(r.read("empty"), "");
  EXPECT_EQ(r.read("empty_deflated"), "");
  EXPECT_TRUE(r.contains("a.txt"));
  EXPECT_FALSE(r.contains("missing"));
}

TEST(Zip, MissingEntryNamesArchiveAndEntry) {
  sage::format::ZipWriter w;
  w.add("x", "1");
  sage::format::ZipReader r(w.finish(), "arch.zip");
  try {
    r.read("nope");
    FAIL() << "expected an error";
  } catch (const sage::Error& e) {
    EXPECT_NE(std::string(e.what()).find("arch.zip[nope]"), std::string::npos) << e.what();
  }
}

TEST(Zip, PythonReadsWhatWeWrite) {
  SKIP_WITHOUT_PYTHON();
  TempDir dir;
  sage::format::ZipWriter w;
  w.add("s.txt", "stored entry");
  w.add("d.txt", std::string(5000, 'z') + "tail", true);
  w.write(dir.file("out.zip"));
  EXPECT_EQ(sage::test::run_python("import zipfile\n"
                                   "z = zipfile.ZipFile(r'" +
                                   dir.file("out.zip") +
                                   "')\n"
                                   "assert z.testzip() is None\n"
                                   "assert z.read('s.txt') == b'stored entry'\n"
                                   "assert z.read('d.txt') == b'z' * 5000 + b'tail'\n"
                                   "assert z.getinfo('d.txt').compress_type == zipfile.ZIP_DEFLATED\n"),
            0);
}

TEST(Zip, ReadsPythonZipWithExtraFieldsAndComment) {
  SKIP_WITHOUT_PYTHON();
  TempDir dir;
  std::string path = dir.file("py.zip");
  ASSERT_EQ(sage::test::run_python(
                "import zipfile\n"
                "with zipfile.ZipFile(r'" +
                path +
                "', 'w') as z:\n"
                "    with z.open('z64.bin', 'w', force_zip64=True) as f: f.write(bytes(range(256)) * 4)\n"
                "    i = zipfile.ZipInfo('extra.txt'); i.extra = b'\\xfe\\xca\\x04\\x00abcd'\n"
                "    z.writestr(i, 'with extra')\n"
                "    z.writestr('def.txt', 'q' * 3000, compress_type=zipfile.ZIP_DEFLATED)\n"
                "    z.comment = b'archive comment'\n"),
            0);
  sage::format::ZipReader r(path);
  std::string expected;
  for (int k = 0; k < 4; ++k)
    for (int i = 0; i < 256; ++i) expected.push_back(char(i));
  EXPECT_EQ(r.read("z64.bin"), expected);
  EXPECT_EQ(r.read("extra.txt"), "with extra");
  EXPECT_EQ(r.read("def.txt"), std::string(3000, 'q'));
}

TEST(Zip, ReadsZip64CentralDirectory) {
  SKIP_WITHOUT_PYTHON();
  TempDir dir;
  std::string path = dir.file("z64.zip");
  // Hand-made ZIP64 archive (as writers produce for > 4 GiB): saturated sizes and offset in the
  // central directory, the real values in the ZIP64 extra field, ZIP64 end records, and 5 bytes
  // of prefix so that a misread offset shows.
  ASSERT_EQ(
      sage::test::run_python(
          "import struct, zlib, zipfile\n"
          "data = b'zip64 payload ' * 10; name = b'big.bin'; crc = zlib.crc32(data); pre = b'#####'\n"
          "lx = struct.pack('<HHQQ', 1, 16, len(data), len(data))\n"
          "local = struct.pack('<IHHHHHIIIHH', 0x04034b50, 45, 0, 0, 0, 0x21, crc, 0xffffffff, 0xffffffff, "
          "len(name), len(lx)) + name + lx + data\n"
          "cx = struct.pack('<HHQQQ', 1, 24, len(data), len(data), len(pre))\n"
          "central = struct.pack('<IHHHHHHIIIHHHHHII', 0x02014b50, 45, 45, 0, 0, 0, 0x21, crc, 0xffffffff, "
          "0xffffffff, len(name), len(cx), 0, 0, 0, 0, 0xffffffff) + name + cx\n"
          "off = len(pre) + len(local)\n"
          "end64 = struct.pack('<IQHHIIQQQQ', 0x06064b50, 44, 45, 45, 0, 0, 1, 1, len(central), off)\n"
          "loc = struct.pack('<IIQI', 0x07064b50, 0, off + len(central), 1)\n"
          "end = struct.pack('<IHHHHIIH', 0x06054b50, 0, 0, 0xffff, 0xffff, 0xffffffff, 0xffffffff, 0)\n"
          "open(r'" +
          path +
          "', 'wb').write(pre + local + central + end64 + loc + end)\n"
          "assert zipfile.ZipFile(r'" +
          path + "').read('big.bin') == data\n"),
      0);
  sage::format::ZipReader r(path);
  ASSERT_EQ(r.names(), std::vector<std::string>{"big.bin"});
  std::string expected;
  for (int i = 0; i < 10; ++i) expected += "zip64 payload ";
  EXPECT_EQ(r.read("big.bin"), expected);
}

TEST(Zip, LocalExtraFieldMayDifferFromCentral) {
  // torch.save pads the local header's extra field so that the data starts 64-byte aligned;
  // the central directory carries no such field.
  const std::string name = "archive/data/0";
  sage::format::ZipWriter w;
  w.add(name, "0123456789");
  std::string bytes = w.finish();
  const size_t pad = 64 - (30 + name.size() + 4) % 64;
  std::string extra = "FB";
  extra += char(pad & 0xff);
  extra += char(pad >> 8);
  extra += std::string(pad, 'Z');
  bytes[28] = char(extra.size());
  bytes.insert(30 + name.size(), extra);
  const size_t end = bytes.size() - 22, dir_offset_at = end + 16;  // shift the directory offset
  uint32_t dir_offset = 0;
  std::memcpy(&dir_offset, &bytes[dir_offset_at], 4);
  dir_offset += uint32_t(extra.size());
  std::memcpy(&bytes[dir_offset_at], &dir_offset, 4);
  ASSERT_EQ((30 + name.size() + extra.size()) % 64, 0u);
  sage::format::ZipReader r(bytes, "torch-like.pt");
  EXPECT_EQ(r.read(name), "0123456789");
}

TEST(Zip, CrcMismatchIsDetected) {
  sage::format::ZipWriter w;
  w.add("f", "some stored content");
  std::string bytes = w.finish();
  size_t at = bytes.find("some stored");
  bytes[at] = 'S';
  sage::format::ZipReader r(bytes, "bad.zip");
  EXPECT_THROW(r.read("f"), sage::Error);
}

// A small archive whose entry claims more than any array holds (the npz bomb: 2 MB holding a
// 2 GB array) fails before inflating, naming the entry and the limit.
TEST(Zip, EntriesLargerThanTheLimitFailAtOnce) {
  sage::format::ZipWriter w;
  w.add("big.npy", std::string(4096, '\0'), true);
  std::string bytes = w.finish();
  // The uncompressed size in the central directory entry: 24 bytes after its signature.
  const size_t central = bytes.find("PK\x01\x02");
  ASSERT_NE(central, std::string::npos);
  const uint32_t claimed = uint32_t(sage::kMaxZipEntryBytes + 1);
  std::memcpy(&bytes[central + 24], &claimed, 4);
  sage::format::ZipReader r(bytes, "bomb.npz");
  std::string message;
  try {
    r.read("big.npy");
  } catch (const sage::Error& e) {
    message = e.what();
  }
  EXPECT_EQ(message,
            "bomb.npz[big.npy]: entry of 536870913 bytes is larger than 512 MiB (the most "
            "any array of this project holds)");
}

// Files are read whole only up to the limit; the size is checked before reading.
TEST(Zip, FilesLargerThanTheLimitAreNotRead) {
  TempDir dir;
  const auto path = dir.file("huge.npz");
  sage::test::write_bytes(path, "PK");
  std::filesystem::resize_file(path, sage::kMaxFileBytes + 1);  // sparse: no disk used
  std::string message;
  try {
    sage::format::ZipReader r(path);
  } catch (const sage::Error& e) {
    message = e.what();
  }
  EXPECT_EQ(message, path +
                         ": file of 1073741825 bytes is larger than 1024 MiB (the most any input "
                         "of this project holds)");
}

// A temporary left by a killed writer is removed; one of a running writer, and other files, stay.
TEST(Files, StaleTemporariesOfDeadWritersAreRemoved) {
  TempDir dir;
  const std::string dead = dir.file("ckpt.pt.tmp999999999-7");  // beyond any pid_max
  const std::string alive = dir.file("ckpt.pt.tmp" + std::to_string(getpid()) + "-8");
  const std::string other = dir.file("notes.tmp");
  for (const auto& path : {dead, alive, other}) sage::test::write_bytes(path, "x");
  sage::write_file_atomic(dir.file("ckpt.pt"), "weights");
  EXPECT_EQ(sage::remove_stale_temporaries(dir.path()), 1);
  EXPECT_FALSE(std::filesystem::exists(dead));
  EXPECT_TRUE(std::filesystem::exists(alive));
  EXPECT_TRUE(std::filesystem::exists(other));
  EXPECT_EQ(sage::test::read_bytes(dir.file("ckpt.pt")), "weights");
}

TEST(Zip, CorruptArchivesOnlyThrowSageError) {
  sage::format::ZipWriter w;
  w.add("one", pseudo_random_bytes(3000, 2), true);
  w.add("two", "stored");
  const std::string good = w.finish();
  std::mt19937 rng(1234);
  int errors = 0;
  for (int trial = 0; trial < 400; ++trial) {
    std::string bytes = good;
    if (trial % 2 == 0) {
      bytes.resize(rng() % bytes.size());
    } else {
      for (int k = 0, n = 1 + rng() % 4; k < n; ++k) bytes[rng() % bytes.size()] ^= char(1 + rng() % 255);
    }
    try {
      sage::format::ZipReader r(bytes, "fuzz.zip");
      for (const auto& n : r.names()) r.read(n);
    } catch (const sage::Error&) {
      ++errors;
    }
  }
  EXPECT_GT(errors, 200);  // every truncation fails; most flips are caught by the CRC
}

}  // namespace
