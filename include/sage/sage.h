/* sage.h: C API of the SAGE streaming body tracker, for engines (Unity P/Invoke, Unreal, Godot).
 *
 * Basic usage (examples/replay.c is a whole program):
 *
 *   sage_options options;
 *   sage_options_default(&options);  // every field, options.size included
 *   options.world = SAGE_WORLD_OPENXR;
 *   sage_tracker* tracker;
 *   if (sage_tracker_create("model.sage", &options, &tracker) != SAGE_OK) {
 *     fprintf(stderr, "sage: %s\n", sage_last_error());
 *     return 1;
 *   }
 *   for (;;) {  // each time the headset reports new poses
 *     sage_status status = sage_tracker_push(tracker, timestamp, &head, &left_wrist, &right_wrist);
 *     sage_body body;
 *     if (status >= 0 && sage_tracker_get_body(tracker, &body) == SAGE_OK) {
 *       // body.local_rotations, body.joint_positions, body.root_position, ...
 *     }
 *   }
 *   sage_tracker_destroy(tracker);
 *
 * Opaque handles, status codes, no exceptions or C++ types across the boundary.
 * Units: metres; quaternions (x, y, z, w); world convention chosen at creation.
 * Thread safety: a tracker may be used from any thread; calls on one tracker are serialised by
 * an internal lock. sage_last_error() is per thread: it describes the last failed call made on
 * the calling thread. Its string belongs to the library and stays valid, unchanged, until the
 * next failed sage_* call on that thread (or the thread's exit): copy it to keep it longer.
 *
 * Versions: SAGE_VERSION_* is the release, sage_version() the loaded library's. SAGE_ABI_VERSION
 * is the binary interface, the library's soname (libsage.so.1) and sage_abi_version(): it goes up
 * with any change a program built against the previous header could not survive (CMakeLists.txt
 * has the rule), so such a program never loads a library it does not fit. sage_options grows
 * without a new ABI: its `size` tells the library which of its fields the caller knows.
 * ABI 0 (libsage.so.0.1) had no size field; its programs need rebuilding against this header.
 */
#ifndef SAGE_H
#define SAGE_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* SAGE_BUILDING_LIBRARY is defined while libsage itself is compiled. */
#if defined(_WIN32)
#if defined(SAGE_BUILDING_LIBRARY)
#define SAGE_API __declspec(dllexport)
#else
#define SAGE_API __declspec(dllimport)
#endif
#else
#define SAGE_API __attribute__((visibility("default")))
#endif

/* CMakeLists.txt reads these four lines: the project's version and the soname come from here. */
#define SAGE_VERSION_MAJOR 0
#define SAGE_VERSION_MINOR 1
#define SAGE_VERSION_PATCH 0
#define SAGE_ABI_VERSION 1

#define SAGE_NUM_JOINTS 22

typedef struct sage_tracker sage_tracker;

typedef enum sage_status {
  SAGE_OK = 0,
  SAGE_BUFFERED = 1,      /* push accepted, no model frame produced yet */
  SAGE_IGNORED_STALE = 2, /* push ignored: timestamp not after the previous one */
  SAGE_RESTARTED = 3,     /* push accepted after a long gap: motion history restarted */
  SAGE_ERROR_INVALID_ARGUMENT = -1,
  SAGE_ERROR_FILE = -2, /* a file (model, skeleton) missing, unreadable or damaged */
  SAGE_ERROR_MODEL_VERSION = -3,
  SAGE_ERROR_NOT_READY = -4, /* no body yet */
  SAGE_ERROR_INTERNAL = -5
} sage_status;

typedef enum sage_world { SAGE_WORLD_AMASS = 0, SAGE_WORLD_OPENXR = 1, SAGE_WORLD_UNITY = 2 } sage_world;
/* The engine's compute backend: each number is its backend's table's (src/engine/backend.h). */
typedef enum sage_backend {
  SAGE_BACKEND_AUTO = 0,        /* the fastest this CPU runs with the model's weights (default) */
  SAGE_BACKEND_GENERIC = 1,     /* portable float32, any CPU */
  SAGE_BACKEND_AVX512 = 2,      /* float32 on AVX-512 kernels */
  SAGE_BACKEND_AVX512_BF16 = 3, /* bf16 products in the DiT blocks (AVX512-BF16) */
  SAGE_BACKEND_AVX2 = 4,        /* float32 on AVX2 + FMA kernels (CPUs without AVX-512) */
  SAGE_BACKEND_NEON = 5,        /* float32 on NEON kernels (arm64) */
  SAGE_BACKEND_AVX512_Q7 = 6    /* avx512-bf16 on 7-bit weights: faster, bodies within mm; never auto */
} sage_backend;

typedef struct sage_pose {
  float position[3];
  float rotation[4]; /* x, y, z, w */
  int32_t valid;     /* 0: tracking lost for this device, its last pose is held */
} sage_pose;

/* Callers start from sage_options_default and change the fields they need.
 * `size` is sizeof(sage_options) in the caller's sage.h. Fields are only ever appended (they are
 * in the order releases added them, threads moved up beside size); the library reads the fields the caller's size covers, takes the
 * defaults for the rest, and refuses a size that is not where one of those additions ended
 * (SAGE_ERROR_INVALID_ARGUMENT, naming options.size and the sizes it takes). On 64-bit targets:
 * 56 bytes (through skeleton_path), 64 (use_ik), 72 (body_path), 80 (use_smoothing) and 88
 * (use_foot_lock: this header). */
