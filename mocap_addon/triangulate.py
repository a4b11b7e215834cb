"""Multi-view least-squares ray triangulation (thesis 4.2, eq. 4.23), vectorised over points.

For each point the solution minimises ``sum_j w_j |(I - d_j d_j^T)(P - C_j)|^2`` — the sum of
squared distances to the rays (eq. 4.20) — whose normal equations are the 3x3 system of eq. 4.23:
``(sum_j w_j (I - d_j d_j^T)) P = sum_j w_j (I - d_j d_j^T) C_j``.

The thesis uses ``w_j = 1``. Beyond it, ``weights='pixel'`` sets ``w_j = (f_j / depth_j)^2``, which
turns a distance to the ray into (approximately) pixels in that view, so a far camera (18 m) is
not trusted as much as a near one (5 m) for the same click noise.

Points seen in fewer than two views, and points whose rays are (anti-)parallel (thesis 4.2.2:
smallest eigenvalue of the normal matrix below ``1 - cos(min_angle)`` per unit weight), are refused
(NaN + a status code), never returned as a guess.
"""
from __future__ import annotations

import numpy as np

from .errors import MocapError
from .small_linalg import eigmin_sym3, solve3

__all__ = ["triangulate_rays", "triangulate", "STATUS_OK", "STATUS_FEW_VIEWS", "STATUS_PARALLEL"]

STATUS_OK, STATUS_FEW_VIEWS, STATUS_PARALLEL = 0, 1, 2


def triangulate_rays(centers, dirs, mask, weights=None, min_angle_deg=1.0):
    """Least-squares intersection of rays, for N points seen by V cameras.

    Parameters
    ----------
    centers : (V, 3) float64 ray origins (camera centres, world, metres).
    dirs : (V, N, 3) float64 unit ray directions (world).
    mask : (V, N) bool, which view sees which point.
    weights : (V,) or (V, N) float64, optional per-ray weights (default 1 — the thesis).
    min_angle_deg : float, rays closer to parallel than this are refused.

    Returns
    -------
    points : (N, 3) float64 (NaN where refused).
    status : (N,) int — STATUS_OK, STATUS_FEW_VIEWS (< 2 views) or STATUS_PARALLEL.
    """
    C = np.asarray(centers, float)
    d = np.asarray(dirs, float)
    m = np.asarray(mask, bool)
    V, N = m.shape
    w = np.ones((V, N)) if weights is None else np.broadcast_to(
        np.asarray(weights, float).reshape(V, -1), (V, N)).astype(float)
    w = np.where(m, w, 0.0)
    d = np.where(m[..., None], np.nan_to_num(d), 0.0)
    # P_j = I - d d^T per ray, summed with weights  (N, 3, 3)
    ddT = np.einsum("vni,vnj->vnij", d, d)
    Pj = np.eye(3) - ddT
    A = np.einsum("vn,vnij->nij", w, Pj)
    b = np.einsum("vn,vnij,vj->ni", w, Pj, C)
    cnt = m.sum(0)
    wsum = np.maximum(w.sum(0), 1e-300)
    status = np.zeros(N, int)
    status[cnt < 2] = STATUS_FEW_VIEWS
    ev0 = eigmin_sym3(np.where((cnt >= 2)[:, None, None], A, np.eye(3)))
    # two rays at angle theta: eigenvalues 1 - cos(theta), 1 + cos(theta), 2 (unit weights)
    thr = 1.0 - np.cos(np.radians(min_angle_deg))
    # normalised to the two-ray case: 2 * lambda_min / sum(w)
    status[(cnt >= 2) & (2.0 * ev0 / wsum < thr)] = STATUS_PARALLEL
    good = status == STATUS_OK
    P = np.full((N, 3), np.nan)
    if np.any(good):
        P[good] = solve3(A[good], b[good])
    return P, status


def triangulate(cameras, pixels, mask, weights="pixel", min_angle_deg=1.0, names=None, strict=False):
    """Triangulate N points from pixels in V calibrated views.

    Parameters
    ----------
    cameras : sequence of V :class:`~mocap_addon.camera.Camera`.
    pixels : (V, N, 2) float64 ideal pixels (any value where ``mask`` is False).
    mask : (V, N) bool.
    weights : ``'pixel'`` (rays weighted by ``(f / depth)^2``, depth = camera-to-centroid distance),
        ``None`` (unit weights, the thesis) or an explicit (V,) / (V, N) array.
    names : list[str], optional point names for errors.
    strict : bool, raise :class:`MocapError` naming the first refused point instead of NaN.

    Returns
    -------
    points : (N, 3) float64 (NaN where refused); status : (N,) int.
    """
    uv = np.asarray(pixels, float)
    m = np.asarray(mask, bool)
    V, N = m.shape
    centers = np.stack([c.center for c in cameras])
    dirs = np.zeros((V, N, 3))
    for j, c in enumerate(cameras):
        h = np.concatenate([np.nan_to_num(uv[j]), np.ones((N, 1))], 1)
        dc = np.linalg.solve(c.K, h.T).T @ c.R
        dirs[j] = dc / np.linalg.norm(dc, axis=1, keepdims=True)
    w = weights
    if isinstance(weights, str):
        if weights != "pixel":
            raise ValueError(f"unknown weights {weights!r}")
        P0, st0 = triangulate_rays(centers, dirs, m, None, min_angle_deg)
        ok = st0 == 0
        ref = np.nanmean(P0[ok], 0) if np.any(ok) else np.zeros(3)
        depth = np.linalg.norm(centers - ref, axis=1)
        w = (np.array([c.focal for c in cameras]) / depth) ** 2
        w = w / w.mean()
    P, status = triangulate_rays(centers, dirs, m, w, min_angle_deg)
    if strict and np.any(status):
        i = int(np.flatnonzero(status)[0])
        nm = names[i] if names is not None else f"#{i}"
        why = "is seen in fewer than 2 views" if status[i] == STATUS_FEW_VIEWS else \
            "has (nearly) parallel rays in its views"
        raise MocapError(f"landmark {nm} {why}; it cannot be triangulated", where=nm)
    return P, status
