// write_file_atomic and special files: a FIFO or a link to one is written to, never replaced;
// a link to a file stays a link; the temporary is created exclusively, never through a link.
#include <gtest/gtest.h>

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>

#include "core/files.h"
#include "sage/error.h"
#include "test_util.h"

namespace {

namespace fs = std::filesystem;
using sage::test::TempDir;

TEST(Files, FifosAndLinksToThemAreWrittenToNotReplaced) {
  TempDir dir;
  const std::string fifo = dir.file("pipe"), link = dir.file("out.json");
  ASSERT_EQ(mkfifo(fifo.c_str(), 0600), 0);
  fs::create_symlink(fifo, link);
  for (const auto& path : {fifo, link}) {
    // A reader that never blocks: the writer's open finds it, and a replaced FIFO reads empty.
    const int reader = open(fifo.c_str(), O_RDONLY | O_NONBLOCK);
    ASSERT_GE(reader, 0);
    sage::write_file_atomic(path, "{\"a\": 1}\n");
    char buf[64];
    const ssize_t n = read(reader, buf, sizeof buf);
    close(reader);
    EXPECT_EQ(std::string(buf, size_t(std::max<ssize_t>(n, 0))), "{\"a\": 1}\n");
    EXPECT_TRUE(fs::is_fifo(fs::symlink_status(fifo)));
  }
  EXPECT_TRUE(fs::is_symlink(fs::symlink_status(link)));
  EXPECT_EQ(std::distance(fs::directory_iterator(dir.path()), fs::directory_iterator()), 2);
}

TEST(Files, ALinkToAFileStaysALink) {
  TempDir dir;
  const std::string target = dir.file("report.json"), link = dir.file("latest.json");
  sage::test::write_bytes(target, "old");
  fs::create_symlink(target, link);
  sage::write_file_atomic(link, "new");
  EXPECT_TRUE(fs::is_symlink(fs::symlink_status(link)));
  EXPECT_EQ(sage::test::read_bytes(target), "new");
  EXPECT_EQ(sage::test::error_of([&] { sage::write_file_atomic(dir.path(), "x"); }),
            dir.path() + ": is a directory, expected a file");
}

// A link planted at the temporary's name is not followed: the write fails and what the link
// leads to is untouched.
TEST(Files, TheTemporaryIsCreatedExclusively) {
  TempDir dir;
  const std::string victim = dir.file("victim"), out = dir.file("out.bvh"), tmp = out + ".tmp1-2";
  sage::test::write_bytes(victim, "precious");
  fs::create_symlink(victim, tmp);
  EXPECT_EQ(sage::test::error_of([&] { sage::write_file_through(out, tmp, "motion"); }),
            out + ": cannot create the temporary file " + tmp + ": File exists");
  EXPECT_EQ(sage::test::read_bytes(victim), "precious");
  EXPECT_FALSE(fs::exists(out));
}

}  // namespace
