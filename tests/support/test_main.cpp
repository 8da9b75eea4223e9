// Shared test entry point: deterministic threads and seeds for every suite.
#include <gtest/gtest.h>
#include <torch/torch.h>

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  torch::manual_seed(0);
  at::set_num_threads(2);
  return RUN_ALL_TESTS();
}
