// ReplayCheck: examples/replay.c through the C# binding, for tests/runtime/test_csharp_binding.cpp.
//
//   mono ReplayCheck.exe MODEL.sage RECORDING.csv OUT.csv [amass|openxr|unity]
//
// Reads the recording as replay.c does, pushes every row through Sage.Tracker, collects the
// bodies by replay.c's rule and writes them in replay.c's CSV format, so the two outputs can be
// compared number by number. It also checks what the replay cannot show: that the push/read
// loop allocates nothing on the managed heap, the structs' layout, the library's defaults as
// read through Options, the skeleton, reset and the error paths. Exit status 0 only when every
// check passed; each failed check is printed as "FAILED: ...".
#if !UNITY_5_3_OR_NEWER  // a console program: never part of a Unity project's scripts
using System;
using System.Collections.Generic;
using System.Globalization;
using System.IO;
using System.Runtime.InteropServices;

namespace Sage.Tests {

static class ReplayCheck {
  // Pushes before the allocation count starts: the first calls JIT-compile and bind the natives.
  const int WarmUpPushes = 10;

  static readonly List<string> failures = new List<string>();

  static void Expect(bool condition, string failure) {
    if (!condition) failures.Add(failure);
  }

  static int Main(string[] args) {
    if (args.Length < 3) {
      Console.Error.WriteLine(
          "usage: mono ReplayCheck.exe MODEL.sage RECORDING.csv OUT.csv [amass|openxr|unity]");
      return 2;
    }
    int status = Run(args);
    foreach (string failure in failures) Console.Error.WriteLine("FAILED: " + failure);
    return failures.Count == 0 ? status : 1;
  }

  static int Run(string[] args) {
    string modelPath = args[0], recordingPath = args[1], outPath = args[2];
    var settings = new TrackerSettings();
    if (args.Length > 3) {
      switch (args[3]) {
        case "amass": settings.World = World.Amass; break;
        case "openxr": settings.World = World.OpenXR; break;
        case "unity": settings.World = World.Unity; break;
        default: Console.Error.WriteLine("unknown world '" + args[3] + "'"); return 2;
      }
    }
    CheckAllocationCounter();
    CheckLayout();
    CheckDefaults();
    CheckErrors(outPath + ".missing.sage");

    Recording recording;
    try {
      recording = Recording.Read(recordingPath);
    } catch (IOException e) {
      Console.Error.WriteLine(recordingPath + ": " + e.Message);
      return 1;
    }
    Body[] bodies;
    int frames;
    long allocated;
    try {
      using (var tracker = new Tracker(modelPath, settings)) {
        var body = new Body();
        Expect(!tracker.TryGetBody(ref body), "TryGetBody before any push: expected false");
        bodies = Replay(tracker, recording, recordingPath, out frames, out allocated);
        CheckSkeleton(tracker);
        tracker.Reset();
        Expect(!tracker.TryGetBody(ref body), "TryGetBody after Reset: expected false");
      }
    } catch (SageException e) {
      Console.Error.WriteLine("Tracker: " + e.Status + ": " + e.Message);
      return 1;
    }
    CheckCalibrateKeepsTheModel(modelPath, outPath);
    WriteCsv(outPath, bodies, frames);
    Console.WriteLine(recording.Rows + " pushes, " + frames + " body frames -> " + outPath);
    Console.WriteLine("allocated on the managed heap by pushes " + (WarmUpPushes + 1) + ".." +
                      recording.Rows + " and their body reads: " + allocated + " bytes");
    Expect(recording.Rows > WarmUpPushes,
           "the recording needs more than " + WarmUpPushes + " rows to measure allocation");
    Expect(allocated == 0, "the push/read loop allocated " + allocated + " bytes (" +
                           (double)allocated / Math.Max(1, recording.Rows - WarmUpPushes) +
                           " per push)");
    return 0;
  }

  // Pushes every row; after a push that produced frames, keeps the body if it is a new frame
  // (replay.c's rule). Counts the managed bytes allocated from push WarmUpPushes + 1 on.
  static Body[] Replay(Tracker tracker, Recording recording, string path, out int frames,
                       out long allocated) {
    var bodies = new Body[recording.Rows];
    frames = 0;
    long allocatedBefore = GC.GetAllocatedBytesForCurrentThread();
    for (int row = 0; row < recording.Rows; ++row) {
      if (row == WarmUpPushes) allocatedBefore = GC.GetAllocatedBytesForCurrentThread();
      Status status;
      try {
        status = tracker.Push(recording.Timestamps[row], in recording.Poses[3 * row],
                              in recording.Poses[3 * row + 1], in recording.Poses[3 * row + 2]);
      } catch (SageException e) {
        Console.Error.WriteLine(path + ":" + recording.LineNumbers[row] + ": " + e.Message);
        continue;
      }
      if ((status == Status.Ok || status == Status.Restarted) && tracker.TryGetBody(ref bodies[frames]) &&
          (frames == 0 || bodies[frames].frameIndex != bodies[frames - 1].frameIndex))
        ++frames;
    }
    allocated = GC.GetAllocatedBytesForCurrentThread() - allocatedBefore;
    return bodies;
  }

