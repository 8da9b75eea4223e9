/* sage.h: C API of the SAGE streaming body tracker, for engines (Unity P/Invoke, Unreal, Godot).
 *
 * Opaque handles, status codes, no exceptions or C++ types across the boundary.
 * Units: metres; quaternions (x, y, z, w); world convention chosen at creation.
 * Thread safety: a tracker may be used from any thread; calls on one tracker are serialised by
 * an internal lock. sage_last_error() is per thread: it describes the last failed call made on
 * the calling thread. Its string belongs to the library and stays valid, unchanged, until the
 * next failed sage_* call on that thread (or the thread's exit): copy it to keep it longer.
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
/* The engine's compute backend. */
typedef enum sage_backend {
  SAGE_BACKEND_AUTO = 0,        /* the fastest this CPU runs (default) */
  SAGE_BACKEND_GENERIC = 1,     /* portable float32, any CPU */
  SAGE_BACKEND_AVX512 = 2,      /* float32 on AVX-512 kernels */
  SAGE_BACKEND_AVX512_BF16 = 3, /* bf16 products in the DiT blocks (AVX512-BF16) */
  SAGE_BACKEND_AVX2 = 4         /* float32 on AVX2 + FMA kernels (CPUs without AVX-512) */
} sage_backend;

typedef struct sage_pose {
  float position[3];
  float rotation[4]; /* x, y, z, w */
  int32_t valid;     /* 0: tracking lost for this device, its last pose is held */
} sage_pose;

typedef struct sage_options {
  const char* device;      /* "cpu" (default; the engine runs on the CPU) */
  int32_t threads;         /* 1 (default): all work on the calling thread; N: a team of N, at most the
                              machine's cores (creation fails above); 0: one per core */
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

SAGE_API const char* sage_version(void);
SAGE_API void sage_options_default(sage_options* options);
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
