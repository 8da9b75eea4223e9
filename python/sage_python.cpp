// The `sage` Python module: whole-sequence inference, the streaming tracker and the evaluation
// metrics, with numpy arrays in and out and the project's errors as Python exceptions.
//
// Conventions as everywhere in the project: metres, SMPL joint order (sage.joint_names),
// quaternions (x, y, z, w); sequence outputs in the AMASS world (z-up), the tracker's in the
// world chosen at creation.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <torch/torch.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "core/files.h"
#include "core/limits.h"
#include "data/sequence.h"
#include "engine/backend.h"
#include "engine/config.h"
#include "engine/world.h"
#include "eval/evaluate.h"
#include "eval/export.h"
#include "eval/inference.h"
#include "geometry/skeleton.h"
#include "geometry/t_pose.h"
#include "model/torch_runtime.h"
#include "sage/error.h"
#include "sage/tracker.h"

namespace py = pybind11;
namespace fs = std::filesystem;

namespace {

// The most frames one array may hold: two hours at 60 fps. Past it the copies and the outputs
// (some 3 KB a frame) would exhaust memory and fail with an allocator's message instead.
constexpr int64_t kMaxFrames = int64_t(2) * 60 * 60 * 60;
// As the CLI's --init-noise-sigma and the tracker check it.
using sage::engine::kMaxInitNoiseSigma;

// A missing input file: raised as sage.MissingFileError, a sage.FileError that is also a
// FileNotFoundError with errno and filename, as Python's own file functions raise.
struct MissingFile {
  std::string path;
};

// `path` (str or os.PathLike) as a string; a missing file raises MissingFile before a reader
// turns it into a message.
std::string existing(const fs::path& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw MissingFile{path.string()};
  return path.string();
}

// An optional path argument (None or "" for none), which must exist when given.
std::string existing_or_empty(const std::optional<fs::path>& path) {
  return path && !path->empty() ? existing(*path) : std::string();
}

// A copy of a CPU tensor as a numpy array of the same shape (float32 or float64).
py::array to_numpy(const at::Tensor& tensor) {
  const at::Tensor t = tensor.detach().to(at::kCPU).contiguous();
  std::vector<py::ssize_t> shape(t.sizes().begin(), t.sizes().end());
  if (t.scalar_type() == at::kFloat) {
    py::array_t<float> out(shape);
    std::memcpy(out.mutable_data(), t.data_ptr<float>(), sizeof(float) * size_t(t.numel()));
    return std::move(out);
  }
  const at::Tensor d = t.to(at::kDouble);
  py::array_t<double> out(shape);
  std::memcpy(out.mutable_data(), d.data_ptr<double>(), sizeof(double) * size_t(d.numel()));
  return std::move(out);
}

// An array of frames (numpy, any real dtype, or nested sequences) as a float32 tensor of its
// shape, copied; refused past kMaxFrames before the copy.
at::Tensor float_tensor(const py::object& object, const std::string& what) {
  const py::array array = py::array::ensure(object);  // a numpy array as it is, no copy
  if (array && array.ndim() >= 1 && array.shape(0) > kMaxFrames)
    sage::fail(what, std::to_string(array.shape(0)) + " frames is more than the " +
                         std::to_string(kMaxFrames) +
                         " (two hours at 60 fps) one call takes; pass the input in pieces");
  const auto values = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(array);
  if (!values) sage::fail(what, "expected an array of numbers");
  std::vector<int64_t> shape(values.shape(), values.shape() + values.ndim());
  return torch::from_blob(const_cast<float*>(values.data()), shape, torch::kFloat).clone();
}

// A tracked pose from 7 numbers: px, py, pz, qx, qy, qz, qw.
using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

sage::TrackedPose pose_of(const FloatArray& v, bool valid, const char* name) {
  if (v.size() != 7) sage::fail(name, "expected 7 numbers (px, py, pz, qx, qy, qz, qw)");
  sage::TrackedPose pose;
  for (int k = 0; k < 3; ++k) pose.position[size_t(k)] = v.data()[k];
  for (int k = 0; k < 4; ++k) pose.rotation[size_t(k)] = v.data()[3 + k];
  pose.valid = valid;
  return pose;
}

// A whole-sequence prediction: the model's 6D output, and the body it places on its skeleton.
struct Prediction {
  py::array rotation_6d;       // (T,132) float32, as the model gives it (after IK when locked)
  py::object local_rotations;  // (T,22,3,3) float64, or None without a skeleton
  py::object joint_positions;  // (T,22,3) float64, AMASS world (z-up), metres, or None
  py::object trans;            // (T,3) SMPL root translation, or None
  double fps = 60;
  std::vector<int64_t> segment_starts;
  bool locked = false;       // hands and head locked to the tracked poses (IK)
  bool feet_locked = false;  // planted feet held, no foot under the floor (the foot lock)
  std::vector<std::string> warnings;
};

class Model {
 public:
  Model(const fs::path& path, const std::string& device)
      : model_(existing(path), sage::parse_device(device, "device=")) {}