  // A counter that always read 0 would pass the allocation check without measuring anything.
  static void CheckAllocationCounter() {
    long before = GC.GetAllocatedBytesForCurrentThread();
    GC.KeepAlive(new object());
    Expect(GC.GetAllocatedBytesForCurrentThread() > before,
           "GC.GetAllocatedBytesForCurrentThread does not count allocations");
  }

  // The mirrors against the library's structs (sage_struct_size), and sage_options' offsets on
  // 64-bit targets (x86-64, arm64) as c_api.cpp pins them.
  static void CheckLayout() {
    Expect(Tracker.AbiVersion == Abi.Version,
           "library ABI " + Tracker.AbiVersion + ", binding ABI " + Abi.Version);
    ExpectLayout(Marshal.SizeOf(typeof(TrackedPose)), (int)Native.sage_struct_size(Struct.Pose),
                 "sizeof(TrackedPose)");
    ExpectLayout(Marshal.SizeOf(typeof(Body)), (int)Native.sage_struct_size(Struct.Body), "sizeof(Body)");
    ExpectLayout((int)Options.Size, (int)Native.sage_struct_size(Struct.Options), "sizeof(Options)");
    Expect(Native.sage_struct_size((Struct)3) == 0, "sage_struct_size(3): expected 0");
    if (IntPtr.Size != 8) return;
    ExpectLayout((int)Marshal.OffsetOf(typeof(Options), "device"), 8, "offsetof(Options, device)");
    ExpectLayout((int)Marshal.OffsetOf(typeof(Options), "seed"), 32, "offsetof(Options, seed)");
    ExpectLayout((int)Marshal.OffsetOf(typeof(Options), "skeletonPath"), 48,
                 "offsetof(Options, skeletonPath)");
    ExpectLayout((int)Marshal.OffsetOf(typeof(Options), "useIk"), 60, "offsetof(Options, useIk)");
    ExpectLayout((int)Marshal.OffsetOf(typeof(Options), "bodyPath"), 64, "offsetof(Options, bodyPath)");
    ExpectLayout((int)Marshal.OffsetOf(typeof(Options), "realtimePriority"), 72,
                 "offsetof(Options, realtimePriority)");
    ExpectLayout((int)Marshal.OffsetOf(typeof(Options), "useFootLock"), 80, "offsetof(Options, useFootLock)");
  }

  static void ExpectLayout(int actual, int inC, string what) {
    Expect(actual == inC, what + " " + actual + ", in C " + inC);
  }

  // sage_options_default's values (sage.h), read back through Options: a field at the wrong
  // offset would read another field's value.
  static void CheckDefaults() {
    var d = new TrackerSettings();
    Expect(d.Device == "cpu", "default Device '" + d.Device + "', expected 'cpu'");
    Expect(d.Threads == 1, "default Threads " + d.Threads + ", expected 1 (the caller's thread)");
    Expect(d.DiffusionSteps == 0 && d.Seed == 0 && d.InitNoiseSigma == 0,
           "default DiffusionSteps, Seed, InitNoiseSigma: expected 0");
    Expect(d.World == World.Amass, "default World " + d.World + ", expected Amass");
    Expect(d.UseRefiner == null, "default UseRefiner " + d.UseRefiner + ", expected null");
    Expect(d.MaxGapSeconds == 0.5f, "default MaxGapSeconds " + d.MaxGapSeconds + ", expected 0.5");
    Expect(d.SkeletonPath == null, "default SkeletonPath '" + d.SkeletonPath + "', expected null");
    Expect(d.Backend == Backend.Auto, "default Backend " + d.Backend);
    Expect(d.UseIk, "default UseIk false, expected true");
    Expect(d.BodyPath == null, "default BodyPath '" + d.BodyPath + "', expected null");
    Expect(d.RealtimePriority == 1, "default RealtimePriority " + d.RealtimePriority + ", expected 1");
    Expect(d.UseSmoothing, "default UseSmoothing false, expected true");
    Expect(d.UseFootLock, "default UseFootLock false, expected true");
  }

