"""Bulk keyframe writing on the bpy module (slotted actions on >= 4.4, legacy before)."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mocap_addon.blender import keyframes  # noqa: E402
from mocap_addon.blender.rig_builder import build_rig_objects  # noqa: E402
from mocap_addon.joints import ArmDofs, matrix_to_quat  # noqa: E402
from mocap_addon.rig import load_sample_rig  # noqa: E402
from mocap_addon.skeleton import identity_pose, posed_joints  # noqa: E402


@pytest.fixture(scope="module")
def scene_rig():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    rig = load_sample_rig()
    arm_obj, _ = build_rig_objects(rig, "Subject", scene=bpy.context.scene)
    return rig, arm_obj


def _poses(rig, n, seed):
    rng = np.random.default_rng(seed)
    arms = [ArmDofs(rig, s) for s in "lr"]
    P = []
    for i in range(n):
        pose = identity_pose(rig)
        for a in arms:
            pose = a.apply(pose, np.radians([20, -10, 30, 60, -40]) + np.radians(rng.uniform(-25, 25, 5)))[0]
        P.append(pose)
    return np.array(P), arms


def test_keys_reproduce_engine_pose_and_replace_only_range(scene_rig):
    rig, arm_obj = scene_rig
    scene = bpy.context.scene
    poses, arms = _poses(rig, 10, 1)
    bones = {b: rig.bone_names[b] for a in arms for b in a.bones}
    frames = np.arange(1, 11)
    crit = np.linspace(3, 5, 10)
    keyframes.write_pose_keys(arm_obj, frames, poses, bones, props={"forearm_l": crit})
    act = arm_obj.animation_data.action
    fcs = keyframes.fcurves_for(arm_obj).fcurves
    if bpy.app.version >= (4, 4, 0):
        assert arm_obj.animation_data.action_slot is not None and len(act.layers) == 1
    dp = f'pose.bones["{rig.bone_names[arms[0].fore[0]]}"].rotation_quaternion'
    assert len(fcs.find(dp, index=0).keyframe_points) == 10
    # evaluated Blender pose == engine pose: bone world positions agree with engine FK
    for f in (1, 6, 10):
        scene.frame_set(int(f))
        h, t = posed_joints(rig, poses[f - 1])
        for b in list(bones)[:4] + [arms[1].fore[-1]]:
            pb = arm_obj.pose.bones[rig.bone_names[b]]
            assert np.allclose(np.array(pb.tail), t[b], atol=1e-5), (f, pb.name)
        assert abs(arm_obj["mocap_E_forearm_l"] - crit[f - 1]) < 1e-5
    # re-track frames 4..6: only those change
    before = {f: keyframes.read_pose_keys(arm_obj, [f], rig.bone_names[arms[0].fore[0]])[0] for f in range(1, 11)}
    new, _ = _poses(rig, 3, 99)
    keyframes.write_pose_keys(arm_obj, [4, 5, 6], new, bones, props={"forearm_l": [9, 9, 9]})
    assert len(fcs.find(dp, index=0).keyframe_points) == 10
    for f in range(1, 11):
        q = keyframes.read_pose_keys(arm_obj, [f], rig.bone_names[arms[0].fore[0]])[0]
        if 4 <= f <= 6:
            want = matrix_to_quat(new[f - 4, arms[0].fore[0]])
            assert min(np.abs(q - want).max(), np.abs(q + want).max()) < 1e-5
        else:
            assert np.allclose(q, before[f], atol=1e-6)
    pfc = fcs.find('["mocap_E_forearm_l"]', index=0)
    vals = [pfc.evaluate(f) for f in range(1, 11)]
    assert np.allclose(vals, list(crit[:3]) + [9, 9, 9] + list(crit[6:]), atol=1e-5)


def test_quaternion_sign_continuity(scene_rig):
    rig, arm_obj = scene_rig
    b = rig.bone_index("wrist.L")
    n = 12
    ang = np.radians(np.linspace(150, 210, n))           # crosses 180 deg: raw w changes sign
    poses = np.repeat(identity_pose(rig)[None], n, axis=0)
    c, s = np.cos(ang), np.sin(ang)
    poses[:, b] = np.stack([np.stack([c, -s, 0 * c], -1), np.stack([s, c, 0 * c], -1),
                            np.stack([0 * c, 0 * c, 1 + 0 * c], -1)], axis=1)
    raw = matrix_to_quat(poses[:, b])
    assert np.any(np.sum(raw[1:] * raw[:-1], axis=1) < 0)  # the input does flip
    keyframes.write_pose_keys(arm_obj, np.arange(20, 20 + n), poses, {b: "wrist.L"})
    q = keyframes.read_pose_keys(arm_obj, np.arange(20, 20 + n), "wrist.L")
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)
    assert np.allclose(np.abs(np.sum(q * raw, axis=1)), 1, atol=1e-6)
