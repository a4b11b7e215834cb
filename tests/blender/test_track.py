"""Tracking bridge on the bpy module: validation before work, keys per chunk, report.

The renderer here is the engine tests' mock (criterion = reprojection distance of part vertices to a
known pose, read from the frame number encoded in pixel (0, 0)), so this test checks the bridge —
frames from PNG files, cameras from ``mocap_view`` objects (with a video downscale), pre-positioning,
keyframes and crash safety — not image matching (that is bench/tracker.py's job, on Cycles footage).
"""
import os
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
cv2 = pytest.importorskip("cv2")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "engine"))

from _tracker_mock import MockRenderer, two_cameras  # noqa: E402

from mocap_addon.anneal import AnnealOptions  # noqa: E402
from mocap_addon.angles import arm_angles  # noqa: E402
from mocap_addon.blender import cameras as cam_io  # noqa: E402
from mocap_addon.blender import keyframes, track_io  # noqa: E402
from mocap_addon.blender.rig_builder import build_rig_objects  # noqa: E402
from mocap_addon.errors import MocapError  # noqa: E402
from mocap_addon.jobs import take_from_dict  # noqa: E402
from mocap_addon.joints import ArmDofs  # noqa: E402
from mocap_addon.prepose import ARM_LANDMARKS, landmark_positions  # noqa: E402
from mocap_addon.rig import load_sample_rig  # noqa: E402
from mocap_addon.skeleton import identity_pose  # noqa: E402
from mocap_addon.tracker import TrackOptions  # noqa: E402

N = 6


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    d = tmp_path_factory.mktemp("take")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    rig = load_sample_rig()
    build_rig_objects(rig, "Subject", scene=scene)
    cams = two_cameras(rig)                       # stills 320x240; video frames 160x120 (scale 0.5)
    for c in cams:
        cam_io.camera_to_blender(c, c.name, scene=scene)
    arms = {s: ArmDofs(rig, s) for s in "lr"}
    t = np.linspace(0, 1, N)
    truth = {}
    for i in range(N):
        pose = identity_pose(rig)
        for k, s in enumerate("lr"):
            pose = arms[s].apply(pose, np.radians([-10 + 20 * t[i], 5, -15 + 20 * t[i], 50 + 40 * t[i],
                                                   -20 + 40 * t[i]]))[0]
        truth[i] = pose
    for c in cams:
        os.makedirs(d / c.name, exist_ok=True)
        for i in range(N):
            img = np.full((120, 160, 3), 90, np.uint8)
            img[0, 0] = i
            cv2.imwrite(str(d / c.name / f"frame_{i + 1:04d}.png"), img)
    names = [f"{b}_{s}" for s in "lr" for b in ARM_LANDMARKS]
    X = landmark_positions(rig, truth[0], names)
    rng = np.random.default_rng(0)
    views = []
    for c in cams:
        uv = (c.project(X) + 0.5) * 0.5 - 0.5 + rng.normal(0, 0.3, (len(names), 2))   # video pixels
        views.append({"name": c.name, "frames": f"{c.name}/frame_%04d.png",
                      "landmarks": {n: [float(a), float(b)] for n, (a, b) in zip(names, uv)}})
    take = {"format": "markerless-mocap/take@1", "views": views, "frame_start": 1, "frame_end": N,
            "track": ["arm_l", "arm_r"], "rig": "Subject"}
    return d, scene, rig, cams, truth, take


def _take(world, **changes):
    d, *_ , take = world
    t = dict(take)
    t.update(changes)
    return take_from_dict(t, base_dir=str(d), source=str(d / "take.json"))


def _mock(inputs, truth, fail_at=None):
    r = MockRenderer(inputs.rig, inputs.cameras, truth)
    if fail_at is not None:
        orig = r.set_frame

        def set_frame(images):
            orig(images)
            if r.frame == fail_at:
                raise RuntimeError("simulated crash")
        r.set_frame = set_frame
    return r


def _opts():
    return TrackOptions(search=AnnealOptions(method="nm", max_evals=120))


def test_track_keys_and_report(world):
    d, scene, rig, cams, truth, take = world
    inputs = track_io.prepare(_take(world), scene, _opts())
    assert [c.size for c in inputs.cameras] == [(160, 120)] * 2          # K scaled to the video
    gen = track_io.run(inputs, renderer=_mock(inputs, truth), chunk=4)
    msgs = []
    while True:
        try:
            msgs.append(next(gen).message)
        except StopIteration as stop:
            result = stop.value
            break
    assert len(msgs) == N and result.prepose is not None and result.prepose.rms_px < 2
    rep = track_io.report(inputs, result)["tracking"]
    assert rep["frames_tracked"] == N and rep["static_torso_assumed"]
    for fr in rep["frames"][1:]:
        for s in "lr":
            want = arm_angles(rig, truth[fr["frame"] - 1], s)["elbow_flexion"]
            assert abs(fr["angles_deg"][s]["elbow_flexion"] - want) < 2.0
    arm_obj = inputs.arm_obj
    b = rig.bone_names[ArmDofs(rig, "l").fore[0]]
    dp = f'pose.bones["{b}"].rotation_quaternion'
    fc = keyframes.fcurves_for(arm_obj).fcurves.find(dp, index=0)
    assert sorted(k.co[0] for k in fc.keyframe_points) == list(range(1, N + 1))
    assert "mocap_E_forearm_l" in arm_obj.keys()