  static void CheckErrors(string missingModel) {
    Expect(!File.Exists(missingModel), missingModel + " exists");
    ExpectCreateFails(missingModel, new TrackerSettings(), Status.File, missingModel);
    // Checked before the model is read: these reach the library only at the right offsets.
    ExpectCreateFails(missingModel, new TrackerSettings { World = (World)7 },
                      Status.InvalidArgument, "options.world");
    ExpectCreateFails(missingModel, new TrackerSettings { Backend = (Backend)7 },
                      Status.InvalidArgument, "options.backend");
    // A size sage_options never had is refused before anything is read (84: between two layouts).
    Native.sage_options_init(out Options options, Options.Size);
    options.size = 84;
    IntPtr model = Utf8.Copy(missingModel);
    Status status = Native.sage_tracker_create(model, ref options, out TrackerHandle handle);
    Marshal.FreeHGlobal(model);
    Expect(status == Status.InvalidArgument && Tracker.LastError.StartsWith("options.size 84: expected "),
           "options.size 84: " + status + " '" + Tracker.LastError + "'");
    handle.Dispose();
    Expect(Native.sage_options_init(out options, 84) == Status.InvalidArgument &&
               Tracker.LastError.StartsWith("sage_options_init: size 84: expected "),
           "sage_options_init(84): '" + Tracker.LastError + "'");
    try {
      Tracker.Calibrate(missingModel, World.Amass, Standing(), missingModel + ".body.json");
      failures.Add("Calibrate(" + missingModel + "): expected SageException File");
    } catch (SageException e) {
      Expect(e.Status == Status.File && e.Message.Contains(missingModel),
             "Calibrate(" + missingModel + "): " + e.Status + " '" + e.Message + "'");
    }
    try {
      Tracker.JointName(Tracker.JointCount);
      failures.Add("JointName(22): expected ArgumentOutOfRangeException");
    } catch (ArgumentOutOfRangeException) {
    }
    Expect(Tracker.JointName(0) == "pelvis", "JointName(0) '" + Tracker.JointName(0) + "'");
    Expect(Tracker.JointName(21) == "r_wrist", "JointName(21) '" + Tracker.JointName(21) + "'");
    Expect(Tracker.StatusString(Status.NotReady) == "no body yet", "StatusString(NotReady)");
    Expect(!string.IsNullOrEmpty(Tracker.Version), "Version is empty");
  }

  // One frame of someone standing (AMASS), for Calibrate.
  static TrackedPose[] Standing() {
    var standing = new TrackedPose[3];
    standing[0].Set(0, 0, 1.6f, 0, 0, 0, 1);
    standing[1].Set(0.2f, 0, 1.0f, 0, 0, 0, 1);
    standing[2].Set(-0.2f, 0, 1.0f, 0, 0, 0, 1);
    return standing;
  }

  // Calibrate never writes its body file over the model it scales: here a copy of the model,
  // named another way ("dir/./model").
  static void CheckCalibrateKeepsTheModel(string modelPath, string outPath) {
    string copy = Path.GetFullPath(outPath + ".model.sage");
    File.Copy(modelPath, copy, true);
    string sameFile = Path.Combine(Path.GetDirectoryName(copy), ".", Path.GetFileName(copy));
    try {
      Tracker.Calibrate(copy, World.Amass, Standing(), sameFile);
      failures.Add("Calibrate(" + copy + ", bodyPath " + sameFile +
                   "): expected SageException InvalidArgument");
    } catch (SageException e) {
      Expect(e.Status == Status.InvalidArgument && e.Message.Contains(sameFile + ": is an input"),
             "Calibrate over the model: " + e.Status + " '" + e.Message + "'");
    }
    byte[] before = File.ReadAllBytes(modelPath), after = File.ReadAllBytes(copy);
    bool same = before.Length == after.Length;
    for (int i = 0; same && i < before.Length; ++i) same = before[i] == after[i];
    Expect(same, "Calibrate changed the model " + copy);
    File.Delete(copy);
  }

  static void ExpectCreateFails(string model, TrackerSettings settings, Status status,
                                string messagePart) {
    try {
      new Tracker(model, settings).Dispose();
      failures.Add("Tracker(" + model + "): expected SageException " + status);
    } catch (SageException e) {
      Expect(e.Status == status,
             "Tracker(" + model + "): Status " + e.Status + ", expected " + status);
      Expect(e.Message.Contains(messagePart),
             "Tracker(" + model + "): message '" + e.Message + "' does not name " + messagePart);
    }
  }

