"""Synthetic subjects and camera rigs (engine, no bpy)."""
import numpy as np
import pytest

from mocap_addon import camrigs
from mocap_addon.errors import MocapError
from mocap_addon.rig import load_sample_rig
from mocap_addon.skeleton import identity_pose, skin
from mocap_addon.subject import (affine_coordinates, joint_points, limb_girth, make_subject, stretch_limbs)


@pytest.fixture(scope="module")
def rig():
    return load_sample_rig()


def test_deterministic_from_seed(rig):
    a, ia = make_subject(rig, "big_man", seed=4)
    b, ib = make_subject(rig, "big_man", seed=4)
    c, _ = make_subject(rig, "big_man", seed=5)
    assert np.array_equal(a.verts, b.verts) and np.array_equal(a.bone_heads, b.bone_heads) and ia == ib
    assert np.abs(a.verts - c.verts).max() > 1e-3


def test_presets_differ_in_size_and_shape(rig):
    big, ib = make_subject(rig, "big_man", seed=0)
    small, is_ = make_subject(rig, "small_man", seed=0)
    assert big.height() == pytest.approx(ib["height_m"]) and 1.83 < big.height() < 1.95
    assert 1.55 < small.height() < 1.67
    # heavier: the big man's torso is deeper relative to his height
    belly = np.isin(rig.dominant_bone(), [rig.bone_index(b) for b in ("spine03", "spine04", "spine05")])
    depth = lambda r: np.ptp(r.verts[belly, 1]) / r.height()
    assert depth(big) > 1.15 * depth(small)
    assert np.allclose(big.verts[:, 2].min(), 0.0)


@pytest.mark.parametrize("role", ["upper_arm_l", "forearm_r", "thigh_l", "shin_r"])
def test_girth_change_measured(rig, role):
    g = {"upper_arm": 1.2, "forearm": 0.8, "thigh": 1.2, "shin": 0.8}[role[:-2]]
    s1, _ = make_subject(rig, "average", seed=0, vary=False, girth={role: g})
    s0, _ = make_subject(rig, "average", seed=0, vary=False, girth={})
    assert limb_girth(s1, role) / limb_girth(s0, role) == pytest.approx(g, abs=0.01)
    other = "forearm_l" if role != "forearm_l" else "upper_arm_l"
    assert limb_girth(s1, other) / limb_girth(s0, other) == pytest.approx(1.0, abs=0.02)
    assert np.allclose(s1.bone_heads, s0.bone_heads)  # joints lie on the axes: unchanged


def test_limb_stretch_moves_children_and_skin_consistently(rig):
    f = np.ones(rig.n_bones)
    fa = rig.role_bones("forearm_l")
    f[fa] = 1.25
    v, h, t = stretch_limbs(rig, f)
    L0 = np.linalg.norm(rig.bone_tails - rig.bone_heads, axis=1)
    L1 = np.linalg.norm(t - h, axis=1)
    assert np.allclose(L1[fa] / L0[fa], 1.25) and np.allclose(np.delete(L1 / L0, fa), 1.0)
    w = rig.bone_index("wrist.L")
    shift = h[w] - rig.bone_heads[w]
    assert np.linalg.norm(shift) == pytest.approx(0.25 * L0[fa].sum(), rel=1e-6)
    hand = rig.dominant_bone() == w
    full = rig.weights[:, w] > 0.999
    assert np.allclose(v[hand & full] - rig.verts[hand & full], shift)  # the hand travels with its joint
    assert np.allclose(v[rig.weights[:, rig.bone_index("head")] > 0.999], rig.verts[rig.weights[:, rig.bone_index("head")] > 0.999])


