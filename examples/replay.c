/* replay: streams a tracker recording through the C API (sage.h), writes the body as BVH (or
 * CSV) and prints per-push latency. Shows the whole engine integration in one file.
 *
 *   sage_replay MODEL.sage RECORDING.csv OUT.bvh|OUT.csv [amass|openxr|unity]
 *
 * The BVH is y-up, metres, 60 fps: an AMASS (z-up) world is turned so that z becomes y, as every
 * BVH the project writes; OpenXR and Unity worlds are y-up already and are written as they are.
 * OUT.csv holds the bodies exactly as the API returned them, in the tracker's world, one row per
 * frame: frame_index, timestamp, the 22 joint positions (j{J}_px..pz), the 22 local rotations
 * (j{J}_qx..qw), root_px..pz and root_qx..qw; %.9g and %.17g make every value read back exactly,
 * so other clients of the API (bindings/unity/Tests/ReplayCheck.cs) can be compared with it.
 *
 * RECORDING.csv has the columns of docs/recording-format.md in that order:
 *   timestamp, head p(3) q(4: x y z w), left p q, right p q.
 * A row the tracker refuses is reported with its line and skipped, as a live integration
 * drops a bad frame; so are pushes it ignores (timestamps out of order), and restarts after a
 * tracking gap are reported (their bodies are kept: the BVH runs on across the gap).
 *
 * Exit status 0 only when OUT was written in full. OUT is never one of the inputs, and never
 * half written: it is written to a temporary beside it and renamed over it once every byte is
 * on disk, so a full disk leaves the previous OUT (or none), never a truncated one. */
#define _XOPEN_SOURCE 700 /* POSIX 2008 and XSI: getline, fsync, fileno, realpath */

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "sage/sage.h"

static double now_seconds(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int compare_doubles(const void* a, const void* b) {
  double x = *(const double*)a, y = *(const double*)b;
  return (x > y) - (x < y);
}

/* Euler angles (degrees) of R = Rz(z) Rx(x) Ry(y), the BVH channel order written below. */
static void quaternion_to_zxy(const float q[4], double out[3]) {
  double x = q[0], y = q[1], z = q[2], w = q[3];
  double r01 = 2 * (x * y - z * w), r11 = 1 - 2 * (x * x + z * z), r21 = 2 * (y * z + x * w);
  double r20 = 2 * (x * z - y * w), r22 = 1 - 2 * (x * x + y * y);
  if (r21 > 1) r21 = 1;
  if (r21 < -1) r21 = -1;
  const double deg = 180.0 / 3.14159265358979323846;
  out[0] = atan2(-r01, r11) * deg;
  out[1] = asin(r21) * deg;
  out[2] = atan2(-r20, r22) * deg;
}

/* q = a * b, quaternions (x, y, z, w). */
static void quaternion_multiply(const float a[4], const float b[4], float q[4]) {
  q[0] = a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1];
  q[1] = a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0];
  q[2] = a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3];
  q[3] = a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2];
}

/* Writes joint j and its subtree; appends the joints in file (depth-first) order to `order`,
 * the order the MOTION lines must list their channels in. */
static void write_joint(FILE* f, int j, int depth, const int32_t* parents, const float* offsets, int* order,
                        int* written) {
  order[(*written)++] = j;
  for (int i = 0; i < depth; ++i) fputc('\t', f);
  fprintf(f, "%s %s\n", j == 0 ? "ROOT" : "JOINT", sage_joint_name(j));
  for (int i = 0; i < depth; ++i) fputc('\t', f);
  fprintf(f, "{\n");
  for (int i = 0; i <= depth; ++i) fputc('\t', f);
  if (j == 0) {
    fprintf(f, "OFFSET 0 0 0\n");
    for (int i = 0; i <= depth; ++i) fputc('\t', f);
    fprintf(f, "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n");
  } else {
    fprintf(f, "OFFSET %.6f %.6f %.6f\n", offsets[j * 3], offsets[j * 3 + 1], offsets[j * 3 + 2]);
    for (int i = 0; i <= depth; ++i) fputc('\t', f);
    fprintf(f, "CHANNELS 3 Zrotation Xrotation Yrotation\n");
  }
  int children = 0;
  for (int c = j + 1; c < SAGE_NUM_JOINTS; ++c)
    if (parents[c] == j) {
      write_joint(f, c, depth + 1, parents, offsets, order, written);
      ++children;
    }
  if (!children) {
    for (int i = 0; i <= depth; ++i) fputc('\t', f);
    fprintf(f, "End Site\n");
    for (int i = 0; i <= depth; ++i) fputc('\t', f);
    fprintf(f, "{\n");
    /* The bone continued: half its length, at least 5 cm (as sage infer writes it). */
    const float* o = offsets + j * 3;
    const double length = sqrt((double)o[0] * o[0] + (double)o[1] * o[1] + (double)o[2] * o[2]);
    const double s = length > 1e-9 ? fmax(0.5 * length, 0.05) / length : 0.0;
    for (int i = 0; i <= depth + 1; ++i) fputc('\t', f);
    fprintf(f, "OFFSET %.6f %.6f %.6f\n", s * o[0], s * o[1], s * o[2]);
    for (int i = 0; i <= depth; ++i) fputc('\t', f);
    fprintf(f, "}\n");
  }
  for (int i = 0; i < depth; ++i) fputc('\t', f);
  fprintf(f, "}\n");
}