def test_crash_mid_run_keeps_frames_done(world):
    d, scene, rig, cams, truth, take = world
    arm_obj = scene.objects["Subject"]
    arm_obj.animation_data_clear()
    inputs = track_io.prepare(_take(world, initial_pose="scene"), scene, _opts())
    gen = track_io.run(inputs, renderer=_mock(inputs, truth, fail_at=4), chunk=3)
    with pytest.raises(RuntimeError, match="simulated"):
        for _ in gen:
            pass
    b = rig.bone_names[ArmDofs(rig, "r").fore[0]]
    fc = keyframes.fcurves_for(arm_obj).fcurves.find(f'pose.bones["{b}"].rotation_quaternion', index=0)
    assert sorted(k.co[0] for k in fc.keyframe_points) == [1, 2, 3, 4]   # frames 1-4 done before the crash


def test_bad_inputs_fail_before_work(world, tmp_path):
    d, scene, rig, cams, truth, take = world
    bad_view = dict(take["views"][0], name="cam9")
    with pytest.raises(MocapError, match="cam9"):
        track_io.prepare(_take(world, views=[bad_view]), scene)
    with pytest.raises(MocapError, match="forearm_l.*nope"):
        track_io.prepare(_take(world, bones={"forearm_l": "nope"}), scene)
    with pytest.raises(MocapError, match="landmarks"):
        track_io.prepare(_take(world, views=[{k: v for k, v in vw.items() if k != "landmarks"}
                                             for vw in take["views"]]), scene)
    # a frame of the wrong size, then a missing frame
    p = d / "cam2" / "frame_0004.png"
    good = cv2.imread(str(p))
    cv2.imwrite(str(p), np.zeros((100, 100, 3), np.uint8))
    try:
        with pytest.raises(MocapError, match="cam2: frame 4 is 100x100"):
            track_io.prepare(_take(world), scene)
        os.remove(p)
        with pytest.raises(MocapError, match="cam2: frame 4 is missing"):
            track_io.prepare(_take(world), scene)
    finally:
        cv2.imwrite(str(p), good)
    # a rig whose bones map to no arm role
    arm = bpy.data.armatures.new("Stick")
    obj = bpy.data.objects.new("Stick", arm)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    eb = arm.edit_bones.new("bone")
    eb.head, eb.tail = (0, 0, 0), (0, 0, 1)
    bpy.ops.object.mode_set(mode='OBJECT')
    me = bpy.data.meshes.new("StickMesh")
    me.from_pydata([(0, 0, 0), (0.1, 0, 0), (0, 0, 1)], [], [(0, 1, 2)])
    mo = bpy.data.objects.new("StickMesh", me)
    scene.collection.objects.link(mo)
    mo.modifiers.new("Armature", 'ARMATURE').object = obj
    with pytest.raises(MocapError, match="upper_arm_l.*bones"):
        track_io.prepare(_take(world, rig="Stick"), scene)


def test_track_in_scene_cli_entry(world):
    d, scene, rig, cams, truth, take = world
    lines = []
    holder = {}

    class Factory:
        def __call__(self, inputs):
            holder["r"] = _mock(inputs, truth)
            return holder["r"]

    from mocap_addon.blender import track_io as tio
    orig = tio.make_renderer
    tio.make_renderer = Factory()
    try:
        rep = tio.track_in_scene(scene, _take(world), method="nelder-mead", frame_range=(2, 4),
                                 progress=lines.append, options=_opts())
    finally:
        tio.make_renderer = orig
    tr = rep["tracking"]
    assert tr["method"] == "nm" and tr["frames_tracked"] == 3 and tr["frame_start"] == 2
    assert len(lines) == 3 and lines[0].startswith("[1/3]")
    assert set(tr["frames"][0]["angles_deg"]) == {"l", "r"} and "prepose" in tr
    with pytest.raises(MocapError, match="method"):
        tio.track_in_scene(scene, _take(world), method="bfgs")


def test_stills_say_why_when_the_extension_is_not_registered():
    """With the bpy module and no ``register()`` a scene has no ``mocap`` settings: the stills cannot be
    found, and the warning says that (not that the photos are missing), and how to fix it."""
    class Rig:
        name = "Subject"

        def get(self, key):
            return "subject" if key == "mocap_generated" else None

    class Scene:   # what an unregistered process sees: no ``mocap`` attribute
        pass

    stills, warn = track_io.still_views(Scene(), Rig())
    assert stills == [] and "not registered" in warn and "ensure_registered()" in warn
