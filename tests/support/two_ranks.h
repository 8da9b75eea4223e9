#pragma once
// Two ranks of a fresh data-parallel world on localhost (Gloo), a thread each, for the tests of
// collectives and of what the training sends through them.
#include <chrono>
#include <functional>
#include <future>

#include "dist/group.h"
#include "dist/world.h"

namespace sage::test {

// `fn(group)` on both ranks; returns when both have, rethrowing either's exception.
inline void on_two_ranks(const std::function<void(dist::Group&)>& fn) {
  const int port = dist::free_port();
  auto rank = [&](int r) {
    dist::World world;
    world.rank = r;
    world.size = 2;
    world.master_port = port;
    dist::Group group(world, "cpu", std::chrono::seconds(20));
    fn(group);
  };
  auto other = std::async(std::launch::async, rank, 1);
  rank(0);
  other.get();
}

}  // namespace sage::test