  Prediction infer(const py::object& input, const std::string& frame, bool ik, bool foot_lock,
                   std::optional<bool> refiner, bool smoothing, std::optional<double> init_noise_sigma,
                   uint64_t seed, const std::string& backend, const std::optional<fs::path>& skeleton_file,
                   const std::optional<fs::path>& body_file, const std::optional<fs::path>& output_path) {
    const auto& config = model_.config();
    sage::eval::MotionRequest request;
    request.skeleton = existing_or_empty(skeleton_file);
    request.body = existing_or_empty(body_file);
    request.output = output_path ? output_path->string() : "";
    request.output_option = "output=";
    request.frame = frame;
    request.ik = ik;
    request.foot_lock = foot_lock;
    if (!request.output.empty()) sage::eval::motion_format_for(request.output);  // before any work
    if (init_noise_sigma && !(*init_noise_sigma >= 0 && *init_noise_sigma <= kMaxInitNoiseSigma))
      sage::fail("init_noise_sigma=", "expected a value in [0, " + sage::format_number(kMaxInitNoiseSigma) +
                                          "] (0: deterministic; the paper samples with 0.01), got " +
                                          sage::format_number(*init_noise_sigma));
    const bool is_path = py::isinstance<py::str>(input) || py::isinstance<py::bytes>(input) ||
                         py::hasattr(input, "__fspath__");
    const std::string where = is_path ? existing(input.cast<fs::path>()) : "input=";
    // frame= is checked here, so that its messages name this argument, not the CLI's --world.
    if (!frame.empty()) {
      sage::engine::parse_world(frame, "frame=");
      std::string ext = fs::path(where).extension().string();
      std::transform(ext.begin(), ext.end(), ext.begin(),
                     [](unsigned char c) { return char(std::tolower(c)); });
      if (!is_path || (ext != ".csv" && ext != ".json"))
        sage::fail("frame=", "applies to tracker recordings (.csv, .json), not to " +
                                 (is_path ? where : std::string("an array of sparse features")));
    }
    sage::eval::SparseInput sparse;
    if (!is_path) {
      sparse.sparse = float_tensor(input, where);
      if (sparse.sparse.dim() != 2)
        sage::fail(where, "expected a (T, " + std::to_string(config.sparse_dim()) + ") array, got " +
                              std::to_string(sparse.sparse.dim()) + " dimensions");
      if (const int64_t frame = sage::data::first_bad_frame(sparse.sparse, sage::eval::kMaxSparseFeature);
          frame >= 0)
        sage::fail(where, "frame " + std::to_string(frame) + " holds NaN, Inf or a value beyond 1e4");
      if (sparse.sparse.size(0) < config.window)
        sage::fail(where, "needs at least " + std::to_string(config.window) + " frames, has " +
                              std::to_string(sparse.sparse.size(0)));
      if (sparse.sparse.size(1) == config.sparse_dim())
        sparse.head_positions = sage::eval::head_positions_from_sparse(sparse.sparse);
    }

    request.options.init_noise_sigma = init_noise_sigma;
    request.options.generator = sage::model::make_generator(seed);
    request.options.refine = refiner;
    request.options.smooth = smoothing;
    request.options.backend = backend;
    sage::eval::MotionPrediction prediction;
    {
      py::gil_scoped_release release;
      prediction = is_path ? sage::eval::predict_motion(model_, where, request)
                           : sage::eval::predict_motion(model_, std::move(sparse), where, request);
    }
    Prediction out;
    out.rotation_6d = to_numpy(prediction.rotation_6d.to(at::kFloat));
    out.local_rotations = out.joint_positions = out.trans = py::none();
    if (prediction.placed) {
      const auto& placed = *prediction.placed;
      // Relative to the T-pose of skeleton_offsets(), as every file written holds them.
      const auto t_pose = sage::geo::to_t_pose(*prediction.skeleton, placed.local_rotations);
      out.local_rotations = to_numpy(t_pose.local_rotations);
      out.joint_positions = to_numpy(sage::geo::place_folded_joints(t_pose.pose, placed.positions));
      out.trans = to_numpy(placed.trans);
    }
    out.locked = prediction.locked;
    out.feet_locked = prediction.feet_locked;
    out.fps = prediction.input.fps;
    out.segment_starts = prediction.input.segment_starts;
    out.warnings = prediction.input.warnings;
    return out;
  }

