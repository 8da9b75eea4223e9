// C# binding of the SAGE streaming body tracker (include/sage/sage.h, libsage.so / sage.dll).
//
// Native mirrors sage.h function by function; Tracker wraps it for engines. The structs are
// blittable (fixed buffers, no managed arrays), so a push and a body read cross as plain
// pointers: no marshalling conversions and nothing allocated on the managed heap.
// Conventions are the C API's: metres, quaternions (x, y, z, w), the world chosen at creation.
using System;
using System.Runtime.InteropServices;
using System.Text;
using Microsoft.Win32.SafeHandles;

namespace Sage {

/// <summary>sage_status: non-negative values are successes, negative ones errors.</summary>
public enum Status {
  Ok = 0,
  Buffered = 1,         // push accepted, no model frame produced yet
  IgnoredStale = 2,     // push ignored: timestamp not after the previous one
  Restarted = 3,        // push accepted after a long gap: motion history restarted
  InvalidArgument = -1,
  File = -2,            // a file (model, skeleton) missing, unreadable or damaged
  ModelVersion = -3,
  NotReady = -4,        // no body yet
  Internal = -5,
}

/// <summary>sage_world: the axes of every pose pushed and every body read.</summary>
public enum World {
  Amass = 0,   // z-up, right-handed
  OpenXR = 1,  // y-up, right-handed, forward -z
  Unity = 2,   // y-up, left-handed, forward +z
}

/// <summary>sage_backend: the engine's compute backend.</summary>
public enum Backend {
  Auto = 0,        // the fastest this CPU runs
  Generic = 1,     // portable float32, any CPU
  Avx512 = 2,      // float32 on AVX-512 kernels
  Avx512Bf16 = 3,  // bf16 products in the DiT blocks (AVX512-BF16)
  Avx2 = 4,        // float32 on AVX2 + FMA kernels (CPUs without AVX-512)
  Neon = 5,        // float32 on NEON kernels (arm64)
  Avx512Q7 = 6,    // avx512-bf16 on 7-bit weights: faster, bodies within mm; never Auto
}

/// <summary>sage_pose: a tracked joint's global transform (a wrist, not a controller).</summary>
[StructLayout(LayoutKind.Sequential)]
public unsafe struct TrackedPose {
  public fixed float position[3];
  public fixed float rotation[4];  // x, y, z, w
  public int valid;                // 0: tracking lost for this device, its last pose is held

  /// <summary>Sets a tracked pose (valid = 1).</summary>
  public void Set(float px, float py, float pz, float qx, float qy, float qz, float qw) {
    fixed (float* p = position) { p[0] = px; p[1] = py; p[2] = pz; }
    fixed (float* q = rotation) { q[0] = qx; q[1] = qy; q[2] = qz; q[3] = qw; }
    valid = 1;
  }
}

/// <summary>sage_body: the body of the latest 60 fps model frame, joints in SMPL order.</summary>
[StructLayout(LayoutKind.Sequential)]
public unsafe struct Body {
  public double timestamp;                                   // of the model frame
  public long frameIndex;                                    // model frames since creation or reset
  public fixed float localRotations[Tracker.JointCount * 4]; // x y z w, relative to the parent
  public fixed float jointPositions[Tracker.JointCount * 3]; // world, metres
  public fixed float rootPosition[3];
  public fixed float rootRotation[4];                        // global rotation of the pelvis

  public void JointPosition(int joint, out float x, out float y, out float z) {
    CheckJoint(joint);
    fixed (float* p = jointPositions) {
      x = p[3 * joint]; y = p[3 * joint + 1]; z = p[3 * joint + 2];
    }
  }

  public void LocalRotation(int joint, out float x, out float y, out float z, out float w) {
    CheckJoint(joint);
    fixed (float* q = localRotations) {
      x = q[4 * joint]; y = q[4 * joint + 1]; z = q[4 * joint + 2]; w = q[4 * joint + 3];
    }
  }

  public void RootPosition(out float x, out float y, out float z) {
    fixed (float* p = rootPosition) { x = p[0]; y = p[1]; z = p[2]; }
  }

  public void RootRotation(out float x, out float y, out float z, out float w) {
    fixed (float* q = rootRotation) { x = q[0]; y = q[1]; z = q[2]; w = q[3]; }
  }

  static void CheckJoint(int joint) {
    if ((uint)joint >= Tracker.JointCount) throw new ArgumentOutOfRangeException(nameof(joint));
  }
}

/// <summary>sage_options. Tracker builds it from TrackerSettings.</summary>
[StructLayout(LayoutKind.Sequential)]
internal struct Options {
  // What `size` says: this mirror's size. The library reads the fields it covers, so a newer
  // library gives the fields this binding does not know their defaults.
  public static readonly uint Size = (uint)Marshal.SizeOf(typeof(Options));

