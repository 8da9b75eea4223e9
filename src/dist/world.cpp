#include "dist/world.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <thread>

#include "sage/error.h"

namespace sage::dist {

namespace {

const char* env(const char* name) {
  const char* value = std::getenv(name);
  return value && *value ? value : nullptr;
}

// A whole non-negative decimal number in [low, high], else fails naming the variable.
int env_int(const char* name, int low, int high, const std::string& range) {
  const char* text = env(name);
  if (!text) fail(name, "is not set (needed with WORLD_SIZE)");
  const std::string value = text;
  if (value.size() > 9 || value.find_first_not_of("0123456789") != std::string::npos)
    fail(name, "'" + value + "' is not a whole number");
  const int n = std::stoi(value);
  if (n < low || n > high) fail(name, std::to_string(n) + " is out of range: expected " + range);
  return n;
}

}  // namespace

std::optional<World> world_from_environment() {
  if (!env("WORLD_SIZE")) return std::nullopt;
  World world;
  world.size = env_int("WORLD_SIZE", 1, 1 << 20, "at least 1");
  world.rank = env_int("RANK", 0, world.size - 1, "0 to WORLD_SIZE-1 = " + std::to_string(world.size - 1));
  world.local_size =
      env("LOCAL_WORLD_SIZE") ? env_int("LOCAL_WORLD_SIZE", 1, world.size, "1 to WORLD_SIZE") : 1;
  world.local_rank = env("LOCAL_RANK")
                         ? env_int("LOCAL_RANK", 0, world.local_size - 1,
                                   "0 to LOCAL_WORLD_SIZE-1 = " + std::to_string(world.local_size - 1))
                         : 0;
  if (const char* addr = env("MASTER_ADDR")) world.master_addr = addr;
  world.master_port = env_int("MASTER_PORT", 1, 65535, "1 to 65535");
  return world;
}

int threads_per_rank(const World& world) {
  const int cores = int(std::max(1u, std::thread::hardware_concurrency()));
  return std::max(1, cores / std::max(1, world.local_size));
}

int free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) fail("free port", std::string("no socket: ") + std::strerror(errno));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  socklen_t length = sizeof addr;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &length) != 0) {
    const std::string why = std::strerror(errno);
    ::close(fd);
    fail("free port", "cannot bind 127.0.0.1: " + why);
  }
  ::close(fd);
  return ntohs(addr.sin_port);
}

int run_local_ranks(int nproc, const std::vector<std::string>& command, double timeout_seconds) {
  if (nproc < 1) fail("--nproc", std::to_string(nproc) + " is out of range: expected at least 1");
  if (command.empty()) fail("--nproc", "no command to run");
  const std::string port = std::to_string(free_port());
  std::vector<pid_t> pids;
  for (int rank = 0; rank < nproc; ++rank) {
    const pid_t pid = ::fork();
    if (pid < 0)
      fail("--nproc", std::string("cannot start rank ") + std::to_string(rank) + ": " + std::strerror(errno));
    if (pid == 0) {
      const std::string r = std::to_string(rank), n = std::to_string(nproc);
      ::setenv("RANK", r.c_str(), 1);
      ::setenv("LOCAL_RANK", r.c_str(), 1);
      ::setenv("WORLD_SIZE", n.c_str(), 1);
      ::setenv("LOCAL_WORLD_SIZE", n.c_str(), 1);
      ::setenv("MASTER_ADDR", "127.0.0.1", 1);
      ::setenv("MASTER_PORT", port.c_str(), 1);
      std::vector<char*> argv;
      for (const auto& arg : command) argv.push_back(const_cast<char*>(arg.c_str()));
      argv.push_back(nullptr);
      ::execv(argv[0], argv.data());
      std::fprintf(stderr, "sage: error: --nproc: cannot run %s: %s\n", argv[0], std::strerror(errno));
      ::_exit(127);
    }
    pids.push_back(pid);
  }
  // Ctrl-C reaches every rank (one process group): each saves its checkpoint; the launcher waits.
  struct sigaction ignore {
  }, previous{};
  ignore.sa_handler = SIG_IGN;
  ::sigaction(SIGINT, &ignore, &previous);
  int result = 0, running = nproc;
  std::optional<std::chrono::steady_clock::time_point> deadline;
  while (running > 0) {
    int status = 0;
    const pid_t pid = ::waitpid(-1, &status, deadline ? WNOHANG : 0);
    if (pid < 0 && errno == EINTR) continue;
    if (pid < 0) break;
    if (pid == 0) {
      if (std::chrono::steady_clock::now() > *deadline) {
        for (size_t rank = 0; rank < pids.size(); ++rank)
          if (pids[rank] > 0) {
            std::fprintf(stderr, "sage: rank %zu still runs %g s after a rank failed: stopping it\n", rank,
                         timeout_seconds);
            ::kill(pids[rank], SIGKILL);
          }
        deadline = std::chrono::steady_clock::now() + std::chrono::hours(1);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      continue;
    }
    const auto it = std::find(pids.begin(), pids.end(), pid);
    if (it == pids.end()) continue;
    const size_t rank = size_t(it - pids.begin());
    *it = -1;
    --running;
    const int code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    if (code == 0 || result != 0) continue;
    result = code;
    if (code != 130) {  // 130: stopped with a checkpoint (Ctrl-C, --stop-after-steps), as the others do
      if (WIFSIGNALED(status))
        std::fprintf(stderr, "sage: error: rank %zu was killed by signal %d (%s)\n", rank, WTERMSIG(status),
                     strsignal(WTERMSIG(status)));
      else
        std::fprintf(stderr, "sage: error: rank %zu failed (exit code %d)\n", rank, code);
    }
    deadline =
        std::chrono::steady_clock::now() + std::chrono::milliseconds(int64_t(timeout_seconds * 1000.0));
  }
  ::sigaction(SIGINT, &previous, nullptr);
  return result;
}

}  // namespace sage::dist
