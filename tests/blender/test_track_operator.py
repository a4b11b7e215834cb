"""``mocap.track`` (blocking path, as from a script / background) on scene settings, mock renderer."""
import os
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
cv2 = pytest.importorskip("cv2")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "engine"))

from mocap_ui_util import fresh_scene, submodule  # noqa: E402
from _tracker_mock import MockRenderer, two_cameras  # noqa: E402


def test_track_operator_blocking(tmp_path, monkeypatch):
    track_io = submodule("mocap_addon.blender.track_io")
    rig_builder = submodule("mocap_addon.blender.rig_builder")
    cam_io = submodule("mocap_addon.blender.cameras")
    from mocap_addon.joints import ArmDofs
    from mocap_addon.skeleton import identity_pose
    scene = fresh_scene()
    from mocap_addon.rig import load_sample_rig
    rig = load_sample_rig()
    arm_obj, mesh_obj = rig_builder.build_rig_objects(rig, "Subject", scene=scene)
    cams = two_cameras(rig)
    truth = {}
    for i in range(4):
        pose = identity_pose(rig)
        for s in "lr":
            pose = ArmDofs(rig, s).apply(pose, np.radians([0, 0, 0, 30 + 10 * i, 0]))[0]
        truth[i] = pose
    st = scene.mocap
    st.subject_armature = arm_obj
    for c in cams:
        obj = cam_io.camera_to_blender(c, c.name, scene=scene)
        os.makedirs(tmp_path / c.name)
        for i in range(4):
            img = np.full((240, 320, 3), 80, np.uint8)
            img[0, 0] = i
            cv2.imwrite(str(tmp_path / c.name / f"f_{i + 1:04d}.png"), img)
        v = st.views.add()
        v.name = c.name
        v.camera = obj
        v.frames_path = str(tmp_path / c.name / "f_%04d.png")
    st.frame_start, st.frame_end = 1, 4
    st.initial_pose = 'SCENE'
    generic, _ = rig_builder.build_rig_objects(rig, "Generic", scene=scene)
    st.armature = generic
    st.apply_to_generic = True
    assert bpy.ops.mocap.track.poll()
    made = []

    def fake_renderer(inputs):
        made.append(MockRenderer(inputs.rig, inputs.cameras, truth))
        return made[-1]

    monkeypatch.setattr(track_io, "make_renderer", fake_renderer)
    assert bpy.ops.mocap.track(method='nm', max_evals=60) == {'FINISHED'}
    assert made and made[0].n_evals > 0
    from mocap_addon.tracker import DEFAULT_ANCHOR, DEFAULT_ANCHOR_KEYFRAMES, DEFAULT_REGION
    props = bpy.ops.mocap.track.get_rna_type().properties
    assert props["anchor"].default == pytest.approx(DEFAULT_ANCHOR)   # the redo panel's default is the engine's
    assert props["anchor_keyframes"].default == DEFAULT_ANCHOR_KEYFRAMES
    assert (props["anchor"].hard_min, props["anchor"].hard_max) == (0.0, 1.0)   # the engine's valid range
    assert props["anchor_keyframes"].hard_min == 1
    assert props["region"].default == pytest.approx(DEFAULT_REGION)
    assert (props["region"].hard_min, props["region"].hard_max) == (0.0, 1.0)
    from mocap_addon.tracker import DEFAULT_ANCHOR_DETAIL, DEFAULT_STILLS, STILLS_MODES
    assert props["anchor_detail"].default == pytest.approx(DEFAULT_ANCHOR_DETAIL)
    assert (props["anchor_detail"].hard_min, props["anchor_detail"].hard_max) == (0.0, 1.0)
    assert props["stills"].default == DEFAULT_STILLS
    from mocap_addon.tracker import DEFAULT_EDGES
    assert props["edges"].default == pytest.approx(DEFAULT_EDGES)
    assert props["edges"].hard_min == 0.0
    from mocap_addon.tracker import DEFAULT_FOREARM_EDGE_GAIN
    assert props["forearm_edge_gain"].default == pytest.approx(DEFAULT_FOREARM_EDGE_GAIN)
    assert props["forearm_edge_gain"].hard_min == 0.0
    from mocap_addon.tracker import DEFAULT_EDGE_VISIBILITY
    assert props["edge_visibility"].default == DEFAULT_EDGE_VISIBILITY
    from mocap_addon.tracker import DEFAULT_CROSS_VIEW
    assert props["cross_view"].default == pytest.approx(DEFAULT_CROSS_VIEW)
    assert (props["cross_view"].hard_min, props["cross_view"].hard_max) == (0.0, 1.0)
    assert sorted(i.identifier for i in props["stills"].enum_items) == sorted(STILLS_MODES)
    from mocap_addon.tracker import DEFAULT_SKINNING, SKINNING_MODES
    assert props["skinning"].default == DEFAULT_SKINNING
    assert sorted(i.identifier for i in props["skinning"].enum_items) == sorted(SKINNING_MODES)
    from mocap_addon.tracker import DEFAULT_PRIOR_VELOCITY
    assert props["prior_velocity"].default == pytest.approx(DEFAULT_PRIOR_VELOCITY)
    from mocap_addon.tracker import TRACK_SEARCH_DEFAULTS
    assert props["method"].default == TRACK_SEARCH_DEFAULTS["method"]
    from mocap_addon.tracker import DEFAULT_RESCUE
    assert props["rescue"].default == pytest.approx(DEFAULT_RESCUE)
    assert (props["prior_velocity"].hard_min, props["prior_velocity"].hard_max) == (0.0, 1.0)
    assert "Tracked 4 frames" in st.last_report
    fcs = track_io.keyframes.fcurves_for(arm_obj).fcurves
    b = rig.bone_names[ArmDofs(rig, "l").fore[0]]
    fc = fcs.find(f'pose.bones["{b}"].rotation_quaternion', index=0)
    assert len(fc.keyframe_points) == 4
    # "Also key the generic rig": the same keys on the generic rig
    gfc = track_io.keyframes.fcurves_for(generic).fcurves.find(f'pose.bones["{b}"].rotation_quaternion', index=0)
    assert gfc is not None and len(gfc.keyframe_points) == 4
    # the run's report (the CLI's report.json section) is kept in a text datablock
    import json
    rep = json.loads(bpy.data.texts["mocap_track_report.json"].as_string())
    assert rep["tracking"]["frames_tracked"] == 4 and len(rep["tracking"]["frames"]) == 4
    assert "mocap_track_report.json" in st.last_report
    # asking for the generic rig's keys without a generic rig: a clear error, nothing tracked
    st.armature = None
    with pytest.raises(RuntimeError, match="Also key the generic rig: the scene names no generic rig"):
        bpy.ops.mocap.track(method='nm', max_evals=20)
    st.apply_to_generic = False
    # bad input -> the operator reports and cancels, nothing tracked
    st.frame_start, st.frame_end = 3, 9
    with pytest.raises(RuntimeError, match="frame 5 is missing"):
        bpy.ops.mocap.track(method='nm', max_evals=20)
