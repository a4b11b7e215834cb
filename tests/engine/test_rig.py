"""The embedded sample rig as engine arrays: shape, weights, landmarks, hinge axes, roles, parts."""
import numpy as np
import pytest

from mocap_addon import skeleton
from mocap_addon.rig import LANDMARKS, PARTS, ROLES, load_sample_rig

# landmark -> body parts (ARCHITECTURE.md section 5) it may lie on (part of the dominant bone)
EXPECTED_PARTS = {
    "head_top": {"head"}, "nose_tip": {"head"}, "chin": {"head"}, "ear": {"head"},
    "jugular_notch": {"neck", "torso"}, "c7": {"neck", "torso"},
    "shoulder": {"torso", "upper_arm"}, "elbow": {"upper_arm", "forearm"},
    "wrist": {"forearm", "hand"}, "thumb_tip": {"hand"}, "finger_tip": {"hand"},
    "nipple": {"torso"}, "navel": {"torso"}, "sacrum": {"torso"}, "hip": {"torso", "thigh"},
    "crotch": {"torso", "thigh"}, "knee": {"thigh", "shin"}, "ankle": {"shin", "foot"},
    "heel": {"foot"}, "toe": {"foot"},
}


@pytest.fixture(scope="module")
def rig():
    return load_sample_rig()


def _expected(name):
    base, side = (name[:-2], name[-1]) if name[-2:] in ("_l", "_r") else (name, None)
    parts = EXPECTED_PARTS[base]
    return {p if p in ("head", "neck", "torso") else f"{p}_{side}" for p in parts}


