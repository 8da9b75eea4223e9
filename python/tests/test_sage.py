"""The `sage` Python module against the `sage` command on the same inputs.

Inputs: the shipped model, the first seconds of the example recording, and a prepared sequence
made by `sage prepare bvh` from a small generated BVH (Bandai-Namco naming, centimetres, 30 fps).
"""
import errno
import json
import math
import os
import pathlib
import subprocess

import numpy as np
import pytest

import sage

SOURCE = os.environ.get("SAGE_SOURCE_DIR", os.path.join(os.path.dirname(__file__), "..", ".."))
BINARY = os.environ.get("SAGE_BINARY", os.path.join(SOURCE, "build", "sage"))
MODEL = os.path.join(SOURCE, "models", "sage-small.sage")
RECORDING = os.path.join(SOURCE, "examples", "walk-elderly.csv")


def run(*args):
    done = subprocess.run([BINARY, "-q", *args], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done


def bandai_bvh(frames=90, fps=30):
    """A walking-like Bandai-Namco BVH: root translation, every joint swinging on a sine."""
    joints = [("Hips", None, (0, 90, 0)), ("Spine", "Hips", (0, 15, 0)),
              ("Chest", "Spine", (0, 10, 0)), ("Neck", "Chest", (0, 15, 0)),
              ("Head", "Neck", (0, 8, 0))]
    for side, sx in (("L", 1), ("R", -1)):
        joints += [("Shoulder_" + side, "Chest", (4 * sx, 12, 0)),
                   ("UpperArm_" + side, "Shoulder_" + side, (12 * sx, 0, 0)),
                   ("LowerArm_" + side, "UpperArm_" + side, (25 * sx, 0, 0)),
                   ("Hand_" + side, "LowerArm_" + side, (22 * sx, 0, 0))]
    for side, sx in (("L", 1), ("R", -1)):
        joints += [("UpperLeg_" + side, "Hips", (9 * sx, -5, 0)),
                   ("LowerLeg_" + side, "UpperLeg_" + side, (0, -40, 0)),
                   ("Foot_" + side, "LowerLeg_" + side, (0, -40, 0)),
                   ("Toes_" + side, "Foot_" + side, (0, -5, 12))]
    names = [j[0] for j in joints]
    children = {n: [j[0] for j in joints if j[1] == n] for n in names}
    lines, order = ["HIERARCHY"], []

    def emit(name, depth):
        pad = "\t" * depth
        parent, offset = next((j[1], j[2]) for j in joints if j[0] == name)
        lines.append(pad + ("ROOT " if parent is None else "JOINT ") + name)
        lines.append(pad + "{")
        lines.append(pad + "\tOFFSET %g %g %g" % offset)
        channels = "Zrotation Xrotation Yrotation"
        if parent is None:
            channels = "Xposition Yposition Zposition " + channels
        lines.append(pad + "\tCHANNELS %d %s" % (len(channels.split()), channels))
        order.append(name)
        if not children[name]:
            lines.extend([pad + "\tEnd Site", pad + "\t{", pad + "\t\tOFFSET 0 5 0", pad + "\t}"])
        for child in children[name]:
            emit(child, depth + 1)
        lines.append(pad + "}")

    emit("Hips", 0)
    lines += ["MOTION", "Frames: %d" % frames, "Frame Time: %.7f" % (1.0 / fps)]
    for t in range(frames):
        time = t / fps
        row = [40 * time, 90 + 2 * math.sin(4 * time), 0]
        for i, _ in enumerate(order):
            row += [10 * math.sin(2 * time + i), 15 * math.sin(3 * time + 0.5 * i), 5 * math.cos(time + i)]
        lines.append(" ".join("%.5f" % v for v in row))
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def model():
    return sage.Model(MODEL)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """The first 2.5 s of the example recording: enough for every comparison, quick to infer."""
    lines = open(RECORDING).read().splitlines(keepends=True)
    header = [line for line in lines if line[0] in "#t"]
    rows = [line for line in lines if line[0] not in "#t\n"]
    path = tmp_path_factory.mktemp("recording") / "walk.csv"
    path.write_text("".join(header + rows[:150]))
    return str(path)


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    folder = tmp_path_factory.mktemp("prepared")
    (folder / "walk.bvh").write_text(bandai_bvh(frames=48))
    run("prepare", "bvh", "--input", str(folder / "walk.bvh"), "--output", str(folder / "data"))
    [path] = list((folder / "data").rglob("*.npz"))
    return str(path)


def test_infer_of_a_recording_equals_the_cli(model, recording, tmp_path):
    out = tmp_path / "cli.npy"
    run("infer", "--model", MODEL, "--input", recording, "--output", str(out))
    prediction = model.infer(recording)
    assert prediction.locked
    assert prediction.rotation_6d.shape == (np.load(out).shape[0], 132)
    np.testing.assert_allclose(prediction.rotation_6d, np.load(out), atol=1e-6)


def test_infer_writes_the_clis_files(model, recording, tmp_path):
    for ext in ("npz", "glb"):
        run("infer", "--model", MODEL, "--input", recording, "--output", str(tmp_path / ("cli." + ext)))
        model.infer(recording, output=str(tmp_path / ("py." + ext)))
    cli, ours = np.load(tmp_path / "cli.npz"), np.load(tmp_path / "py.npz")
    for key in ("poses", "trans", "skeleton_offsets"):
        np.testing.assert_allclose(ours[key], cli[key], atol=1e-6)
    assert (tmp_path / "py.glb").read_bytes() == (tmp_path / "cli.glb").read_bytes()
    with pytest.raises(sage.Error, match="unknown output format"):
        model.infer(recording, output=str(tmp_path / "x.fbx"))


def test_infer_without_ik_equals_the_cli(model, recording, tmp_path):
    out = tmp_path / "cli.npy"
    run("infer", "--model", MODEL, "--input", recording, "--output", str(out), "--no-ik")
    prediction = model.infer(recording, ik=False)
    assert not prediction.locked
    np.testing.assert_allclose(prediction.rotation_6d, np.load(out), atol=1e-6)


def test_foot_lock_off_equals_the_cli_and_the_lock_turns_only_the_legs(model, recording, tmp_path):
    out = tmp_path / "cli.npy"
    run("infer", "--model", MODEL, "--input", recording, "--output", str(out), "--no-foot-lock")
    free = model.infer(recording, foot_lock=False)
    assert not free.feet_locked
    np.testing.assert_allclose(free.rotation_6d, np.load(out), atol=1e-6)
    locked = model.infer(recording)
    assert locked.feet_locked
    a, b = locked.rotation_6d.reshape(-1, 22, 6), free.rotation_6d.reshape(-1, 22, 6)
    legs = [1, 2, 4, 5, 7, 8]  # hips, knees, ankles
    rest = [j for j in range(22) if j not in legs]
    np.testing.assert_array_equal(a[:, rest], b[:, rest])
    assert np.abs(a[:, legs] - b[:, legs]).max() > 1e-3
    # No sole under the floor: the toes stay at least their flat-foot height (4 cm) up.
    assert locked.joint_positions[:, [10, 11], 2].min() >= 0.04 - 1e-6


def test_smoothing_off_equals_the_clis_no_smoothing(model, recording, tmp_path):
    out = tmp_path / "cli.npy"
    run("infer", "--model", MODEL, "--input", recording, "--output", str(out), "--no-ik",
        "--no-smoothing")
    raw = model.infer(recording, ik=False, smoothing=False)
    np.testing.assert_allclose(raw.rotation_6d, np.load(out), atol=1e-6)
    # The shipped model smooths the pelvis (joint 0) and leaves the wrists (20, 21) as predicted.
    smoothed = model.infer(recording, ik=False).rotation_6d.reshape(-1, 22, 6)
    raw = raw.rotation_6d.reshape(-1, 22, 6)
    assert np.abs(smoothed[:, 0] - raw[:, 0]).max() > 1e-3
    np.testing.assert_array_equal(smoothed[:, 20:], raw[:, 20:])


def test_an_array_gives_the_same_motion_as_its_npy_file(model, sequence, tmp_path):
    sparse = np.load(sequence)["sparse"]
    np.save(tmp_path / "sparse.npy", sparse)
    from_array = model.infer(sparse)
    from_file = model.infer(str(tmp_path / "sparse.npy"))
    np.testing.assert_array_equal(from_array.rotation_6d, from_file.rotation_6d)
    assert from_array.joint_positions.shape == (sparse.shape[0], 22, 3)


def test_the_placed_body_has_its_head_and_wrists_on_the_tracked_points(model, sequence):
    data = np.load(sequence)
    prediction = model.infer(data["sparse"])
    joints = prediction.joint_positions
    # The sparse input's observed joints: head (15), wrists (20, 21), in the world (z-up).
    observed = data["joints_world"][:, [15, 20, 21]]
    head = np.linalg.norm(joints[:, 15] - observed[:, 0], axis=-1)
    assert head.max() < 1e-4
    # The lock brings both wrists closer to their tracked points (the generated body's arms
    # differ from the model's, so not every target is in reach).
    def wrist_errors(p):
        return np.linalg.norm(p.joint_positions[:, [20, 21]] - observed[:, 1:], axis=-1).mean(0)
    locked, free = wrist_errors(prediction), wrist_errors(model.infer(data["sparse"], ik=False))
    assert (locked < free).all(), (locked, free)
    # Rotations are proper: orthonormal with determinant 1.
    R = prediction.local_rotations
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-6)


