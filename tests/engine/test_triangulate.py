"""Multi-view ray triangulation (thesis eq. 4.23)."""
import numpy as np
import pytest

from mocap_addon.camera import Camera, look_at, make_K
from mocap_addon.errors import MocapError
from mocap_addon.triangulate import STATUS_FEW_VIEWS, STATUS_OK, STATUS_PARALLEL, triangulate, triangulate_rays


def _cams(centers, f=1000.0):
    out = []
    for c in centers:
        R, t = look_at(c, [0, 0, 1])
        out.append(Camera(make_K(f, (640, 480)), R, t, (640, 480)))
    return out


def test_exact_intersection_and_lstsq_point():
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.5, 0.5, (20, 3)) + [0, 0, 1]
    cams = _cams([[5, 0, 1], [0, -6, 2], [-4, 4, 1.5]])
    uv = np.stack([c.project(X) for c in cams])
    m = np.ones((3, 20), bool)
    P, st = triangulate(cams, uv, m, weights=None)
    assert np.all(st == STATUS_OK) and np.abs(P - X).max() < 1e-9
    # non-intersecting rays: the solution minimises the summed squared distances (eq. 4.20)
    C = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.3]], float)
    d = np.array([[0, 0, 1], [0, 0.2, 1], [0.1, -0.5, 1]], float)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P, st = triangulate_rays(C, d[:, None], np.ones((3, 1), bool))

    def E(p):
        v = p - C
        return np.sum(v * v) - np.sum((v * d).sum(1) ** 2)
    from scipy.optimize import minimize
    ref = minimize(E, np.zeros(3), tol=1e-14).x
    assert np.allclose(P[0], ref, atol=1e-6)


def test_refuses_parallel_and_single_view():
    C = np.array([[0, 0, 0], [0.001, 0, 0], [5, 0, 0]], float)
    d = np.zeros((3, 3, 3))
    d[:, :, 2] = 1.0                       # all rays along +z: parallel
    d[2, 2] = [-0.7071, 0, 0.7071]         # point 2: view 2's ray crosses view 0's
    m = np.array([[1, 1, 1], [1, 0, 0], [0, 0, 1]], bool)
    P, st = triangulate_rays(C, d, m)
    assert st[0] == STATUS_PARALLEL and np.all(np.isnan(P[0]))
    assert st[1] == STATUS_FEW_VIEWS
    assert st[2] == STATUS_OK and np.allclose(P[2], [0, 0, 5], atol=1e-3)
    cams = _cams([[5, 0, 1], [0, -6, 2]])
    uv = np.zeros((2, 1, 2))
    with pytest.raises(MocapError, match="landmark knee_l is seen in fewer than 2 views"):
        triangulate(cams, uv, np.array([[True], [False]]), names=["knee_l"], strict=True)


def test_pixel_weights_trust_near_camera():
    """A far camera's ray error (same pixel noise) should not pull the point as much."""
    X = np.array([[0.1, 0.0, 1.0]])
    cams = _cams([[0, -18, 1], [5, 0, 1]], f=1000.0)
    rng = np.random.default_rng(3)
    errs = {None: [], "pixel": []}
    for _ in range(200):
        uv = np.stack([c.project(X) for c in cams]) + rng.normal(0, 1.0, (2, 1, 2))
        for w in errs:
            P, _ = triangulate(cams, uv, np.ones((2, 1), bool), weights=w)
            errs[w].append(np.linalg.norm(P[0] - X[0]))
    assert np.mean(errs["pixel"]) < 0.9 * np.mean(errs[None])
