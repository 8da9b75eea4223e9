// SageBody: drives a 22-joint SMPL rig from the headset and wrist Transforms with the SAGE
// tracker. The rig's joints either come from the inspector (SMPL order), or are found among this
// object's descendants by their SMPL names, or, when there are none, are built as small spheres
// from the model's skeleton. A rig of your own must have the model's rest pose: every joint's
// axes aligned with the root's (retarget for other avatars). Keep this object unscaled: the
// skeleton is in metres.
using System.IO;
using Sage;
using UnityEngine;

public class SageBody : MonoBehaviour {
  [Tooltip("The model file, in Assets/StreamingAssets")]
  public string modelFile = "sage-small.sage";

  [Tooltip("The headset")]
  public Transform head;

  [Tooltip("Wrist targets: children of the controllers, at the wrist joint, not the controller")]
  public Transform leftWrist, rightWrist;

  [Tooltip("SMPL joint order; empty entries are found among the descendants by joint name")]
  public Transform[] joints = new Transform[Tracker.JointCount];

  Tracker tracker;
  // Fields, not locals: Update passes them by reference and allocates nothing.
  TrackedPose headPose, leftPose, rightPose;
  Body body;

  void Start() {
    try {
      tracker = new Tracker(Path.Combine(Application.streamingAssetsPath, modelFile),
                            new TrackerSettings { World = World.Unity });
    } catch (SageException e) {
      Debug.LogError("SAGE: " + e.Message, this);
      enabled = false;
      return;
    }
    if (!FindJoints()) BuildJoints();
  }

  // True when every joint is assigned or found by name.
  bool FindJoints() {
    var descendants = GetComponentsInChildren<Transform>();
    int found = 0;
    for (int j = 0; j < Tracker.JointCount; ++j) {
      if (joints[j] == null) {
        string name = Tracker.JointName(j);
        foreach (Transform t in descendants)
          if (t.name == name) joints[j] = t;
      }
      if (joints[j] != null) ++found;
    }
    if (found != 0 && found != Tracker.JointCount)
      Debug.LogWarning("SAGE: only " + found + " of " + Tracker.JointCount +
                       " joints found; building a rig", this);
    return found == Tracker.JointCount;
  }

  // The model's skeleton as a hierarchy: each joint at its rest offset from its parent.
  void BuildJoints() {
    var parents = new int[Tracker.JointCount];
    var offsets = new float[Tracker.JointCount * 3];
    tracker.GetSkeleton(parents, offsets);
    for (int j = 0; j < Tracker.JointCount; ++j) {
      var joint = new GameObject(Tracker.JointName(j)).transform;
      joint.SetParent(j == 0 ? transform : joints[parents[j]], false);
      joint.localPosition = new Vector3(offsets[3 * j], offsets[3 * j + 1], offsets[3 * j + 2]);
      // The marker is a child so that its scale does not scale the joints below.
      var marker = GameObject.CreatePrimitive(PrimitiveType.Sphere);
      Destroy(marker.GetComponent<Collider>());
      marker.transform.SetParent(joint, false);
      marker.transform.localScale = Vector3.one * 0.05f;
      joints[j] = joint;
    }
  }

  static void SetPose(ref TrackedPose pose, Transform t) {
    Vector3 p = t.position;
    Quaternion q = t.rotation;
    pose.Set(p.x, p.y, p.z, q.x, q.y, q.z, q.w);
  }

  void Update() {
    SetPose(ref headPose, head);
    SetPose(ref leftPose, leftWrist);
    SetPose(ref rightPose, rightWrist);
    // Milliseconds of network time on this thread; see the README for pushing from a worker.
    tracker.Push(Time.timeAsDouble, in headPose, in leftPose, in rightPose);
    if (!tracker.TryGetBody(ref body)) return;

    float x, y, z, w;
    // The root in the world; every other joint relative to its parent.
    body.RootPosition(out x, out y, out z);
    joints[0].position = new Vector3(x, y, z);
    body.RootRotation(out x, out y, out z, out w);
    joints[0].rotation = new Quaternion(x, y, z, w);
    for (int j = 1; j < Tracker.JointCount; ++j) {
      body.LocalRotation(j, out x, out y, out z, out w);
      joints[j].localRotation = new Quaternion(x, y, z, w);
    }
  }

  void OnDestroy() {
    if (tracker != null) tracker.Dispose();
  }
}
