"""Stance fit + intermediate model: a subject with arms 40 deg from rest and one leg stepping."""
import numpy as np
import pytest

from mocap_addon.calib_truth import make_truth
from mocap_addon.errors import MocapError
from mocap_addon.stance import build_intermediate, fit_stance


@pytest.fixture(scope="module")
def truth():
    return make_truth(0.0, seed=1, arm_deg=40.0, step=True)


def _errors(T, m):
    g = T.generic
    limb = [g.bone_index(b) for role in ("upper_arm", "forearm", "thigh", "shin") for s in "lr"
            for b in g.roles[f"{role}_{s}"]]
    ve = np.linalg.norm(m.verts - T.verts, axis=1).mean()
    je = np.linalg.norm(m.bone_heads - T.heads, axis=1)[limb].mean()
    Lm = np.linalg.norm(m.bone_tails - m.bone_heads, axis=1)[limb]
    Lt = np.linalg.norm(T.tails - T.heads, axis=1)[limb]
    return ve, je, np.abs(Lm / Lt - 1).mean()


def test_stance_fit_recovers_the_arm_and_leg(truth):
    st = fit_stance(truth.generic, truth.points)
    assert st["rms_before_m"] > 0.08 and st["rms_after_m"] < 0.015
    g = truth.generic
    # the fitted left upper arm points like the subject's (40 deg away from the rig's rest)
    b = g.bone_index("upperarm01.L")
    from mocap_addon.skeleton import posed_joints
    h, t = posed_joints(g, st["pose"])
    d_fit = st["R"] @ (t[b] - h[b])
    d_true = truth.tails[b] - truth.heads[b]
    cos = d_fit @ d_true / np.linalg.norm(d_fit) / np.linalg.norm(d_true)
    assert np.degrees(np.arccos(min(cos, 1))) < 8.0


def test_stance_fit_beats_plain_rbf(truth):
    g = truth.generic
    before = g.verts.copy()
    m0, i0 = build_intermediate(g, truth.points, stance=False)
    m1, i1 = build_intermediate(g, truth.points, stance=True)
    assert np.array_equal(g.verts, before)                 # the generic model is untouched
    assert m1.name == "MakeHuman_intermediate"
    ve0, je0, le0 = _errors(truth, m0)
    ve1, je1, le1 = _errors(truth, m1)
    assert ve1 < 0.5 * ve0 and je1 < je0 and le1 < le0
    s0 = np.mean([v["straightness"] for v in i0["bones"].values()])
    s1 = np.mean([v["straightness"] for v in i1["bones"].values()])
    assert s1 < 0.5 * s0
    assert max(i1["landmark_residual_m"].values()) < 1e-9
    # rest pose of the subject rig = its stance: the rest frames follow the posed bones
    y = m1.bone_rest[:, :, 1]
    d = m1.bone_tails - m1.bone_heads
    assert np.allclose(np.einsum("bk,bk->b", y, d / np.linalg.norm(d, axis=1, keepdims=True)), 1.0)


def test_needs_landmarks(truth):
    with pytest.raises(MocapError, match="at least 4"):
        build_intermediate(truth.generic, {k: truth.points[k] for k in list(truth.points)[:3]})
    with pytest.raises(MocapError, match="landmark elbow_x is not defined"):
        build_intermediate(truth.generic, {**truth.points, "elbow_x": np.zeros(3)})
