#pragma once
// Sizes no real input reaches (the largest real files are the released checkpoint, 550 MB, and
// BVH takes of a few MB). Every reader checks them before it allocates, so a corrupt or hostile
// file fails at once with the limit named instead of exhausting time and memory.
#include <cstdint>
#include <string>

namespace sage {

inline constexpr uint64_t kMiB = uint64_t(1) << 20;
// A file read whole into memory (archives, checkpoints, text).
inline constexpr uint64_t kMaxFileBytes = 1024 * kMiB;
// What one gzip stream may inflate to (BVH, CSV and JSON text: hours of motion).
inline constexpr uint64_t kMaxInflatedBytes = 128 * kMiB;
// One zip entry once inflated (an npy array, a model tensor, a checkpoint storage).
inline constexpr uint64_t kMaxZipEntryBytes = 512 * kMiB;
// BVH frames x channels (16 M values: 25 minutes of a 180-channel skeleton at 60 fps).
inline constexpr uint64_t kMaxBvhValues = uint64_t(16) << 20;
// A tracked or motion position farther from the origin is an input error (other units,
// uninitialised memory): recordings, sparse inputs, sequences and the tracker refuse it.
inline constexpr double kMaxPositionMetres = 1e4;

// "512 MiB" for messages.
std::string format_bytes(uint64_t bytes);
// A number as messages print a limit or a refused value (printf's %g: "0.5", "1e+308").
std::string format_number(double value);

}  // namespace sage
