"""Anatomical arm angles (ARCHITECTURE.md section 5) on the sample rig: closed-form cases, round trips."""
import numpy as np
import pytest

from mocap_addon.angles import ANGLE_NAMES, arm_angles, arm_pose, all_arm_angles, neutral_pose
from mocap_addon.errors import MocapError
from mocap_addon.motions import MOTIONS, make_motion, sample_tracks
from mocap_addon.rig import load_sample_rig
from mocap_addon.skeleton import identity_pose, posed_joints, skin


@pytest.fixture(scope="module")
def rig():
    return load_sample_rig()


def _joints(rig, pose, side):
    h, t = posed_joints(rig, pose)
    S = "L" if side == "l" else "R"
    sh, el, wr = (h[rig.bone_index(f"{b}.{S}")] for b in ("upperarm01", "lowerarm01", "wrist"))
    return sh, el, wr


@pytest.mark.parametrize("side", ["l", "r"])
def test_neutral_pose_is_arm_hanging_with_thumb_forward(rig, side):
    pose = neutral_pose(rig)
    sh, el, wr = _joints(rig, pose, side)
    u, f = (el - sh) / np.linalg.norm(el - sh), (wr - el) / np.linalg.norm(wr - el)
    assert np.degrees(np.arccos(-u[2])) < 1e-6          # upper arm straight down
    assert np.degrees(np.arccos(u @ f)) < 0.5            # elbow straight (hinge 0.4 deg off the arm line)
    # the thumb tip lies in front of the wrist (palm facing the thigh), not to the side
    thumb = skin(rig, pose)[rig.landmarks[f"thumb_tip_{side}"]]
    d = thumb - wr
    assert -d[1] > abs(d[0])
    a = arm_angles(rig, pose, side)
    assert all(abs(a[k]) < 1e-4 for k in ANGLE_NAMES if k != "shoulder_plane")


def test_rest_pose_is_not_neutral(rig):
    a = all_arm_angles(rig, identity_pose(rig))["l"]
    assert 30 < a["shoulder_elevation"] < 60 and 30 < a["elbow_flexion"] < 60  # A-pose, bent elbows


@pytest.mark.parametrize("flex", [0.0, 90.0, 140.0])
def test_elbow_flexion_closed_form(rig, flex):
    pose = arm_pose(rig, "l", {"elbow_flexion": flex, "shoulder_elevation": 20.0})
    sh, el, wr = _joints(rig, pose, "l")
    between = np.degrees(np.arccos(np.dot(el - sh, wr - el) / np.linalg.norm(el - sh) / np.linalg.norm(wr - el)))
    assert between == pytest.approx(flex, abs=0.5)  # 180 - angle(upper arm, forearm) = flexion
    if flex == 90.0:  # neutral shoulder: flexing lifts the forearm forward (-Y), horizontal
        d = (wr - el) / np.linalg.norm(wr - el)
        assert d[1] < -0.98


def test_shoulder_abduction_and_flexion_directions(rig):
    for side, sx in (("l", 1.0), ("r", -1.0)):
        sh, el, _ = _joints(rig, arm_pose(rig, side, {"shoulder_elevation": 90.0, "shoulder_plane": 0.0}), side)
        u = (el - sh) / np.linalg.norm(el - sh)
        assert u @ [sx, 0, 0] > 0.999                   # abduction: lateral, horizontal
        sh, el, _ = _joints(rig, arm_pose(rig, side, {"shoulder_elevation": 90.0, "shoulder_plane": 90.0}), side)
        u = (el - sh) / np.linalg.norm(el - sh)
        assert u @ [0, -1, 0] > 0.999                   # forward flexion


def test_internal_rotation_brings_forearm_medially(rig):
    for side, sx in (("l", 1.0), ("r", -1.0)):
        p = arm_pose(rig, side, {"elbow_flexion": 90.0, "shoulder_rotation": 60.0})
        _, el, wr = _joints(rig, p, side)
        d = (wr - el) / np.linalg.norm(wr - el)
        assert d[0] * sx == pytest.approx(-np.sin(np.radians(60)), abs=1e-6)


@pytest.mark.parametrize("side", ["l", "r"])
def test_round_trip_random_angles(rig, side):
    rng = np.random.default_rng(3)
    for _ in range(12):
        a = dict(shoulder_elevation=rng.uniform(10, 150), shoulder_plane=rng.uniform(-40, 140),
                 shoulder_rotation=rng.uniform(-80, 80), elbow_flexion=rng.uniform(0, 140),
                 forearm_twist=rng.uniform(-80, 80))
        back = arm_angles(rig, arm_pose(rig, side, a), side)
        for k in ANGLE_NAMES:
            assert back[k] == pytest.approx(a[k], abs=1e-6), k