def test_joint_refit_follows_affine_maps(rig):
    J, _, _ = joint_points(rig)
    idx, a = affine_coordinates(rig.verts, J)
    A = np.array([[1.1, 0.05, 0], [0, 0.9, 0.1], [0.02, 0, 1.2]])
    v = rig.verts @ A.T + [0.1, -0.2, 0.3]
    assert np.allclose(np.einsum("jk,jkd->jd", a, v[idx]), J @ A.T + [0.1, -0.2, 0.3], atol=1e-6)


def test_joints_stay_inside_the_limbs(rig):
    s, _ = make_subject(rig, "big_man", seed=0)
    # each arm/leg joint lies within its limb: closer to the limb's skin centroid than its radius
    for b in ("lowerarm01.L", "wrist.R", "lowerleg01.L", "foot.R"):
        i = s.bone_index(b)
        near = np.linalg.norm(s.verts - s.bone_heads[i], axis=1)
        near0 = np.linalg.norm(rig.verts - rig.bone_heads[i], axis=1)
        assert near.min() > 0.3 * near0.min() and near.min() < 0.1


def test_clothing_offset_inflates_torso_not_hands(rig):
    s0, _ = make_subject(rig, "average", seed=0, vary=False)
    s1, _ = make_subject(rig, "average", seed=0, vary=False, clothing_offset_m=0.015)
    d = np.linalg.norm(s1.verts - s0.verts, axis=1)
    hand = np.isin(rig.dominant_bone(), [rig.bone_index("wrist.L"), rig.bone_index("wrist.R")])
    torso = rig.dominant_bone() == rig.bone_index("spine03")
    assert d[torso].mean() > 0.01 and d[hand & (rig.weights.max(1) > 0.99)].max() < 2e-3


def test_unknown_preset_and_parameter(rig):
    with pytest.raises(MocapError, match="preset"):
        make_subject(rig, "giant")
    with pytest.raises(MocapError, match="armspan"):
        make_subject(rig, "big_man", armspan=2.0)


def test_subject_skins_like_a_rig(rig):
    s, _ = make_subject(rig, "small_man", seed=1)
    assert np.allclose(skin(s, identity_pose(s)), s.verts)
    assert np.allclose(np.einsum("bij,bik->bjk", s.bone_rest, s.bone_rest), np.eye(3), atol=1e-9)


def test_thesis_layout_matches_tables():
    cams = camrigs.thesis_layout(size=(720, 576), subject_height=1.8, seed=0)
    c = np.array([0, 0, 0.9])
    dist = np.array([np.linalg.norm(k.center - c) for k in cams])
    assert np.all(np.abs(dist / np.array(camrigs.THESIS_DISTANCES_M) - 1) < 0.035)
    A = np.array([k.axis for k in cams])
    ang = np.degrees(np.arccos(np.clip(A @ A.T, -1, 1)))
    iu = np.triu_indices(6, 1)
    assert np.abs(ang[iu] - camrigs.THESIS_AXIS_ANGLES_DEG[iu]).max() < 5.0
    assert 36 < ang[iu].min() and ang[iu].max() < 178
    for k in cams:  # the standing subject fills 60-80 % of the image height
        uv = k.project(np.array([[0, 0, 0.0], [0, 0, 1.8]]))
        assert k.size == (720, 576) and 0.58 < abs(uv[1, 1] - uv[0, 1]) / 576 < 0.82


def test_ring_fov_and_video_cameras():
    cams = camrigs.ring(6, fov_deg=60.0, size=(640, 480))
    for k in cams:
        assert np.degrees(2 * np.arctan(320 / k.focal)) == pytest.approx(60.0)
    vids = camrigs.video_cameras(cams, names=["cam1", "cam3"], scale=0.5)
    assert [v.name for v in vids] == ["cam1", "cam3"] and vids[0].size == (320, 240)
    X = np.array([[0.1, 0.2, 1.0]])
    assert np.allclose((cams[0].project(X) + 0.5) * 0.5 - 0.5, vids[0].project(X))
    with pytest.raises(MocapError, match="cam9"):
        camrigs.video_cameras(cams, names=["cam9"])