def test_metrics_equal_the_cli(model, sequence, tmp_path):
    prediction = model.infer(sequence, ik=False)
    np.save(tmp_path / "pred.npy", prediction.rotation_6d)
    run("metrics", "--data", sequence, "--prediction", str(tmp_path / "pred.npy"),
        "--json", str(tmp_path / "m.json"))
    cli = json.loads((tmp_path / "m.json").read_text())["summary"]
    ours = sage.metrics(sequence, prediction.rotation_6d)
    assert set(ours) <= set(cli)
    for key, value in ours.items():
        assert value == pytest.approx(cli[key], rel=1e-6, abs=1e-9), key
    assert sage.metrics(sequence, str(tmp_path / "pred.npy")) == ours
    assert ours["mpjpe"] > 0
    foot = {"pred_foot_skate", "gt_foot_skate", "pred_contact", "gt_contact", "contact_precision",
            "contact_recall", "pred_penetration", "gt_penetration", "pred_float_bob", "gt_float_bob",
            "pred_foot_height", "gt_foot_height"}
    assert foot <= set(ours)
    assert 0 <= ours["contact_precision"] <= 1 and 0 <= ours["contact_recall"] <= 1


def test_tracker_streams_bodies_on_the_pushed_head(recording, tmp_path):
    tracker = sage.Tracker(MODEL)
    assert tracker.body() is None
    rows = [r for r in open(recording) if r[0] not in "#t\n"]
    frames = set()
    for row in rows[:60]:
        v = np.array([float(x) for x in row.split(",")])
        status = tracker.push(v[0], v[1:8], v[8:15], v[15:22])
        assert status in ("accepted", "buffered")
        body = tracker.body()
        if body is None:
            continue
        frames.add(body["frame_index"])
        assert body["joint_positions"].shape == (22, 3)
        assert body["local_rotations"].shape == (22, 4)
    assert len(frames) > 40
    np.testing.assert_allclose(body["joint_positions"][15], v[1:4], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(body["local_rotations"], axis=-1), 1, atol=1e-5)
    parents, offsets = tracker.skeleton()
    assert parents[0] == -1 and parents[15] == 12 and offsets.shape == (22, 3)
    assert sage.joint_names[15] == "head"
    tracker.reset()
    assert tracker.body() is None
    # Pushes at the thread's own policy (realtime_priority=0) give the same bodies.
    plain = sage.Tracker(MODEL, realtime_priority=0)
    for t in (tracker, plain):
        for row in rows[:30]:
            v = np.array([float(x) for x in row.split(",")])
            t.push(v[0], v[1:8], v[8:15], v[15:22])
    np.testing.assert_array_equal(tracker.body()["joint_positions"], plain.body()["joint_positions"])


