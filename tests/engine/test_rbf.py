"""RBF deformation phi(r) = r with an affine term (thesis 4.4, 6.3.3)."""
import numpy as np
import pytest

from mocap_addon.errors import MocapError
from mocap_addon.rbf import RBFWarp, warp_points, warp_rig
from mocap_addon.rig import load_sample_rig


@pytest.fixture(scope="module")
def rig():
    return load_sample_rig()


def test_interpolates_centres_exactly_and_reproduces_affine(rig):
    G = rig.landmark_positions()
    rng = np.random.default_rng(0)
    P = G + rng.normal(0, 0.02, G.shape)
    w = RBFWarp(G, P)
    assert np.abs(w(G) - P).max() < 1e-9
    A = np.array([[1.05, 0.02, 0], [0, 0.97, 0.01], [0, 0, 1.1]])
    out = warp_rig(rig, G, G @ A.T + [0.3, -0.2, 0.1])
    assert np.abs(out.verts - (rig.verts @ A.T + [0.3, -0.2, 0.1])).max() < 1e-9
    assert np.abs(out.bone_heads - (rig.bone_heads @ A.T + [0.3, -0.2, 0.1])).max() < 1e-9


def test_linear_kernel_is_phi_r(rig):
    """Against the thesis's own linear system (eq. 4.28) with the affine side conditions."""
    G = rig.landmark_positions()[:10]
    rng = np.random.default_rng(1)
    D = rng.normal(0, 0.01, G.shape)
    N = len(G)
    Phi = np.linalg.norm(G[:, None] - G[None], axis=2)
    Q = np.hstack([np.ones((N, 1)), G])
    M = np.block([[Phi, Q], [Q.T, np.zeros((4, 4))]])
    coef = np.linalg.solve(M, np.vstack([D, np.zeros((4, 3))]))
    X = rng.uniform(-0.5, 0.5, (50, 3)) + [0, 0, 1]
    ref = np.linalg.norm(X[:, None] - G[None], axis=2) @ coef[:N] + np.hstack([np.ones((50, 1)), X]) @ coef[N:]
    assert np.allclose(RBFWarp(G, G + D).displacement(X), ref, atol=1e-9)


def test_skeleton_and_skin_share_one_field(rig):
    G = rig.landmark_positions()
    P = G.copy()
    P[G[:, 0] > 0.3] += [0.05, 0, 0]        # move the left hand landmarks
    v, h, t = warp_points(G, P, rig.verts, rig.bone_heads, rig.bone_tails)
    w = RBFWarp(G, P)
    assert np.allclose(h, w(rig.bone_heads)) and np.allclose(v[:100], w(rig.verts[:100]))
    out = warp_rig(rig, G, P, name="x")
    assert out.name == "x" and out.verts is not rig.verts and np.allclose(rig.verts, load_sample_rig().verts)
    assert np.allclose(np.linalg.norm(out.bone_rest, axis=1), 1.0)


def test_rejects_bad_centres(rig):
    G = rig.landmark_positions()
    P = G.copy()
    P[3] = np.nan
    with pytest.raises(MocapError, match="not finite"):
        RBFWarp(G, P, names=list(rig.landmarks))
    with pytest.raises(MocapError, match="at least 4"):
        RBFWarp(G[:3], G[:3])
