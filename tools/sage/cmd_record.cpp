// sage record: the tracker recording (head and wrist poses) a headset would have given for a
// prepared sequence, as a CSV `sage infer` and the streaming tracker read.
#include <cstdio>

#include "command.h"
#include "core/files.h"
#include "data/sequence.h"
#include "geometry/fk.h"
#include "geometry/rotation.h"
#include "geometry/skeleton.h"
#include "io/recording.h"
#include "sage/error.h"

namespace {

struct RecordArgs {
  std::string sequence, out;
  double start = 0, seconds = 0;
};

sage::cli::CommandRegistrar register_record(35, [](CLI::App& app) {
  auto args = std::make_shared<RecordArgs>();
  auto* cmd = app.add_subcommand(
      "record", "Write the head and wrist poses of a prepared sequence as a tracker recording (CSV)");
  sage::cli::add_option(cmd, "-i,--input", args->sequence, "Prepared sequence (.npz from sage prepare)",
                        {"sequence"})
      ->required();
  sage::cli::add_option(cmd, "-o,--output", args->out, "Recording to write (.csv, docs/recording-format.md)",
                        {"--out"})
      ->required();
  cmd->add_option("--start", args->start, "First second to keep")
      ->check(sage::cli::finite_number() & CLI::NonNegativeNumber);
  cmd->add_option("--seconds", args->seconds, "Seconds to keep (0: to the end)")
      ->check(sage::cli::finite_number() & CLI::NonNegativeNumber);
  cmd->callback([args] {
    sage::require_not_an_input(args->out, {args->sequence}, "--output");
    sage::data::PreparedSequence seq = sage::data::read_sequence(args->sequence);
    const int64_t T = seq.num_frames();
    const int64_t first = int64_t(args->start * seq.fps + 0.5);
    if (first >= T)
      sage::fail(args->sequence, "--start " + std::to_string(args->start) + " s is past its end (" +
                                     std::to_string(double(T) / seq.fps) + " s)");
    int64_t count = T - first;
    if (args->seconds > 0) count = std::min<int64_t>(count, int64_t(args->seconds * seq.fps + 0.5));
    at::Tensor rotations = sage::geo::sixd_to_matrix(
        seq.rotation_local.narrow(0, first, count).to(at::kDouble).view({count, 22, 6}));
    auto fk = sage::geo::forward_kinematics(seq.skeleton, rotations,
                                            seq.trans.narrow(0, first, count).to(at::kDouble));
    at::Tensor observed = at::tensor(
        {sage::geo::smpl::kHead, sage::geo::smpl::kLeftWrist, sage::geo::smpl::kRightWrist}, at::kLong);
    sage::io::write_recording_csv(args->out, fk.global_rotations.index_select(1, observed),
                                  fk.positions.index_select(1, observed), seq.fps);
    std::printf("%s: %lld frames (%.2f s at %.0f fps) from %s\n", args->out.c_str(), (long long)count,
                double(count) / seq.fps, seq.fps, args->sequence.c_str());
  });
});

}  // namespace