def test_a_body_file_scales_the_body_as_the_cli_does(model, recording, tmp_path):
    body = tmp_path / "body.json"
    run("calibrate", recording, "-o", str(body), "--model", MODEL, "--seconds", "2")
    scale = json.loads(body.read_text())["scale"]
    run("infer", "--model", MODEL, "--input", recording, "--output", str(tmp_path / "cli.npz"),
        "--body", str(body))
    model.infer(recording, body=str(body), output=str(tmp_path / "py.npz"))
    cli, ours = np.load(tmp_path / "cli.npz"), np.load(tmp_path / "py.npz")
    for key in ("poses", "trans", "skeleton_offsets"):
        np.testing.assert_allclose(ours[key], cli[key], atol=1e-6)
    np.testing.assert_allclose(ours["skeleton_offsets"], scale * model.skeleton_offsets, atol=1e-6)
    _, plain = sage.Tracker(MODEL).skeleton()
    _, fitted = sage.Tracker(MODEL, body=str(body)).skeleton()
    np.testing.assert_allclose(fitted, scale * plain, atol=1e-5)


def test_backend_names_are_the_engines_table():
    assert sage.backends == ["auto", "generic", "avx2", "avx512", "avx512-bf16", "neon", "avx512-q7"]
    available = sage.available_backends()
    assert available[0] == "generic" and set(available) <= set(sage.backends)
    sage.Tracker(MODEL, backend=available[-1])
    with pytest.raises(sage.Error, match="unknown backend 'fast'"):
        sage.Tracker(MODEL, backend="fast")