static void write_csv(FILE* f, const sage_body* bodies, size_t frames) {
  fprintf(f, "frame_index,timestamp");
  for (int j = 0; j < SAGE_NUM_JOINTS; ++j) fprintf(f, ",j%d_px,j%d_py,j%d_pz", j, j, j);
  for (int j = 0; j < SAGE_NUM_JOINTS; ++j) fprintf(f, ",j%d_qx,j%d_qy,j%d_qz,j%d_qw", j, j, j, j);
  fprintf(f, ",root_px,root_py,root_pz,root_qx,root_qy,root_qz,root_qw\n");
  for (size_t t = 0; t < frames; ++t) {
    const sage_body* b = &bodies[t];
    fprintf(f, "%lld,%.17g", (long long)b->frame_index, b->timestamp);
    for (int j = 0; j < SAGE_NUM_JOINTS; ++j)
      for (int k = 0; k < 3; ++k) fprintf(f, ",%.9g", b->joint_positions[j][k]);
    for (int j = 0; j < SAGE_NUM_JOINTS; ++j)
      for (int k = 0; k < 4; ++k) fprintf(f, ",%.9g", b->local_rotations[j][k]);
    for (int k = 0; k < 3; ++k) fprintf(f, ",%.9g", b->root_position[k]);
    for (int k = 0; k < 4; ++k) fprintf(f, ",%.9g", b->root_rotation[k]);
    fputc('\n', f);
  }
}

static void write_bvh(FILE* out, const int32_t* parents, const float* offsets, int world,
                      const sage_body* bodies, size_t frames) {
  int order[SAGE_NUM_JOINTS], written = 0;
  fprintf(out, "HIERARCHY\n");
  write_joint(out, 0, 0, parents, offsets, order, &written);
  fprintf(out, "MOTION\nFrames: %zu\nFrame Time: %.8f\n", frames, 1.0 / 60.0);
  /* AMASS is z-up: the world turns by -90 degrees about x, (x, y, z) -> (x, z, -y). Only the root
   * sees the world; the offsets and the other joints' rotations are relative to their parents. */
  const int z_up = world == SAGE_WORLD_AMASS;
  const float to_y_up[4] = {-0.70710678f, 0.0f, 0.0f, 0.70710678f};
  for (size_t t = 0; t < frames; ++t) {
    const float* p = bodies[t].root_position;
    if (z_up)
      fprintf(out, "%.6f %.6f %.6f", p[0], p[2], -p[1]);
    else
      fprintf(out, "%.6f %.6f %.6f", p[0], p[1], p[2]);
    for (int i = 0; i < SAGE_NUM_JOINTS; ++i) {
      const int j = order[i];
      float q[4];
      if (j == 0 && z_up)
        quaternion_multiply(to_y_up, bodies[t].local_rotations[0], q);
      else
        memcpy(q, bodies[t].local_rotations[j], sizeof q);
      double e[3];
      quaternion_to_zxy(q, e);
      fprintf(out, " %.6f %.6f %.6f", e[0], e[1], e[2]);
    }
    fputc('\n', out);
  }
}

/* Whether a and b are the same file, by whatever name or link: what an output must never be. */
static int same_file(const char* a, const char* b) {
  struct stat x, y;
  return stat(a, &x) == 0 && stat(b, &y) == 0 && x.st_dev == y.st_dev && x.st_ino == y.st_ino;
}

/* An output being written: to `temporary` beside the file (renamed over it at the end) for a
 * regular file, directly for a special one (/dev/stdout, a FIFO), which a rename would replace.
 * A link is followed: the file it names is replaced and the link stays. */
typedef struct {
  const char* path;
  char* target;    /* the file `path` names, links followed (NULL when writing directly) */
  char* temporary; /* beside `target` */
  FILE* file;
} output;