def test_forearm_twist_moves_only_the_forearm_and_hand(rig):
    p0 = arm_pose(rig, "l", {"elbow_flexion": 90.0})
    p1 = arm_pose(rig, "l", {"elbow_flexion": 90.0, "forearm_twist": 80.0})
    v0, v1 = skin(rig, p0), skin(rig, p1)
    parts = rig.vertex_parts()
    from mocap_addon.rig import PARTS
    hand = parts == PARTS.index("hand_l")
    upper = parts == PARTS.index("upper_arm_l")
    assert np.abs(v1[hand] - v0[hand]).max() > 0.03
    assert np.abs(v1[upper] - v0[upper]).max() < 0.02
    assert arm_angles(rig, p1, "l")["forearm_twist"] == pytest.approx(80.0, abs=1e-6)


def test_unknown_angle_is_an_error(rig):
    with pytest.raises(MocapError, match="elbow"):
        arm_pose(rig, "l", {"elbow": 10.0})


def test_motion_angles_are_exact_and_in_range(rig):
    m = make_motion(rig, "combined", frames=24)
    assert m.poses.shape == (24, rig.n_bones, 3, 3)
    for i in (0, 7, 15, 23):
        meas = all_arm_angles(rig, m.poses[i])
        for s in "lr":
            for k in ("shoulder_elevation", "elbow_flexion", "forearm_twist", "shoulder_rotation"):
                assert meas[s][k] == pytest.approx(m.angles[s][k][i], abs=1e-6)
    tr = sample_tracks(MOTIONS["combined"], 400)
    assert tr["l"]["elbow_flexion"].max() == pytest.approx(140.0, abs=0.5)
    assert tr["l"]["forearm_twist"].max() == pytest.approx(80.0, abs=0.5)
    assert tr["l"]["forearm_twist"].min() == pytest.approx(-80.0, abs=0.5)


def test_retarget_angles_from_joint_positions():
    from mocap_addon.motions import match_source_joints, retarget_arm_angles

    names = ["mixamorig:Hips", "mixamorig:Neck", "mixamorig:LeftArm", "mixamorig:LeftForeArm", "mixamorig:LeftHand",
             "mixamorig:RightArm", "mixamorig:RightForeArm", "mixamorig:RightHand", "mixamorig:Spine"]
    m = match_source_joints(names)
    assert m["elbow_r"] == "mixamorig:RightForeArm" and m["shoulder_l"] == "mixamorig:LeftArm"
    with pytest.raises(MocapError, match="wrist_l"):
        match_source_joints([n for n in names if "LeftHand" not in n])
    # figure facing -Y, Z up: left arm forward-flexed 90 deg with the elbow bent 90 deg upwards;
    # right arm abducted 45 deg, straight
    one = lambda v, w=None: np.array([v, v if w is None else w], float)
    j = {"hips": one([0, 0, 1.0]), "neck": one([0, 0, 1.5]),
         "shoulder_l": one([0.2, 0, 1.4]), "elbow_l": one([0.2, -0.3, 1.4]), "wrist_l": one([0.2, -0.3, 1.65], [-0.05, -0.3, 1.4]),
         "shoulder_r": one([-0.2, 0, 1.4]), "elbow_r": one([-0.2 - 0.3 * np.sqrt(0.5), 0, 1.4 - 0.3 * np.sqrt(0.5)]),
         "wrist_r": one([-0.2 - 0.55 * np.sqrt(0.5), 0, 1.4 - 0.55 * np.sqrt(0.5)])}
    a = retarget_arm_angles(j)
    assert a["l"]["shoulder_elevation"][0] == pytest.approx(90) and a["l"]["shoulder_plane"][0] == pytest.approx(90)
    assert a["l"]["elbow_flexion"][0] == pytest.approx(90)
    # arm forward, forearm up: no rotation (flexing from neutral lifts it); forearm across the
    # belly: 90 deg internal rotation (internal is positive)
    assert a["l"]["shoulder_rotation"][0] == pytest.approx(0, abs=1e-6)
    assert a["l"]["shoulder_rotation"][1] == pytest.approx(90)
    assert a["r"]["shoulder_elevation"][0] == pytest.approx(45) and a["r"]["shoulder_plane"][0] == pytest.approx(0)
    assert a["r"]["elbow_flexion"][0] == pytest.approx(0, abs=1e-6)


def test_combined_motion_has_no_candy_wrapped_arms():
    """Equal angles can be reached with a role's twist off by 2 pi (hand where it should be, each of
    the role's two bones turned ~180 degrees): arm_pose must return the anatomical branch. Before the
    fix, frames 105-114 of the 120-frame combined motion had upperarm01/02.L turned by ~170 degrees."""
    from mocap_addon.angles import arm_frame
    from mocap_addon.motions import make_motion
    from mocap_addon.rig import load_sample_rig

    rig = load_sample_rig()
    m = make_motion(rig, "combined", frames=120)
    bones = [b for s in ("l", "r") for b in list(arm_frame(rig, s).upper) + list(arm_frame(rig, s).fore)]
    tr = np.trace(m.poses[:, bones], axis1=2, axis2=3)
    worst = np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1))).max()
    assert worst < 150.0, worst