  public uint size;
  public int threads;
  public IntPtr device;        // const char*
  public int world;
  public int diffusionSteps;
  public int useRefiner;
  public float initNoiseSigma;
  public ulong seed;
  public float maxGapSeconds;
  public IntPtr skeletonPath;  // const char*, 8-aligned on 64-bit: padding before it, as in C
  public int backend;
  public int useIk;
  public IntPtr bodyPath;      // const char*
  public int realtimePriority;
  public int useSmoothing;
  public int useFootLock;      // 4 bytes of padding after it, as in C
}

/// <summary>sage_tracker*: destroyed exactly once, even if Dispose is forgotten.</summary>
internal sealed class TrackerHandle : SafeHandleZeroOrMinusOneIsInvalid {
  public TrackerHandle() : base(true) {}

  protected override bool ReleaseHandle() {
    Native.sage_tracker_destroy(handle);
    return true;
  }
}

/// <summary>sage_struct: the structs sage_struct_size measures.</summary>
internal enum Struct { Pose = 0, Body = 1, Options = 2 }

/// <summary>
/// The C API as declared in sage.h. Strings cross as UTF-8 byte pointers. Const pointers are
/// `ref`, never `in`: Mono's marshaller (6.8 at least) passes NULL for an `in` parameter.
/// </summary>
internal static class Native {
  const string Library = "sage";  // libsage.so, libsage.dylib, sage.dll

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern IntPtr sage_version();

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern int sage_abi_version();

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern uint sage_struct_size(Struct kind);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern Status sage_options_init(out Options options, uint size);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern Status sage_tracker_create(IntPtr modelPath, ref Options options,
                                                  out TrackerHandle tracker);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern void sage_tracker_destroy(IntPtr tracker);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern Status sage_tracker_push(TrackerHandle tracker, double timestamp,
                                                ref TrackedPose head, ref TrackedPose leftWrist,
                                                ref TrackedPose rightWrist);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern Status sage_tracker_get_body(TrackerHandle tracker, ref Body body);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern Status sage_tracker_reset(TrackerHandle tracker);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern Status sage_tracker_get_skeleton(TrackerHandle tracker, [Out] int[] parents,
                                                        [Out] float[] offsets);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern Status sage_calibrate(IntPtr modelPath, int world, [In] TrackedPose[] poses,
                                             int count, IntPtr bodyPath);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern IntPtr sage_joint_name(int joint);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern IntPtr sage_status_string(Status status);

  [DllImport(Library, CallingConvention = CallingConvention.Cdecl)]
  public static extern IntPtr sage_last_error();
}

/// <summary>
/// The loaded library against this binding: the ABI it mirrors, and sage_pose and sage_body as
/// the library lays them out (they cross as they are; sage_options carries its size).
/// </summary>
internal static class Abi {
  public const int Version = 1;  // SAGE_ABI_VERSION of the sage.h this binding mirrors

  static volatile bool checkedOnce;

  /// <summary>Throws InvalidOperationException where the library is not one this binding fits.</summary>
  public static void Check() {
    if (checkedOnce) return;
    int version;
    try {
      version = Native.sage_abi_version();
    } catch (EntryPointNotFoundException) {
      version = 0;  // before sage_abi_version: ABI 0
    }
    if (version != Version)
      throw new InvalidOperationException("libsage has ABI " + version + ", this binding is for ABI " +
                                          Version + ": use the library of the binding's release");
    ExpectSize(Struct.Pose, typeof(TrackedPose));
    ExpectSize(Struct.Body, typeof(Body));
    checkedOnce = true;
  }

  static void ExpectSize(Struct kind, Type mirror) {
    uint inC = Native.sage_struct_size(kind), here = (uint)Marshal.SizeOf(mirror);
    if (inC != here)
      throw new InvalidOperationException("libsage's " + kind + " is " + inC + " bytes, this binding's " +
                                          mirror.Name + " " + here);
  }
}

/// <summary>The C API's NUL-terminated UTF-8 (Marshal's ANSI is a code page on Windows).</summary>
internal static class Utf8 {
  /// <summary>An unmanaged copy (IntPtr.Zero for null); free it with Marshal.FreeHGlobal.</summary>
  public static IntPtr Copy(string text) {
    if (text == null) return IntPtr.Zero;
    byte[] bytes = Encoding.UTF8.GetBytes(text);
    IntPtr copy = Marshal.AllocHGlobal(bytes.Length + 1);
    Marshal.Copy(bytes, 0, copy, bytes.Length);
    Marshal.WriteByte(copy, bytes.Length, 0);
    return copy;
  }

