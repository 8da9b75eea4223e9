// sage inspect -i FILE: a short human-readable summary of a motion or array file.
// Each file kind is a (sniff, print) pair tried in order; adding a kind is one entry in kinds().
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <sstream>

#include "command.h"
#include "core/files.h"
#include "io/bvh.h"
#include "io/model_file.h"
#include "format/npy_format.h"
#include "io/npy.h"
#include "model/model_loading.h"
#include "model/state_dict.h"
#include "sage/error.h"

namespace {

// What a sniffer sees: the path and the first bytes of the (gunzipped) content.
struct Sniff {
  std::string path;
  std::string head;
  bool starts_with(const char* magic, size_t n) const { return head.compare(0, n, magic, n) == 0; }
};

struct FileKind {
  const char* name;
  std::function<bool(const Sniff&)> matches;
  std::function<void(const std::string& path)> print;
};

std::string format_number(double v) {
  std::ostringstream ss;
  ss.precision(6);
  ss << v;
  return ss.str();
}

// Text from a file as the terminal may show it: control characters (escape sequences among
// them, C1 ones too) and bytes that are no UTF-8 become \xNN; other UTF-8 stays as it is.
std::string printable(const std::string& s) {
  std::string out;
  for (size_t i = 0; i < s.size();) {
    const auto c = static_cast<unsigned char>(s[i]);
    const size_t n = c < 0x80 ? 1 : (c >> 5) == 6 ? 2 : (c >> 4) == 14 ? 3 : (c >> 3) == 30 ? 4 : 0;
    bool ok = n > 0 && i + n <= s.size();
    for (size_t k = 1; ok && k < n; ++k) ok = (static_cast<unsigned char>(s[i + k]) & 0xc0) == 0x80;
    if (n == 1) ok = c >= 0x20 && c != 0x7f;
    if (ok && n == 2 && c == 0xc2 && static_cast<unsigned char>(s[i + 1]) < 0xa0) ok = false;  // U+0080-9F
    if (!ok) {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      out += hex;
      ++i;
      continue;
    }
    out.append(s, i, n);
    i += n;
  }
  return out;
}

std::string quoted(const std::string& s) {
  constexpr size_t kMaxShown = 60;
  return "'" + printable(s.size() > kMaxShown ? s.substr(0, kMaxShown) + "..." : s) + "'";
}

// One line per array: name, dtype, shape, then value (scalars, strings) or min/max/mean.
std::string describe_array(const sage::io::NpyValue& v) {
  if (v.is_string()) {
    if (v.shape.empty()) return quoted(v.strings.empty() ? "" : v.strings[0]);
    std::string s = "[";
    constexpr size_t kMaxItems = 4;
    for (size_t i = 0; i < std::min(v.strings.size(), kMaxItems); ++i)
      s += (i ? ", " : "") + quoted(v.strings[i]);
    if (v.strings.size() > kMaxItems) s += ", ...";
    return s + "] (" + std::to_string(v.strings.size()) + " strings)";
  }
  at::Tensor t = v.tensor;
  if (t.numel() == 0) return "empty";
  if (t.scalar_type() == at::kBool) {
    int64_t n = t.sum().item<int64_t>();
    return t.dim() == 0 ? (n ? "True" : "False")
                        : std::to_string(n) + " of " + std::to_string(t.numel()) + " true";
  }
  if (t.dim() == 0) return format_number(t.to(at::kDouble).item<double>());
  // In chunks, so that the summary needs no more memory than the array itself holds.
  constexpr int64_t kChunk = int64_t(1) << 20;
  const at::Tensor flat = t.contiguous().view(-1);
  double lowest = INFINITY, highest = -INFINITY, sum = 0;
  int64_t finite_count = 0;
  for (int64_t start = 0; start < flat.numel(); start += kChunk) {
    const at::Tensor d = flat.slice(0, start, std::min(start + kChunk, flat.numel())).to(at::kDouble);
    const at::Tensor values = d.masked_select(d.isfinite());
    if (values.numel() == 0) continue;
    finite_count += values.numel();
    lowest = std::min(lowest, values.min().item<double>());
    highest = std::max(highest, values.max().item<double>());
    sum += values.sum().item<double>();
  }
  const int64_t non_finite = flat.numel() - finite_count;
  std::string note = non_finite ? "  (" + std::to_string(non_finite) + " NaN/inf, left out)" : "";
  if (finite_count == 0) return "no finite values" + note;
  return "min " + format_number(lowest) + "  max " + format_number(highest) + "  mean " +
         format_number(sum / double(finite_count)) + note;
}

void print_arrays(const std::string& title, const sage::io::NpzArchive& arrays) {
  std::printf("%s\n", title.c_str());
  size_t name_width = 0, dtype_width = 0, shape_width = 0;
  for (const auto& [name, v] : arrays) {
    name_width = std::max(name_width, printable(name).size());
    dtype_width = std::max(dtype_width, v.dtype.size());
    shape_width = std::max(shape_width, sage::format::npy_shape_text(v.shape).size());
  }
  for (const auto& [name, v] : arrays)
    std::printf("  %-*s  %-*s  %-*s  %s\n", int(name_width), printable(name).c_str(), int(dtype_width),
                v.dtype.c_str(), int(shape_width), sage::format::npy_shape_text(v.shape).c_str(),
                describe_array(v).c_str());
}

void print_bvh(const std::string& path) {
  sage::io::BvhMotion motion = sage::io::read_bvh(path);
  std::printf("%s: BVH motion\n", path.c_str());
  std::string names;
  for (const auto& j : motion.joints) names += (names.empty() ? "" : ", ") + printable(j.name);
  std::printf("  joints    %zu: %s\n", motion.joints.size(), names.c_str());
  std::printf("  channels  %d\n", motion.num_channels());
  std::printf("  frames    %d\n", motion.num_frames());
  std::printf("  fps       %s (frame time %s s)\n", format_number(motion.fps()).c_str(),
              format_number(motion.frame_time).c_str());
  std::printf("  duration  %s s\n", format_number(motion.num_frames() * motion.frame_time).c_str());
}

// Builds the model of the file's configuration (which also checks every tensor) to tell
// parameters from buffers, as PyTorch counts them.
void print_model_file(const std::string& path) {
  sage::io::ModelFile file = sage::io::load_model_file(path);
  sage::model::SageModel model = sage::model::sage_model_from_file(file, torch::kCPU, path);
  std::printf("%s: sage model file (format version %lld), %zu tensors\n", path.c_str(),
              static_cast<long long>(sage::format::kModelFormatVersion), file.tensors.size());
  auto config = nlohmann::json::parse(file.config_json);
  std::printf("  config  %s\n", config.value("name", std::string("(unnamed)")).c_str());
  std::printf("          %s\n", config.value("model", nlohmann::json::object()).dump().c_str());
  std::printf("  meta    %s\n", file.meta_json.c_str());
  auto numel = [](const std::vector<torch::Tensor>& tensors) {
    int64_t n = 0;
    for (const auto& t : tensors) n += t.numel();
    return n;
  };
  std::printf("  %-16s %8s %12s %10s\n", "module", "tensors", "parameters", "buffers");
  int64_t total = 0, total_buffers = 0;
  for (const auto& child : model->named_children()) {
    int64_t params = numel(child.value()->parameters()), buffers = numel(child.value()->buffers());
    total += params;
    total_buffers += buffers;
    std::printf("  %-16s %8zu %12lld %10lld\n", child.key().c_str(),
                sage::model::named_state(*child.value()).size(), static_cast<long long>(params),
                static_cast<long long>(buffers));
  }
  std::printf("  %-16s %8zu %12lld %10lld\n", "total", file.tensors.size(), static_cast<long long>(total),
              static_cast<long long>(total_buffers));
}

// In order: the first kind whose sniffer matches prints the file.
const std::vector<FileKind>& kinds() {
  static const std::vector<FileKind> all = {
      {"BVH",
       [](const Sniff& s) {
         size_t start = s.head.find_first_not_of(" \t\r\n\xef\xbb\xbf");  // BOM, blank lines
         return start != std::string::npos && s.head.compare(start, 9, "HIERARCHY") == 0;
       },
       print_bvh},
      // Before npz: a model file is an npz whose first entry is format.npy.
      {"sage model",
       [](const Sniff& s) {
         return s.starts_with("PK\x03\x04", 4) && s.head.size() >= 40 &&
                s.head.compare(30, 10, "format.npy") == 0;
       },
       print_model_file},
      {"npz", [](const Sniff& s) { return s.starts_with("PK\x03\x04", 4) || s.starts_with("PK\x05\x06", 4); },
       [](const std::string& path) {
         auto arrays = sage::io::read_npz(path);
         print_arrays(path + ": npz archive, " + std::to_string(arrays.size()) + " arrays", arrays);
       }},
      {"npy", [](const Sniff& s) { return s.starts_with("\x93NUMPY", 6); },
       [](const std::string& path) {
         print_arrays(path + ": npy array", {{"(array)", sage::io::read_npy(path)}});
       }},
  };
  return all;
}

Sniff sniff(const std::string& path) {
  sage::require_regular_file(path);
  constexpr size_t kHeadSize = 512;
  std::ifstream in(path, std::ios::binary);
  if (!in) sage::fail(path, "cannot open for reading");
  std::string head(kHeadSize, '\0');
  in.read(head.data(), kHeadSize);
  head.resize(size_t(in.gcount()));
  if (sage::is_gzip(head)) head = sage::gunzip_head(path, kHeadSize);
  return {path, head};
}

void inspect(const std::string& path) {
  Sniff s = sniff(path);
  std::string known;
  for (const auto& kind : kinds()) {
    if (kind.matches(s)) {
      kind.print(path);
      return;
    }
    known += (known.empty() ? "" : ", ") + std::string(kind.name);
  }
  sage::fail(path, "unrecognised file format (expected one of: " + known + ")");
}

sage::cli::CommandRegistrar register_inspect(80, [](CLI::App& app) {
  auto* cmd = app.add_subcommand("inspect", "Summarise a BVH, npz or npy file");
  auto path = std::make_shared<std::string>();
  sage::cli::add_option(cmd, "-i,--input", *path, "The file to summarise", {"file"})->required();
  cmd->callback([path] { inspect(*path); });
});

}  // namespace