def test_errors_are_python_exceptions_with_the_projects_messages(model, tmp_path):
    missing = str(tmp_path / "missing.sage")
    with pytest.raises(sage.FileError, match="missing.sage") as caught:
        sage.Model(missing)
    assert isinstance(caught.value, OSError) and isinstance(caught.value, sage.Error)
    with pytest.raises(sage.Error, match="at least 20 frames"):
        model.infer(np.zeros((5, 54), np.float32))
    with pytest.raises(sage.Error, match="54 sparse features"):
        model.infer(np.zeros((30, 50), np.float32))
    bad = np.zeros((30, 54), np.float32)
    bad[3, 4] = np.nan
    with pytest.raises(sage.Error, match="NaN"):
        model.infer(bad)
    tracker = sage.Tracker(MODEL)
    with pytest.raises(sage.Error, match="head"):
        tracker.push(0.0, [0, 0, 1.6, 0, 0, 0], [0] * 7, [0] * 7)
    with pytest.raises(sage.Error, match="world"):
        sage.Tracker(MODEL, world="zup")
    with pytest.raises(sage.Error, match="realtime_priority"):
        sage.Tracker(MODEL, realtime_priority=100)


def test_an_array_past_two_hours_is_refused_before_any_copy(model, sequence):
    # A broadcast view: 1e7 frames with 4 bytes behind them.
    huge = np.broadcast_to(np.float32(0), (10_000_000, 54))
    with pytest.raises(sage.Error, match=r"^input=: 10000000 frames is more than the 432000 \(two hours"):
        model.infer(huge)
    with pytest.raises(sage.Error, match=r"^prediction=: 10000000 frames is more than the 432000"):
        sage.metrics(sequence, np.broadcast_to(np.float32(0), (10_000_000, 132)))


def test_init_noise_sigma_outside_0_to_10_is_refused(model, recording):
    for sigma in (float("nan"), float("inf"), -0.5, 10.5):
        with pytest.raises(sage.Error, match=r"^init_noise_sigma=: expected a value in \[0, 10\]"):
            model.infer(recording, init_noise_sigma=sigma)
    with pytest.raises(sage.Error, match="got nan"):
        model.infer(np.zeros((30, 54), np.float32), init_noise_sigma=float("nan"))