static int output_open(output* o, const char* path) {
  struct stat st;
  o->path = path;
  o->target = o->temporary = NULL;
  const int exists = stat(path, &st) == 0;
  if (exists && !S_ISREG(st.st_mode)) {
    o->file = fopen(path, "w");
  } else {
    o->target = exists ? realpath(path, NULL) : strdup(path);
    const size_t size = o->target ? strlen(o->target) + 32 : 0;
    o->temporary = o->target ? malloc(size) : NULL;
    if (!o->temporary) {
      fprintf(stderr, "%s: %s\n", path, strerror(errno));
      free(o->target);
      return -1;
    }
    snprintf(o->temporary, size, "%s.tmp%ld", o->target, (long)getpid());
    /* O_EXCL: a file or link already at that name is never followed or written through. */
    const int fd = open(o->temporary, O_WRONLY | O_CREAT | O_EXCL, 0666);
    o->file = fd < 0 ? NULL : fdopen(fd, "w");
    if (fd >= 0 && !o->file) close(fd);
  }
  if (!o->file) {
    fprintf(stderr, "%s: cannot open for writing: %s\n", path, strerror(errno));
    if (o->temporary) unlink(o->temporary);
    free(o->target);
    free(o->temporary);
    return -1;
  }
  return 0;
}

/* Flushes, closes and renames into place; 0 when every byte reached the file. stdio keeps a
 * failed write's error (ferror) until the end, so one check here covers every fprintf. */
static int output_close(output* o) {
  int failed = fflush(o->file) != 0 || ferror(o->file) || (o->temporary && fsync(fileno(o->file)) != 0);
  int error = errno;
  if (fclose(o->file) != 0 && !failed) {
    failed = 1;
    error = errno;
  }
  if (!failed && o->temporary && rename(o->temporary, o->target) != 0) {
    failed = 1;
    error = errno;
  }
  if (failed) {
    fprintf(stderr, "%s: cannot write: %s\n", o->path, error ? strerror(error) : "write error");
    if (o->temporary) unlink(o->temporary);
  }
  free(o->target);
  free(o->temporary);
  return failed ? -1 : 0;
}