  py::dict config() const { return py::module_::import("json").attr("loads")(model_.config_json()); }
  py::object skeleton_parents() const {
    const auto& skeleton = model_.skeleton();
    return skeleton ? py::cast(skeleton->parents) : py::object(py::none());
  }
  py::object skeleton_offsets() const {
    const auto& skeleton = model_.skeleton();
    if (!skeleton) return py::none();
    const auto rest = at::eye(3, at::kDouble).expand({1, sage::geo::smpl::kNumJoints, 3, 3});
    return to_numpy(sage::geo::to_t_pose(*skeleton, rest).skeleton.offsets);
  }
  const std::string& path() const { return model_.path(); }

 private:
  sage::eval::InferenceModel model_;
};

const char* push_result_name(sage::PushResult result) {
  switch (result) {
    case sage::PushResult::Accepted: return "accepted";
    case sage::PushResult::Buffered: return "buffered";
    case sage::PushResult::IgnoredStale: return "ignored_stale";
    case sage::PushResult::Restarted: return "restarted";
  }
  return "accepted";
}

template <size_t N, size_t M>
py::array_t<float> array_of(const std::array<std::array<float, M>, N>& rows) {
  py::array_t<float> out({py::ssize_t(N), py::ssize_t(M)});
  for (size_t i = 0; i < N; ++i)
    for (size_t k = 0; k < M; ++k) out.mutable_at(i, k) = rows[i][k];
  return out;
}

template <size_t N>
py::array_t<float> array_of(const std::array<float, N>& row) {
  py::array_t<float> out(static_cast<py::ssize_t>(N));
  for (size_t k = 0; k < N; ++k) out.mutable_at(k) = row[k];
  return out;
}

py::dict metrics(const fs::path& sequence_file, const py::object& prediction) {
  const std::string sequence_path = existing(sequence_file);
  const auto sequence = sage::data::read_sequence(sequence_path);
  std::string where;
  at::Tensor values;
  if (py::isinstance<py::str>(prediction) || py::isinstance<py::bytes>(prediction) ||
      py::hasattr(prediction, "__fspath__")) {
    where = existing(prediction.cast<fs::path>());
    values = sage::eval::read_prediction(where);
  } else {
    where = "prediction=";
    values = float_tensor(prediction, where);
  }
  const auto rotations = sage::eval::prediction_to_rotations(values, sequence.num_frames(), where);
  const auto result = sage::eval::evaluate_sequence(sequence, rotations, sequence_path);
  py::dict out;
  for (const auto& field : sage::eval::metric_fields()) out[field.key] = result.*field.value;
  return out;
}

}  // namespace

