// torch.save archives (the released checkpoints): zip, pickle opcodes, storages and views.
#include "fuzz_target.h"
#include "io/torch_checkpoint.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return sage::fuzz::refuse_only_with_sage_errors(
      [&] { sage::io::parse_torch_checkpoint(sage::fuzz::bytes_of(data, size), "fuzz.pt"); });
}