class FsPath:
    """A path-like object that is no pathlib.Path: only os.fspath knows its path."""

    def __init__(self, path):
        self.path = str(path)

    def __fspath__(self):
        return self.path


def test_paths_may_be_any_path_like(model, recording, sequence, tmp_path):
    loaded = sage.Model(pathlib.Path(MODEL))
    assert loaded.path == MODEL
    out = tmp_path / "out.npy"
    prediction = loaded.infer(FsPath(recording), output=out, body=None, skeleton=None)
    np.testing.assert_array_equal(np.load(out), prediction.rotation_6d)
    np.testing.assert_array_equal(prediction.rotation_6d, model.infer(recording).rotation_6d)
    _, offsets = sage.Tracker(FsPath(MODEL), skeleton=None).skeleton()
    _, expected = sage.Tracker(MODEL).skeleton()
    np.testing.assert_array_equal(offsets, expected)
    model.infer(pathlib.Path(sequence), output=FsPath(tmp_path / "seq.npy"))
    assert sage.metrics(pathlib.Path(sequence), FsPath(tmp_path / "seq.npy")) == \
        sage.metrics(sequence, str(tmp_path / "seq.npy"))


def test_a_missing_file_is_a_file_not_found_error_with_errno_and_filename(model, sequence, tmp_path):
    missing = tmp_path / "missing"
    calls = {
        str(missing) + ".sage": lambda path: sage.Model(path),
        str(missing) + ".model": lambda path: sage.Tracker(pathlib.Path(path)),
        str(missing) + ".csv": lambda path: model.infer(path),
        str(missing) + ".npz": lambda path: model.infer(np.zeros((30, 54), np.float32), skeleton=path),
        str(missing) + ".json": lambda path: sage.Tracker(MODEL, body=path),
        str(missing) + ".seq.npz": lambda path: sage.metrics(path, np.zeros((30, 132), np.float32)),
        str(missing) + ".npy": lambda path: sage.metrics(sequence, path),
    }
    for path, call in calls.items():
        with pytest.raises(FileNotFoundError) as caught:
            call(path)
        error = caught.value
        assert (error.errno, error.filename) == (errno.ENOENT, path)
        assert isinstance(error, sage.FileError) and isinstance(error, sage.Error)
        assert str(error) == "[Errno 2] No such file or directory: '%s'" % path


def test_messages_name_the_python_argument(model, recording, tmp_path):
    with pytest.raises(sage.Error, match="^frame=: unknown frame 'zup', expected amass, openxr or unity"):
        model.infer(recording, frame="zup")
    with pytest.raises(sage.Error, match=r"^frame=: applies to tracker recordings \(.csv, .json\), not to an "
                                         "array of sparse features"):
        model.infer(np.zeros((30, 54), np.float32), frame="openxr")
    with pytest.raises(sage.Error, match="^device=: unknown device 'gpu'"):
        sage.Model(MODEL, device="gpu")
    features = tmp_path / "features.npy"
    np.save(features, np.zeros((30, 54), np.float32))
    with pytest.raises(sage.Error, match="^output= .*features.npy: is an input of this command"):
        model.infer(features, output=features)


def test_every_public_method_and_property_has_a_docstring():
    undocumented = []
    for cls in (sage.Model, sage.Tracker, sage.Prediction):
        for name, member in vars(cls).items():
            # Prediction is made by Model.infer only: its __init__ is pybind11's refusal.
            if name.startswith("_") and (name != "__init__" or cls is sage.Prediction):
                continue
            doc = member.__doc__ or ""
            # pybind11 puts the signature first: the text is what follows it.
            text = doc if isinstance(member, property) else doc.partition("\n")[2]
            if not text.strip():
                undocumented.append(cls.__name__ + "." + name)
    for function in (sage.metrics,):
        if not function.__doc__.partition("\n")[2].strip():
            undocumented.append(function.__name__)
    assert undocumented == []