PYBIND11_MODULE(sage, m) {
  m.doc() = "SAGE: full-body motion from a headset and two hand controllers";
  m.attr("__version__") = SAGE_VERSION;
  m.attr("joint_names") = py::cast(
      std::vector<std::string>(sage::Tracker::joint_names().begin(), sage::Tracker::joint_names().end()));
  m.attr("backends") = py::cast(sage::engine::backend_choices());  // "auto" first
  m.def(
      "available_backends",
      [] {
        std::vector<std::string> names;
        for (sage::engine::Backend b : sage::engine::available_backends())
          names.push_back(sage::engine::backend_name(b));
        return names;
      },
      "the engine's backends this CPU runs, slowest to fastest (\"auto\" takes the last that keeps the "
      "model's weights: never avx512-q7)");

  // sage.Error for bad input; sage.FileError (also an OSError) and sage.ModelVersionError.
  static py::exception<sage::Error> error(m, "Error", PyExc_RuntimeError);
  static py::object file_error = py::reinterpret_steal<py::object>(
      PyErr_NewException("sage.FileError", py::make_tuple(error, py::handle(PyExc_OSError)).ptr(), nullptr));
  static py::object version_error =
      py::reinterpret_steal<py::object>(PyErr_NewException("sage.ModelVersionError", error.ptr(), nullptr));
  static py::object missing_file_error = py::reinterpret_steal<py::object>(
      PyErr_NewException("sage.MissingFileError",
                         py::make_tuple(file_error, py::handle(PyExc_FileNotFoundError)).ptr(), nullptr));
  m.attr("FileError") = file_error;
  m.attr("ModelVersionError") = version_error;
  m.attr("MissingFileError") = missing_file_error;
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const MissingFile& e) {
      // Set by hand: sage.Error's RuntimeError comes before OSError in the class's MRO, so
      // OSError's own reading of (errno, strerror, filename) never runs.
      const py::object error = missing_file_error(ENOENT, std::strerror(ENOENT), e.path);
      error.attr("errno") = ENOENT;
      error.attr("strerror") = std::strerror(ENOENT);
      error.attr("filename") = e.path;
      PyErr_SetObject(missing_file_error.ptr(), error.ptr());
    } catch (const sage::Error& e) {
      PyObject* type = e.kind() == sage::ErrorKind::File           ? file_error.ptr()
                       : e.kind() == sage::ErrorKind::ModelVersion ? version_error.ptr()
                                                                   : error.ptr();
      PyErr_SetString(type, e.what());
    } catch (const c10::Error& e) {
      PyErr_SetString(error.ptr(), e.what_without_backtrace());
    }
  });

  py::class_<Prediction>(m, "Prediction", "A whole-sequence prediction (Model.infer)")
      .def_readonly("rotation_6d", &Prediction::rotation_6d,
                    "(T,132) float32: the model's 6D local rotations, root then 21 joints")
      .def_readonly("local_rotations", &Prediction::local_rotations,
                    "(T,22,3,3) float64 local rotation matrices, SMPL order (None without a skeleton)")
      .def_readonly("joint_positions", &Prediction::joint_positions,
                    "(T,22,3) float64 world joint positions, AMASS world (z-up), metres")
      .def_readonly("trans", &Prediction::trans, "(T,3) SMPL root translation (AMASS-style)")
      .def_readonly("fps", &Prediction::fps,
                    "frames per second of the prediction (the input's: 60 for a recording)")
      .def_readonly("segment_starts", &Prediction::segment_starts,
                    "first frame of each segment (a recording's long gaps restart the history)")
      .def_readonly("locked", &Prediction::locked,
                    "True when hands and head were locked to the tracked poses (IK)")
      .def_readonly("feet_locked", &Prediction::feet_locked,
                    "True when the foot lock held planted feet and kept both above the floor")
      .def_readonly("warnings", &Prediction::warnings,
                    "what reading the input noticed and worked around (a recording's resampling, gaps "
                    "and dropped rows), one sentence each")
      .def("__repr__", [](const Prediction& p) {
        return "<sage.Prediction " + std::to_string(p.rotation_6d.shape(0)) + " frames at " +
               std::to_string(int(p.fps)) + " fps" + (p.locked ? ", IK" : "") + ">";
      });

  py::class_<Model>(m, "Model", "A model file (.sage) loaded for whole-sequence inference")
      .def(py::init<const fs::path&, const std::string&>(), py::arg("path"), py::arg("device") = "cpu",
           "Loads the model file `path` (str or os.PathLike) onto `device` ('cpu', 'cuda' or "
           "'cuda:N'). A missing file raises sage.MissingFileError (a FileNotFoundError); a damaged "
           "one sage.FileError, one of another format version sage.ModelVersionError.")
      .def("infer", &Model::infer, py::arg("input"), py::kw_only(), py::arg("frame") = "",
           py::arg("ik") = true, py::arg("foot_lock") = true, py::arg("refiner") = py::none(),
           py::arg("smoothing") = true, py::arg("init_noise_sigma") = py::none(), py::arg("seed") = 0,
           py::arg("backend") = "auto", py::arg("skeleton") = py::none(), py::arg("body") = py::none(),
           py::arg("output") = py::none(),
           "Full-body motion from a sparse input: a (T,54) array (feature-major, as `sage "
           "infer`'s .npy), or the path of a .npy, a prepared sequence .npz or a tracker "
           "recording .csv/.json (paths as str or os.PathLike; `frame`: a recording's world, amass, "
           "openxr or unity, default the file's). At most 432,000 frames (two hours at 60 fps) a call. "
           "`init_noise_sigma` in [0, 10]: None is the model's, 0 deterministic. `backend`: the engine's "
           "(one of sage.backends; sage.available_backends() those this CPU runs) or libtorch (the "
           "reference). `ik` locks hands "
           "and head to the tracked poses; `foot_lock` holds a planted foot where it landed and "
           "keeps both above the floor (height 0); `refiner` None is the model's choice; `smoothing` the "
           "model's output smoothing (pelvis, spine and legs), where it has one; `skeleton` an "
           "npz body to place the motion on (default the model's); `body` a body file (sage "
           "calibrate) that scales it to the user; `output` also writes the motion as `sage infer` "
           "does, by extension: .npy, .npz, .bvh or .glb (never over one of the inputs).")
      .def_property_readonly("path", &Model::path, "the model file's path, as given")
      .def_property_readonly("config", &Model::config, "the model file's configuration")
      .def_property_readonly("skeleton_parents", &Model::skeleton_parents,
                             "the parent of each of the 22 joints (-1 for the root), or None when the "
                             "model carries no skeleton")
      .def_property_readonly("skeleton_offsets", &Model::skeleton_offsets,
                             "(22,3) rest offsets the motion is placed on, metres");

  py::class_<sage::Tracker>(m, "Tracker",
                            "The streaming tracker: push the three tracked poses each frame, read "
                            "the body (the C++ sage::Tracker)")
      .def(py::init([](const fs::path& path, const std::string& world, int threads, bool ik, bool foot_lock,
                       std::optional<bool> refiner, bool smoothing, int diffusion_steps,
                       double init_noise_sigma, uint64_t seed, double max_gap_seconds,
                       const std::optional<fs::path>& skeleton, const std::optional<fs::path>& body,
                       const std::string& backend, const std::string& device, int realtime_priority) {
             sage::TrackerOptions options;
             options.frame = static_cast<sage::WorldConvention>(sage::engine::parse_world(world, "world"));
             options.threads = threads;
             options.ik = ik;
             options.foot_lock = foot_lock;
             options.refiner = refiner;
             options.smoothing = smoothing;
             options.diffusion_steps = diffusion_steps;
             options.init_noise_sigma = init_noise_sigma;
             options.seed = seed;
             options.max_gap_seconds = max_gap_seconds;
             options.skeleton_path = existing_or_empty(skeleton);
             options.body_path = existing_or_empty(body);
             options.backend = backend;
             options.device = device;
             options.realtime_priority = realtime_priority;
             return new sage::Tracker(existing(path), options);
           }),
           py::arg("path"), py::kw_only(), py::arg("world") = "amass", py::arg("threads") = 1,
           py::arg("ik") = true, py::arg("foot_lock") = true, py::arg("refiner") = py::none(),
           py::arg("smoothing") = true, py::arg("diffusion_steps") = 0, py::arg("init_noise_sigma") = 0.0,
           py::arg("seed") = 0, py::arg("max_gap_seconds") = 0.5, py::arg("skeleton") = py::none(),
           py::arg("body") = py::none(), py::arg("backend") = "auto", py::arg("device") = "cpu",
           py::arg("realtime_priority") = sage::TrackerOptions{}.realtime_priority,
           "A tracker on the model file `path` (str or os.PathLike): `world` of the pushed poses "
           "and the bodies (amass, openxr, unity); `threads` 1 (the pushing thread), N up to the "
           "machine's cores, 0 one per core; `ik` and `foot_lock` as in Model.infer; "
           "`diffusion_steps` 0 is the model's; `init_noise_sigma` in [0, 10]; `max_gap_seconds` "
           "in (0, 10]: a longer gap between pushes restarts the motion; `skeleton` an npz body, "
           "`body` a body file (sage calibrate); `realtime_priority` SCHED_FIFO priority of each "
           "push with threads=1 (0: off). Bad options raise sage.Error naming them.")
      .def(
          "push",
          [](sage::Tracker& tracker, double timestamp, const FloatArray& head, const FloatArray& left,
             const FloatArray& right, std::array<bool, 3> valid) {
            const auto h = pose_of(head, valid[0], "head");
            const auto l = pose_of(left, valid[1], "left");
            const auto r = pose_of(right, valid[2], "right");
            py::gil_scoped_release release;
            return push_result_name(tracker.push(timestamp, h, l, r));
          },
          py::arg("timestamp"), py::arg("head"), py::arg("left"), py::arg("right"),
          py::arg("valid") = std::array<bool, 3>{true, true, true},
          "Pushes the head and wrist poses (7 numbers each: px py pz qx qy qz qw) at `timestamp` "
          "seconds; returns 'accepted', 'buffered', 'ignored_stale' or 'restarted'")
      .def(
          "body",
          [](const sage::Tracker& tracker) -> py::object {
            sage::BodyPose body;
            if (!tracker.latest(body)) return py::none();
            py::dict out;
            out["timestamp"] = body.timestamp;
            out["frame_index"] = body.frame_index;
            out["local_rotations"] = array_of(body.local_rotations);
            out["joint_positions"] = array_of(body.joint_positions);
            out["root_position"] = array_of(body.root_position);
            out["root_rotation"] = array_of(body.root_rotation);
            return std::move(out);
          },
          "The latest body as a dict of numpy arrays (local_rotations (22,4) x y z w, "
          "joint_positions (22,3), root_position, root_rotation, timestamp, frame_index), or "
          "None before the first model frame")
      .def("reset", &sage::Tracker::reset,
           "Forgets the motion history and the body: the next push starts afresh, as after creation")
      .def(
          "skeleton",
          [](const sage::Tracker& tracker) {
            const auto offsets = tracker.skeleton_offsets();
            py::array_t<float> array({py::ssize_t(offsets.size()), py::ssize_t(3)});
            for (size_t j = 0; j < offsets.size(); ++j)
              for (size_t k = 0; k < 3; ++k) array.mutable_at(j, k) = offsets[j][k];
            return py::make_tuple(tracker.skeleton_parents(), array);
          },
          "(parents, offsets (22,3)) of the skeleton, in the tracker's world");

  m.def("metrics", &metrics, py::arg("sequence"), py::arg("prediction"),
        "The evaluation metrics (as `sage metrics`) of a prepared sequence .npz against a "
        "prediction: a (T,132) 6D or (T,66) axis-angle array, or a prediction file");
}
