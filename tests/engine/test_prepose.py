"""Pre-positioning from first-frame landmarks (2 views and 1 view)."""
import numpy as np
import pytest

from mocap_addon.angles import arm_angles
from mocap_addon.errors import MocapError
from mocap_addon.joints import ArmDofs
from mocap_addon.prepose import ARM_LANDMARKS, TORSO_LANDMARKS, landmark_positions, prepose
from mocap_addon.skeleton import identity_pose

from _tracker_mock import two_cameras


def _truth(rig):
    pose = identity_pose(rig)
    for s, p in (("l", [30, -20, 25, 75, 40]), ("r", [-15, 25, -30, 50, -35])):
        pose = ArmDofs(rig, s).apply(pose, np.radians(p))[0]
    return pose


def _clicks(rig, cams, pose, sigma, seed=0):
    rng = np.random.default_rng(seed)
    names = [f"{b}_{s}" for s in "lr" for b in ARM_LANDMARKS] + list(TORSO_LANDMARKS)
    X = landmark_positions(rig, pose, names)
    out = {}
    for c in cams:
        uv = c.project(X) + rng.normal(0, sigma, (len(names), 2))
        out[c.name] = {n: tuple(p) for n, p in zip(names, uv)}
    return out


@pytest.mark.parametrize("n_views", [2, 1])
def test_prepose_recovers_arm_angles(sample_rig, n_views):
    cams = two_cameras(sample_rig)[:n_views]
    truth = _truth(sample_rig)
    res = prepose(sample_rig, cams, _clicks(sample_rig, cams, truth, 0.5), identity_pose(sample_rig))
    assert res.rms_px < 2.0
    for s in "lr":
        a, b = arm_angles(sample_rig, res.pose, s), arm_angles(sample_rig, truth, s)
        assert abs(a["elbow_flexion"] - b["elbow_flexion"]) < (3 if n_views == 2 else 6), (s, a, b)
        assert abs(a["shoulder_elevation"] - b["shoulder_elevation"]) < (3 if n_views == 2 else 6)
    # never the truth itself, but close; the rest pose is far
    start_err = abs(arm_angles(sample_rig, identity_pose(sample_rig), "l")["elbow_flexion"]
                    - arm_angles(sample_rig, truth, "l")["elbow_flexion"])
    assert start_err > 20
    assert res.torso_px is not None and res.torso_px < 3
    assert (len(res.points3d) > 0) == (n_views == 2)


def test_prepose_needs_elbow_and_wrist(sample_rig):
    cams = two_cameras(sample_rig)
    clicks = _clicks(sample_rig, cams, _truth(sample_rig), 0.5)
    for c in clicks.values():
        for n in ("elbow_r", "wrist_r", "thumb_tip_r", "finger_tip_r"):
            c.pop(n)
    with pytest.raises(MocapError, match="right arm.*elbow_r.*initial_pose"):
        prepose(sample_rig, cams, clicks, identity_pose(sample_rig))