int main(int argc, char** argv) {
  const int help = argc > 1 && !strcmp(argv[1], "--help");
  if (help || argc < 4 || argc > 5) {
    fprintf(help ? stdout : stderr,
            "usage: %s MODEL.sage RECORDING.csv OUT.bvh|OUT.csv [amass|openxr|unity]\n", argv[0]);
    return help ? 0 : 2;
  }
  const char *model_path = argv[1], *recording_path = argv[2], *out_path = argv[3];
  const size_t out_length = strlen(out_path);
  const int write_as_csv = out_length >= 4 && !strcmp(out_path + out_length - 4, ".csv");
  if (same_file(out_path, model_path) || same_file(out_path, recording_path)) {
    fprintf(stderr, "%s: is an input (%s); choose another output path\n", out_path,
            same_file(out_path, model_path) ? model_path : recording_path);
    return 2;
  }
  sage_options options;
  sage_options_default(&options); /* every field, and options.size: what this header's struct holds */
  if (argc > 4) {
    if (!strcmp(argv[4], "openxr"))
      options.world = SAGE_WORLD_OPENXR;
    else if (!strcmp(argv[4], "unity"))
      options.world = SAGE_WORLD_UNITY;
    else if (strcmp(argv[4], "amass")) {
      fprintf(stderr, "unknown world '%s' (expected amass, openxr or unity)\n", argv[4]);
      return 2;
    }
  }
  FILE* in = fopen(recording_path, "r");
  if (!in) {
    fprintf(stderr, "%s: cannot open: %s\n", recording_path, strerror(errno));
    return 1;
  }
  sage_tracker* tracker = NULL;
  sage_status status = sage_tracker_create(model_path, &options, &tracker);
  if (status != SAGE_OK) {
    fprintf(stderr, "sage_tracker_create: %s: %s\n", sage_status_string(status), sage_last_error());
    fclose(in);
    return 1;
  }

  size_t capacity = 1024, frames = 0, pushes = 0, skipped = 0, stale = 0, restarts = 0;
  sage_body* bodies = malloc(capacity * sizeof *bodies);
  double* latencies = malloc(capacity * sizeof *latencies);
  int failed = !bodies || !latencies;
  char* line = NULL; /* getline: a line of any length is one row */
  size_t line_capacity = 0;
  long line_number = 0;
  double previous_time = 0;
  while (!failed && getline(&line, &line_capacity, in) >= 0) {
    ++line_number;
    if (line[0] == '#' || line[0] == '\n' || line[0] == '\r' || !strncmp(line, "timestamp", 9)) continue;
    double v[22];
    char* p = line;
    int n = 0;
    for (; n < 22; ++n) {
      char* end;
      v[n] = strtod(p, &end);
      if (end == p) break;
      p = (*end == ',') ? end + 1 : end;
    }
    if (n != 22) {
      fprintf(stderr, "%s:%ld: expected 22 numbers, found %d; row skipped\n", recording_path, line_number, n);
      ++skipped;
      continue;
    }
    sage_pose poses[3];
    for (int d = 0; d < 3; ++d) {
      for (int k = 0; k < 3; ++k) poses[d].position[k] = (float)v[1 + d * 7 + k];
      for (int k = 0; k < 4; ++k) poses[d].rotation[k] = (float)v[4 + d * 7 + k];
      poses[d].valid = 1;
    }
    double start = now_seconds();
    status = sage_tracker_push(tracker, v[0], &poses[0], &poses[1], &poses[2]);
    double elapsed = now_seconds() - start;
    if (status < 0) {
      fprintf(stderr, "%s:%ld: %s; row skipped\n", recording_path, line_number, sage_last_error());
      ++skipped;
      continue;
    }
    if (status == SAGE_IGNORED_STALE) {
      fprintf(stderr, "%s:%ld: timestamp %.17g is not after the previous push's (%.17g); ignored\n",
              recording_path, line_number, v[0], previous_time);
      ++stale;
    } else if (status == SAGE_RESTARTED) {
      fprintf(stderr,
              "%s:%ld: %.3f s after the previous push, longer than max_gap_seconds (%g s): the motion "
              "history restarted here\n",
              recording_path, line_number, v[0] - previous_time, options.max_gap_seconds);
      ++restarts;
    }
    if (status != SAGE_IGNORED_STALE) previous_time = v[0];
    if (pushes == capacity || frames == capacity) {
      capacity *= 2;
      sage_body* more_bodies = realloc(bodies, capacity * sizeof *bodies);
      if (more_bodies) bodies = more_bodies;
      double* more_latencies = more_bodies ? realloc(latencies, capacity * sizeof *latencies) : NULL;
      if (more_latencies) latencies = more_latencies;
      if (!more_bodies || !more_latencies) {
        failed = 1;
        break;
      }
    }
    latencies[pushes++] = elapsed;
    /* A restarted push produced a frame too (the first of the new history). */
    sage_body body;
    if ((status == SAGE_OK || status == SAGE_RESTARTED) && sage_tracker_get_body(tracker, &body) == SAGE_OK &&
        (frames == 0 || body.frame_index != bodies[frames - 1].frame_index))
      bodies[frames++] = body;
  }
  free(line);
  if (failed) {
    fprintf(stderr, "%s: out of memory at line %ld\n", recording_path, line_number);
  } else if (ferror(in)) {
    fprintf(stderr, "%s: cannot read: %s\n", recording_path, strerror(errno));
    failed = 1;
  }
  fclose(in);

  if (!failed && frames == 0) {
    fprintf(stderr, "%s: no body frames (%zu pushes, %zu rows skipped): %s not written\n", recording_path,
            pushes, skipped, out_path);
    failed = 1;
  }
  int32_t parents[SAGE_NUM_JOINTS];
  float offsets[SAGE_NUM_JOINTS * 3];
  if (!failed && !write_as_csv && sage_tracker_get_skeleton(tracker, parents, offsets) != SAGE_OK) {
    fprintf(stderr, "sage_tracker_get_skeleton: %s\n", sage_last_error());
    failed = 1;
  }
  output out;
  if (!failed && output_open(&out, out_path) == 0) {
    if (write_as_csv)
      write_csv(out.file, bodies, frames);
    else
      write_bvh(out.file, parents, offsets, options.world, bodies, frames);
    failed = output_close(&out) != 0;
  } else {
    failed = 1;
  }

  if (!failed) {
    qsort(latencies, pushes, sizeof *latencies, compare_doubles);
    printf("%zu pushes, %zu body frames -> %s\n", pushes, frames, out_path);
    if (skipped || stale || restarts)
      printf("%zu rows skipped, %zu pushes ignored (out of order), %zu restarts after a tracking gap\n",
             skipped, stale, restarts);
    printf("push latency: median %.2f ms, p99 %.2f ms\n", latencies[pushes / 2] * 1e3,
           latencies[(size_t)((pushes - 1) * 0.99)] * 1e3);
  }
  free(bodies);
  free(latencies);
  sage_tracker_destroy(tracker);
  return failed ? 1 : 0;
}