  public static unsafe string Read(IntPtr text) {
    if (text == IntPtr.Zero) return null;
    byte* bytes = (byte*)text;
    int length = 0;
    while (bytes[length] != 0) ++length;
    return Encoding.UTF8.GetString(bytes, length);
  }
}

/// <summary>A failed C API call: its status and sage_last_error()'s message.</summary>
public sealed class SageException : Exception {
  public Status Status { get; }

  public SageException(Status status, string message) : base(message) { Status = status; }

  // sage_last_error() is per thread: read it on the thread of the failed call, right after it.
  internal static SageException FromLastError(Status status) {
    string message = Tracker.LastError;
    if (string.IsNullOrEmpty(message)) message = Tracker.StatusString(status);
    return new SageException(status, message);
  }
}

/// <summary>Tracker options; a new instance holds the library's (sage_options_default).</summary>
public sealed class TrackerSettings {
  public string Device { get; set; }                 // "cpu" or "cuda"
  public int Threads { get; set; }                   // 1: the calling thread; N: a team; 0: all cores
  public World World { get; set; }
  public int DiffusionSteps { get; set; }            // 0: the model's
  public bool? UseRefiner { get; set; }              // null: the model's choice
  public float InitNoiseSigma { get; set; }          // 0: deterministic
  public ulong Seed { get; set; }                    // for InitNoiseSigma > 0
  public float MaxGapSeconds { get; set; }           // longer gaps restart the history; <= 10
  public string SkeletonPath { get; set; }           // null: the model's skeleton
  public Backend Backend { get; set; }
  public bool UseIk { get; set; }                    // hands and head locked to the tracked poses
  public string BodyPath { get; set; }               // null: the model's body; else Tracker.Calibrate's file
  public int RealtimePriority { get; set; }          // SCHED_FIFO priority of each push (Threads 1); 0: off
  public bool UseSmoothing { get; set; }             // the model's smoothing of pelvis, spine and legs
  public bool UseFootLock { get; set; }              // planted feet stay put, no foot under the floor

  public TrackerSettings() {
    Abi.Check();
    Status status = Native.sage_options_init(out Options defaults, Options.Size);
    if (status != Status.Ok) throw SageException.FromLastError(status);
    Device = Utf8.Read(defaults.device);
    Threads = defaults.threads;
    World = (World)defaults.world;
    DiffusionSteps = defaults.diffusionSteps;
    UseRefiner = defaults.useRefiner < 0 ? (bool?)null : defaults.useRefiner != 0;
    InitNoiseSigma = defaults.initNoiseSigma;
    Seed = defaults.seed;
    MaxGapSeconds = defaults.maxGapSeconds;
    SkeletonPath = Utf8.Read(defaults.skeletonPath);
    Backend = (Backend)defaults.backend;
    UseIk = defaults.useIk != 0;
    BodyPath = Utf8.Read(defaults.bodyPath);
    RealtimePriority = defaults.realtimePriority;
    UseSmoothing = defaults.useSmoothing != 0;
    UseFootLock = defaults.useFootLock != 0;
  }
}

/// <summary>
/// A streaming body tracker: push the latest head and wrist poses every frame, read the body.
/// Calls on one tracker are serialised by the library; push from one thread (a push runs the
/// network: milliseconds). Push and TryGetBody allocate nothing on the managed heap.
/// </summary>
public sealed class Tracker : IDisposable {
  public const int JointCount = 22;

  readonly TrackerHandle handle;

  /// <summary>Loads the model; throws SageException (Status.File, ModelVersion, ...).</summary>
  public Tracker(string modelPath, TrackerSettings settings = null) {
    if (modelPath == null) throw new ArgumentNullException(nameof(modelPath));
    Abi.Check();
    settings = settings ?? new TrackerSettings();
    // The library copies every string during create, so these copies live only for the call.
    IntPtr model = Utf8.Copy(modelPath), device = Utf8.Copy(settings.Device),
           skeleton = Utf8.Copy(settings.SkeletonPath), body = Utf8.Copy(settings.BodyPath);
    try {
      var options = new Options {
        size = Options.Size,
        device = device,
        threads = settings.Threads,
        world = (int)settings.World,
        diffusionSteps = settings.DiffusionSteps,
        useRefiner = settings.UseRefiner.HasValue ? (settings.UseRefiner.Value ? 1 : 0) : -1,
        initNoiseSigma = settings.InitNoiseSigma,
        seed = settings.Seed,
        maxGapSeconds = settings.MaxGapSeconds,
        skeletonPath = skeleton,
        backend = (int)settings.Backend,
        useIk = settings.UseIk ? 1 : 0,
        bodyPath = body,
        realtimePriority = settings.RealtimePriority,
        useSmoothing = settings.UseSmoothing ? 1 : 0,
        useFootLock = settings.UseFootLock ? 1 : 0,
      };
      Status status = Native.sage_tracker_create(model, ref options, out handle);
      if (status != Status.Ok) {
        SageException error = SageException.FromLastError(status);
        handle.Dispose();
        throw error;
      }
    } finally {
      Marshal.FreeHGlobal(model);
      Marshal.FreeHGlobal(device);
      Marshal.FreeHGlobal(skeleton);
      Marshal.FreeHGlobal(body);
    }
  }