typedef struct sage_options {
  uint32_t size;           /* sizeof(sage_options) of the caller's header (sage_options_default sets it) */
  int32_t threads;         /* 1 (default): all work on the calling thread; N: a team of N, at most the
                              machine's cores (creation fails above); 0: one per core */
  const char* device;      /* "cpu" (default; the engine runs on the CPU) */
  int32_t world;           /* sage_world */
  int32_t diffusion_steps; /* 0 = the model's */
  int32_t use_refiner;     /* -1 (default): the model's choice; 1 on; 0 off */
  float init_noise_sigma;  /* 0 (default): deterministic */
  uint64_t seed;
  float max_gap_seconds;     /* in (0, 10]; 0: the default, 0.5; NaN or negative fails creation */
  const char* skeleton_path; /* NULL: the model's */
  int32_t backend;           /* sage_backend; creation fails for one this CPU cannot run */
  int32_t use_ik;            /* 1 (default): hands and head locked to the tracked poses; 0: as predicted */
  const char* body_path;     /* NULL: the model's body; a body file (sage_calibrate) scales it to the user */
  int32_t realtime_priority; /* 1 (default): with threads == 1 each push runs at SCHED_FIFO 1 (where the
                               process may), the thread's policy restored after; 0: off; up to 99 */
  int32_t use_smoothing;     /* 1 (default): the model's output smoothing (pelvis, spine and legs), where
                               it has one; 0: the network's frames as they are */
  int32_t use_foot_lock;     /* 1 (default): a planted foot stays where it landed and no foot goes under
                               the floor (height 0); 0: the legs as predicted */
} sage_options;

typedef struct sage_body {
  double timestamp;
  int64_t frame_index;
  float local_rotations[SAGE_NUM_JOINTS][4]; /* x, y, z, w; SMPL joint order */
  float joint_positions[SAGE_NUM_JOINTS][3];
  float root_position[3];
  float root_rotation[4];
} sage_body;

/* The structs a binding in another language mirrors, for sage_struct_size. */
typedef enum sage_struct { SAGE_STRUCT_POSE = 0, SAGE_STRUCT_BODY = 1, SAGE_STRUCT_OPTIONS = 2 } sage_struct;

/* "MAJOR.MINOR.PATCH" of the loaded library. */
SAGE_API const char* sage_version(void);
/* The loaded library's SAGE_ABI_VERSION. */
SAGE_API int32_t sage_abi_version(void);
/* sizeof the library's struct `kind` (sage_struct); 0 for any other kind. For bindings, to check
   their mirrors of sage_pose and sage_body; sage_options takes any of its sizes (above). */
SAGE_API uint32_t sage_struct_size(int32_t kind);
/* Writes the defaults into the first `size` bytes of `options`, options->size = size. `size` is
   sizeof(sage_options) as the caller declares it; a size sage_options never had (above) writes
   nothing and returns SAGE_ERROR_INVALID_ARGUMENT. Bindings call it; C and C++ call sage_options_default. */
SAGE_API sage_status sage_options_init(sage_options* options, uint32_t size);
/* The defaults, for this header's sage_options. */
static inline void sage_options_default(sage_options* options) {
  sage_options_init(options, (uint32_t)sizeof *options);
}
/* `options`: NULL for the defaults; else its fields as far as options->size covers them. */
SAGE_API sage_status sage_tracker_create(const char* model_path, const sage_options* options,
                                         sage_tracker** out_tracker);
SAGE_API void sage_tracker_destroy(sage_tracker* tracker);
/* `timestamp` in seconds, any origin, |timestamp| <= 1e10. A non-finite or larger timestamp, a
   non-finite pose, a position beyond 1e4 m or a zero quaternion: SAGE_ERROR_INVALID_ARGUMENT,
   and the tracker is as it was before the call. */
SAGE_API sage_status sage_tracker_push(sage_tracker* tracker, double timestamp, const sage_pose* head,
                                       const sage_pose* left_wrist, const sage_pose* right_wrist);
SAGE_API sage_status sage_tracker_get_body(sage_tracker* tracker, sage_body* out_body);
SAGE_API sage_status sage_tracker_reset(sage_tracker* tracker);
/* parents[22] (-1 for the root) and offsets[22][3] of the skeleton: its T-pose, the rest the
   bodies' local rotations are relative to (upright, arms horizontal, facing the world's forward). */
SAGE_API sage_status sage_tracker_get_skeleton(sage_tracker* tracker, int32_t* parents, float* offsets);
/* Measures the user from `count` frames of poses standing upright (better: in a T-pose, arms
   out, which measures the arms too): poses[3 * i + 0, 1, 2] = head, left wrist, right wrist of
   frame i, in `world`'s convention (sage_world) with the floor at height 0. Writes the body file
   `body_path` (JSON) that sage_options.body_path takes; `model_path`'s body is the one scaled.
   No network runs. A `body_path` that is `model_path` (by any name or link) is refused. */
SAGE_API sage_status sage_calibrate(const char* model_path, int32_t world, const sage_pose* poses,
                                    int32_t count, const char* body_path);
SAGE_API const char* sage_joint_name(int32_t joint);
SAGE_API const char* sage_status_string(sage_status status);
SAGE_API const char* sage_last_error(void);

#ifdef __cplusplus
}
#endif

#endif /* SAGE_H */
