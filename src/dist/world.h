#pragma once
// Where this process stands in a data-parallel run: the torchrun environment (RANK, WORLD_SIZE,
// LOCAL_RANK, LOCAL_WORLD_SIZE, MASTER_ADDR, MASTER_PORT), which torchrun, Slurm's srun (with
// the variables exported) or `sage train --nproc N` set for every process.
#include <optional>
#include <string>
#include <vector>

namespace sage::dist {

struct World {
  int rank = 0;
  int size = 1;
  int local_rank = 0;
  int local_size = 1;  // ranks on this machine
  std::string master_addr = "127.0.0.1";
  int master_port = 0;
};

// The world the environment describes; nullopt when WORLD_SIZE is unset (one process). Fails,
// naming the variable, on a value that is no number or out of range (WORLD_SIZE 0, RANK not
// below WORLD_SIZE, a port outside 1..65535, MASTER_PORT missing).
std::optional<World> world_from_environment();

// Intra-op threads for one rank: the machine's cores shared by the ranks on it.
int threads_per_rank(const World& world);

// A TCP port on 127.0.0.1 that nothing listens on now (bound to port 0, then released).
int free_port();

// Runs `command` (argv[0] a program path) as `nproc` local ranks of one world on 127.0.0.1 at a
// free port, each with the torchrun variables set, and waits for them. A rank that fails makes
// the others stop within `timeout_seconds` (they name it; one still running then is killed).
// Returns 0 when every rank succeeded, else the first failure's exit code (128 + signal for a
// rank killed by a signal), after naming it on stderr.
int run_local_ranks(int nproc, const std::vector<std::string>& command, double timeout_seconds);

}  // namespace sage::dist