  /// <summary>
  /// Measures the user from frames of poses standing upright (better: in a T-pose, arms out):
  /// poses[3 * i + 0, 1, 2] = head, left wrist, right wrist of frame i, in `world` with the floor
  /// at height 0. Writes the body file `bodyPath` for TrackerSettings.BodyPath (sage_calibrate);
  /// a `bodyPath` that is the model file (by any name or link) throws SageException
  /// InvalidArgument and leaves the model as it was.
  /// </summary>
  public static void Calibrate(string modelPath, World world, TrackedPose[] poses, string bodyPath) {
    if (modelPath == null) throw new ArgumentNullException(nameof(modelPath));
    if (bodyPath == null) throw new ArgumentNullException(nameof(bodyPath));
    if (poses == null || poses.Length == 0 || poses.Length % 3 != 0)
      throw new ArgumentException("needs 3 poses (head, left, right) per frame", nameof(poses));
    Abi.Check();
    IntPtr model = Utf8.Copy(modelPath), body = Utf8.Copy(bodyPath);
    try {
      Status status = Native.sage_calibrate(model, (int)world, poses, poses.Length / 3, body);
      if (status != Status.Ok) throw SageException.FromLastError(status);
    } finally {
      Marshal.FreeHGlobal(model);
      Marshal.FreeHGlobal(body);
    }
  }

  /// <summary>
  /// Pushes the poses at `timestamp` (seconds, any origin). Returns Ok, Buffered, IgnoredStale or
  /// Restarted; throws SageException on invalid poses (non-finite values, a zero quaternion).
  /// </summary>
  public Status Push(double timestamp, in TrackedPose head, in TrackedPose leftWrist, in TrackedPose rightWrist) {
    // Stack copies (96 bytes): an `in` parameter cannot be passed on as `ref`, and the compilers
    // disagree on taking its address (Roslyn wants `fixed`, Mono's mcs refuses it).
    TrackedPose h = head, l = leftWrist, r = rightWrist;
    Status status = Native.sage_tracker_push(handle, timestamp, ref h, ref l, ref r);
    if (status < Status.Ok) throw SageException.FromLastError(status);
    return status;
  }

  /// <summary>Copies the latest body into `body`; false while there is none yet.</summary>
  public bool TryGetBody(ref Body body) {
    Status status = Native.sage_tracker_get_body(handle, ref body);
    if (status == Status.NotReady) return false;
    if (status != Status.Ok) throw SageException.FromLastError(status);
    return true;
  }

  /// <summary>Forgets the motion history: the next push starts a new session.</summary>
  public void Reset() {
    Status status = Native.sage_tracker_reset(handle);
    if (status != Status.Ok) throw SageException.FromLastError(status);
  }

  /// <summary>
  /// The model's skeleton in the tracker's world: parents[22] (-1 for the root) and rest offsets
  /// [22 * 3] (metres), into the caller's arrays.
  /// </summary>
  public void GetSkeleton(int[] parents, float[] offsets) {
    if (parents == null) throw new ArgumentNullException(nameof(parents));
    if (offsets == null) throw new ArgumentNullException(nameof(offsets));
    if (parents.Length != JointCount)
      throw new ArgumentException("needs " + JointCount + " elements", nameof(parents));
    if (offsets.Length != JointCount * 3)
      throw new ArgumentException("needs " + JointCount * 3 + " elements", nameof(offsets));
    Status status = Native.sage_tracker_get_skeleton(handle, parents, offsets);
    if (status != Status.Ok) throw SageException.FromLastError(status);
  }

  public void Dispose() { handle.Dispose(); }

  /// <summary>The SMPL name of a joint: "pelvis", "l_hip", ..., "r_wrist".</summary>
  public static string JointName(int joint) {
    if ((uint)joint >= JointCount) throw new ArgumentOutOfRangeException(nameof(joint));
    return Utf8.Read(Native.sage_joint_name(joint));
  }

  public static string StatusString(Status status) {
    return Utf8.Read(Native.sage_status_string(status));
  }

  public static string Version { get { return Utf8.Read(Native.sage_version()); } }

  /// <summary>The loaded library's SAGE_ABI_VERSION.</summary>
  public static int AbiVersion { get { return Native.sage_abi_version(); } }

  /// <summary>The message of the last failed call made on the calling thread.</summary>
  public static string LastError { get { return Utf8.Read(Native.sage_last_error()); } }
}

}  // namespace Sage