def test_arrays(rig):
    V, B = len(rig.verts), rig.n_bones
    assert (V, B) == (13380, 36)
    assert rig.polys.shape[1] == 4 and rig.loop_uv.shape == (len(rig.polys), 4, 2)
    assert rig.faces.shape == (2 * len(rig.polys), 3) and rig.faces.max() < V
    assert np.allclose(rig.weights.sum(axis=1), 1.0, atol=1e-5) and rig.weights.min() >= 0
    # metres, Z up, feet on the ground, facing -Y (nose in front of the head), .L at +X
    assert 1.5 < rig.height() < 2.0 and abs(rig.verts[:, 2].min()) < 1e-6
    nose, head_top = rig.verts[rig.landmarks["nose_tip"]], rig.verts[rig.landmarks["head_top"]]
    assert nose[1] < head_top[1] - 0.05
    assert rig.bone_heads[rig.bone_index("upperarm01.L"), 0] > 0.1
    # parents before children, frames orthonormal and right-handed, y along the bone
    assert all(p < b for b, p in enumerate(rig.bone_parents))
    R = rig.bone_rest
    assert np.allclose(np.einsum("bji,bjk->bik", R, R), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    y = rig.bone_tails - rig.bone_heads
    assert np.allclose(R[:, :, 1], y / np.linalg.norm(y, axis=1, keepdims=True))


def test_landmarks_on_expected_parts(rig):
    assert set(rig.landmarks) == set(LANDMARKS)
    part = rig.vertex_parts()
    wrong = {}
    for name, v in rig.landmarks.items():
        got = PARTS[part[v]]
        if got not in _expected(name):
            wrong[name] = got
    assert not wrong, f"landmarks on unexpected body parts: {wrong}"


def test_landmark_pairs_mirror(rig):
    worst = 0.0
    for name in LANDMARKS:
        if name.endswith("_l"):
            a = rig.verts[rig.landmarks[name]]
            b = rig.verts[rig.landmarks[name[:-2] + "_r"]]
            assert a[0] > 0.02, f"{name} is not on the subject's left (+X): {a}"
            err = np.linalg.norm(a * [-1, 1, 1] - b)
            worst = max(worst, err)
            assert err < 0.01, f"{name}/{name[:-2]}_r mirror error {err * 100:.2f} cm"
        elif not name.endswith("_r"):
            assert abs(rig.verts[rig.landmarks[name], 0]) < 0.01, f"{name} is off the midline"
    print(f"worst _l/_r mirror error {worst * 1000:.2f} mm")


def test_landmark_anatomy_order(rig):
    """Coarse anatomical ordering: would fail for swapped or misplaced picks."""
    z = {n: rig.verts[i, 2] for n, i in rig.landmarks.items()}
    y = {n: rig.verts[i, 1] for n, i in rig.landmarks.items()}
    chain = ["head_top", "nose_tip", "chin", "jugular_notch", "nipple_l", "navel", "crotch", "knee_l",
             "ankle_l"]
    assert all(z[a] > z[b] for a, b in zip(chain, chain[1:])), {n: round(z[n], 3) for n in chain}
    assert z["shoulder_l"] > z["elbow_l"] > z["wrist_l"]
    assert y["nose_tip"] < y["ear_l"] and y["c7"] > y["jugular_notch"] and y["sacrum"] > y["navel"]
    assert y["toe_l"] < y["ankle_l"] < y["heel_l"] + 0.02 and y["heel_l"] > y["toe_l"] + 0.15
    assert y["knee_l"] < y["heel_l"]  # patella in front
    # thumb tip: a separate digit, nearer the wrist than the middle finger's tip
    P = {n: rig.verts[i] for n, i in rig.landmarks.items()}
    d = np.linalg.norm
    assert d(P["thumb_tip_l"] - P["finger_tip_l"]) > 0.06
    assert d(P["thumb_tip_l"] - P["wrist_l"]) < d(P["finger_tip_l"] - P["wrist_l"])
    # navel about 3/5 of the height; nipples 11-24 cm apart (the base mesh is androgynous: 14 cm)
    h = rig.height()
    assert 0.55 < z["navel"] / h < 0.63, z["navel"] / h
    sep = rig.verts[rig.landmarks["nipple_l"], 0] - rig.verts[rig.landmarks["nipple_r"], 0]
    assert 0.11 < sep < 0.24, sep


def _flex(rig, bone, child_head_bone, ref_bone, angle=0.3):
    """Angle change at the joint at ``bone``'s head when ``bone`` turns +angle about its local x.

    Returns (new joint angle - rest joint angle, displacement of ``child_head_bone``'s head)."""
    b, c, r = (rig.bone_index(n) for n in (bone, child_head_bone, ref_bone))
    pose = skeleton.identity_pose(rig)
    h0, _ = skeleton.posed_joints(rig, pose)
    pose[b] = skeleton.axis_angle([1.0, 0.0, 0.0], angle)
    h1, _ = skeleton.posed_joints(rig, pose)
    j = h0[b]

    def ang(h):
        u, v = h0[r] - j, h[c] - j
        return np.arccos(u @ v / np.linalg.norm(u) / np.linalg.norm(v))
    return ang(h1) - ang(h0), h1[c] - h0[c]


@pytest.mark.parametrize("side", ["L", "R"])
def test_hinge_axes_flex_anatomically(rig, side):
    """+x on forearm/shin bones flexes elbow/knee (documented in mocap_addon/rig.py)."""
    d_angle, move = _flex(rig, f"lowerarm01.{side}", f"wrist.{side}", f"upperarm01.{side}")
    assert d_angle < -0.2, "elbow: +x must close the angle shoulder-elbow-wrist"
    assert move[2] > 0, "elbow flexion lifts the hand"
    d_angle, move = _flex(rig, f"lowerleg01.{side}", f"foot.{side}", f"upperleg02.{side}")
    assert d_angle < -0.2 and move[1] > 0.05, "knee: +x must bend the shin backwards (+Y)"
    # hip: +x on the thigh moves the knee backwards (extension), shoulder: elbow forwards
    _, move = _flex(rig, f"upperleg01.{side}", f"lowerleg01.{side}", f"pelvis.{side}")
    assert move[1] > 0.05
    _, move = _flex(rig, f"upperarm01.{side}", f"lowerarm01.{side}", f"shoulder01.{side}")
    assert move[1] < -0.02
    # elbow hinge roughly perpendicular to both arm segments (a rotation-plane normal)
    x = rig.bone_rest[rig.bone_index(f"lowerarm01.{side}")][:, 0]
    u = rig.bone_heads[rig.bone_index(f"lowerarm01.{side}")] - rig.bone_heads[rig.bone_index(f"upperarm01.{side}")]
    assert abs(x @ u) / np.linalg.norm(u) < 0.1


def test_spine_flexes_forward(rig):
    b = rig.bone_index("spine03")
    pose = skeleton.identity_pose(rig)
    h0, _ = skeleton.posed_joints(rig, pose)
    pose[b] = skeleton.axis_angle([1.0, 0.0, 0.0], 0.3)
    h1, _ = skeleton.posed_joints(rig, pose)
    assert (h1 - h0)[rig.bone_index("head"), 1] < -0.05


def test_roles_and_parts(rig):
    assert set(rig.roles) == set(ROLES)
    for role in ROLES:
        idx = rig.role_bones(role)
        assert idx
        part = "torso" if role in ("root", "spine") else role
        assert all(rig.bone_parts[rig.bone_names[i]] == part for i in idx), role
    assert set(rig.bone_parts) == set(rig.bone_names) and set(rig.bone_parts.values()) <= set(PARTS)
    # every body part owns vertices, and the hands' vertices include the finger tips
    counts = np.bincount(rig.vertex_parts(), minlength=len(PARTS))
    assert (counts > 100).all(), dict(zip(PARTS, counts))


def test_mirror_symmetry_of_skeleton(rig):
    for i, n in enumerate(rig.bone_names):
        if n.endswith(".L"):
            j = rig.bone_index(n[:-2] + ".R")
            assert np.allclose(rig.bone_heads[i] * [-1, 1, 1], rig.bone_heads[j], atol=2e-3), n
            xi, xj = rig.bone_rest[i][:, 0], rig.bone_rest[j][:, 0]
            assert np.allclose(xi * [1, -1, -1], xj, atol=0.05), n  # axial vectors mirror