  static void CheckSkeleton(Tracker tracker) {
    var parents = new int[Tracker.JointCount];
    var offsets = new float[Tracker.JointCount * 3];
    tracker.GetSkeleton(parents, offsets);
    Expect(parents[0] == -1, "skeleton parents[0] " + parents[0] + ", expected -1");
    for (int j = 1; j < Tracker.JointCount; ++j)
      Expect(parents[j] >= 0 && parents[j] < j, "skeleton parents[" + j + "] " + parents[j]);
    try {
      tracker.GetSkeleton(new int[Tracker.JointCount - 1], offsets);
      failures.Add("GetSkeleton with 21 parents: expected ArgumentException");
    } catch (ArgumentException) {
    }
  }

  // replay.c's CSV: frame_index, timestamp, joint positions, local rotations, root.
  static void WriteCsv(string path, Body[] bodies, int frames) {
    CultureInfo c = CultureInfo.InvariantCulture;
    using (var output = new StreamWriter(path)) {
      output.NewLine = "\n";
      output.Write("frame_index,timestamp");
      for (int j = 0; j < Tracker.JointCount; ++j) output.Write(",j{0}_px,j{0}_py,j{0}_pz", j);
      for (int j = 0; j < Tracker.JointCount; ++j)
        output.Write(",j{0}_qx,j{0}_qy,j{0}_qz,j{0}_qw", j);
      output.WriteLine(",root_px,root_py,root_pz,root_qx,root_qy,root_qz,root_qw");
      float x, y, z, w;
      // G9 and G17 round-trip float and double, as replay.c's %.9g and %.17g do.
      Action<float> write = v => { output.Write(','); output.Write(v.ToString("G9", c)); };
      for (int t = 0; t < frames; ++t) {
        output.Write(bodies[t].frameIndex.ToString(c));
        output.Write(',');
        output.Write(bodies[t].timestamp.ToString("G17", c));
        for (int j = 0; j < Tracker.JointCount; ++j) {
          bodies[t].JointPosition(j, out x, out y, out z);
          write(x); write(y); write(z);
        }
        for (int j = 0; j < Tracker.JointCount; ++j) {
          bodies[t].LocalRotation(j, out x, out y, out z, out w);
          write(x); write(y); write(z); write(w);
        }
        bodies[t].RootPosition(out x, out y, out z);
        write(x); write(y); write(z);
        bodies[t].RootRotation(out x, out y, out z, out w);
        write(x); write(y); write(z); write(w);
        output.WriteLine();
      }
    }
  }
}

// A recording CSV read as replay.c reads it: lines starting with '#', empty lines and the
// 'timestamp' header are skipped; a row is 22 numbers (timestamp, then head, left and right
// wrist as px py pz qx qy qz qw), parsed as double, positions and rotations then cast to float.
sealed class Recording {
  public int Rows;
  public double[] Timestamps;
  public TrackedPose[] Poses;       // 3 per row: head, left wrist, right wrist
  public int[] LineNumbers;  // for messages

  public static Recording Read(string path) {
    var timestamps = new List<double>();
    var poses = new List<TrackedPose>();
    var lineNumbers = new List<int>();
    var v = new double[22];
    int lineNumber = 0;
    foreach (string line in File.ReadLines(path)) {
      ++lineNumber;
      if (line.Length == 0 || line[0] == '#' ||
          line.StartsWith("timestamp", StringComparison.Ordinal))
        continue;
      string[] fields = line.Split(',');
      int count = 0;
      while (count < 22 && count < fields.Length &&
             double.TryParse(fields[count], NumberStyles.Float, CultureInfo.InvariantCulture,
                             out v[count]))
        ++count;
      if (count != 22) {
        Console.Error.WriteLine(path + ":" + lineNumber + ": expected 22 numbers");
        continue;
      }
      timestamps.Add(v[0]);
      for (int d = 1; d < 22; d += 7) {
        var pose = new TrackedPose();
        pose.Set((float)v[d], (float)v[d + 1], (float)v[d + 2],
                 (float)v[d + 3], (float)v[d + 4], (float)v[d + 5], (float)v[d + 6]);
        poses.Add(pose);
      }
      lineNumbers.Add(lineNumber);
    }
    return new Recording {
      Rows = timestamps.Count, Timestamps = timestamps.ToArray(), Poses = poses.ToArray(),
      LineNumbers = lineNumbers.ToArray(),
    };
  }
}

}  // namespace Sage.Tests
#endif
