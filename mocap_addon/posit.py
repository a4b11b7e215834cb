"""POSIT camera pose (thesis 4.1.3) and the focal-length layer above it (thesis 4.1.2).

POSIT (DeMenthon & Davis) starts from the scaled-orthographic (weak-perspective) camera and
iterates the perspective correction terms ``eps_i = (M_i - M_o) . k / Z_o`` (eq. 4.7) until they
stop changing. The reference point ``M_o`` is the centroid of the object points (as in the
thesis); since its image is not observed, its normalised image coordinates ``(x_o, y_o)`` are
solved together with ``I, J`` (an extra column of ones in ``A`` of eq. 4.9, which decouples from
the centred points).

Everything is batched over views: arrays carry a leading view axis ``V`` and a visibility mask,
so one calibration iteration solves all cameras with a handful of numpy calls.

Beyond the thesis, :func:`refine_pose` polishes the POSIT pose (and optionally the focal length)
by damped Gauss-Newton on the reprojection error, again batched over views.

Conventions: OpenCV cameras (``x_cam = R @ X + t``), ideal pinhole pixels, metres.
"""
from __future__ import annotations

import warnings

import numpy as np

from .camera import make_K
from .errors import MocapError, MocapWarning
from .small_linalg import inv3, solve_spd

__all__ = ["check_configuration", "posit", "posit_batch", "refine_pose", "reprojection_residuals",
           "estimate_focal", "estimate_focal_batch", "so3_exp"]


# ---------------------------------------------------------------------------- helpers
def check_configuration(points, view="", names=None, planar_tol=0.01):
    """Raise :class:`MocapError` if 3D points are collinear or coplanar (POSIT needs depth).

    Parameters
    ----------
    points : (N, 3) float64 object points (metres).
    view : str, view name used in the message.
    names : list[str], optional landmark names (listed in the message).
    planar_tol : float, ratio of the smallest to the largest principal spread below which the
        configuration counts as planar (and the middle one as collinear).
    """
    P = np.asarray(points, float)
    if len(P) < 4:
        raise MocapError(f"view {view} has {len(P)} landmarks; pose estimation needs at least 4", where=view)
    s = np.linalg.svd(P - P.mean(0), compute_uv=False)
    who = f" ({', '.join(names)})" if names is not None else ""
    if s[0] <= 1e-12 or s[1] / s[0] < planar_tol:
        raise MocapError(f"view {view}: the landmarks{who} are collinear; pose estimation needs landmarks "
                         f"spread out in depth (not on one line)", where=view)
    if s[2] / s[0] < planar_tol:
        raise MocapError(f"view {view}: the landmarks{who} are coplanar; POSIT needs non-coplanar landmarks "
                         f"(add landmarks at different depths, e.g. nose, shoulders and feet)", where=view)


def so3_exp(w):
    """Batched Rodrigues: ``w (..., 3)`` axis-angle -> ``(..., 3, 3)`` rotations."""
    w = np.asarray(w, float)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    small = th < 1e-10
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ths) / ths)
    b = np.where(small, 0.5, (1 - np.cos(ths)) / ths ** 2)
    return np.eye(3) + a * K + b * (K @ K)


def _cross(a, b):
    """Row-wise cross product of (..., 3) arrays (cheaper than np.cross for small batches)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _orthonormalize(R):
    """Rows i, j made orthonormal symmetrically (bisector construction), k = i x j."""
    i, j = R[..., 0, :], R[..., 1, :]
    a = i + j
    b = i - j
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    i2, j2 = (a + b) / np.sqrt(2.0), (a - b) / np.sqrt(2.0)
    return np.stack([i2, j2, _cross(i2, j2)], axis=-2)


def _normalized(img, K):
    """Pixels (V, N, 2) -> normalised image coordinates with K (V, 3, 3)."""
    f = np.stack([K[:, 0, 0], K[:, 1, 1]], axis=1)[:, None, :]
    c = K[:, :2, 2][:, None, :]
    return (img - c) / f


# ---------------------------------------------------------------------------- POSIT
def posit_batch(obj, img, mask, K, max_iter=100, tol=1e-8, R0=None, t0=None):
    """POSIT for ``V`` views at once.

    Parameters
    ----------
    obj : (V, N, 3) float64 object points per view (metres; rows where ``mask`` is False ignored).
    img : (V, N, 2) float64 ideal pixels.
    mask : (V, N) bool, which correspondences each view uses (>= 4 non-coplanar each).
    K : (V, 3, 3) float64 intrinsics (known focal length).
    max_iter : int, cap on POSIT iterations.
    tol : float, stop when ``max |eps^n - eps^(n-1)| < tol`` in every view (step 6 of 4.1.3).
    R0, t0 : (V, 3, 3), (V, 3), optional previous poses: the perspective terms ``eps_i`` start from
        them instead of 0 (warm start inside the calibration loop; same fixed point, fewer iterations).

    Returns
    -------
    R : (V, 3, 3) world->camera rotations; t : (V, 3) translations (OpenCV convention);
    n_iter : int iterations used.
    """
    obj = np.asarray(obj, float)
    V, N, _ = obj.shape
    w = np.asarray(mask, float)
    cnt = w.sum(1)
    xn = _normalized(np.nan_to_num(np.asarray(img, float)), np.asarray(K, float))
    Mo = np.einsum("vn,vnk->vk", w, obj) / cnt[:, None]
    A = (obj - Mo[:, None]) * w[..., None]                         # (V, N, 3), masked
    # pseudo-inverse B = (A^T A)^-1 A^T (eq. 4.10), per view
    B = inv3(np.einsum("vni,vnj->vij", A, A)) @ np.transpose(A, (0, 2, 1))   # (V, 3, N)
    if R0 is not None and t0 is not None:
        kz = R0[:, 2]
        Zo0 = np.einsum("vk,vk->v", kz, Mo) + t0[:, 2]
        eps = np.einsum("vnk,vk->vn", A, kz) / np.where(np.abs(Zo0) < 1e-9, 1e-9, Zo0)[:, None]
    else:
        eps = np.zeros((V, N))
    for it in range(1, max_iter + 1):
        xe = xn * (1.0 + eps)[..., None] * w[..., None]           # x_i (1 + eps_i)
        xo = xe.sum(1) / cnt[:, None]                              # image of the centroid
        I = np.einsum("vkn,vn->vk", B, xe[..., 0])
        J = np.einsum("vkn,vn->vk", B, xe[..., 1])
        nI, nJ = np.linalg.norm(I, axis=1), np.linalg.norm(J, axis=1)
        s = 0.5 * (nI + nJ)
        i_hat, j_hat = I / nI[:, None], J / nJ[:, None]
        k_hat = _cross(i_hat, j_hat)
        k_hat /= np.linalg.norm(k_hat, axis=1, keepdims=True)
        Zo = 1.0 / s
        eps_new = np.einsum("vnk,vk->vn", A, k_hat) / Zo[:, None]
        delta = np.max(np.abs(eps_new - eps))
        eps = eps_new
        if delta < tol:
            break
    R = _orthonormalize(np.stack([i_hat, j_hat, k_hat], axis=1))
    T = np.concatenate([xo, np.ones((V, 1))], axis=1) / s[:, None]   # camera-frame position of M_o
    t = T - np.einsum("vij,vj->vi", R, Mo)
    return R, t, it


def posit(obj, img, K, view="", names=None, check=True, max_iter=100, tol=1e-8):
    """POSIT for one view (thesis 4.1.3, known focal length).

    Parameters
    ----------
    obj : (N, 3) float64 object points (metres), N >= 4, not coplanar.
    img : (N, 2) float64 ideal pixels.
    K : (3, 3) float64 intrinsics.
    view, names : for error messages.
    check : bool, raise :class:`MocapError` on coplanar / collinear points.

    Returns
    -------
    R : (3, 3) world->camera; t : (3,) (OpenCV ``x_cam = R X + t``).
    """
    obj = np.asarray(obj, float)
    if check:
        check_configuration(obj, view, names)
    R, t, _ = posit_batch(obj[None], np.asarray(img, float)[None], np.ones((1, len(obj)), bool),
                          np.asarray(K, float)[None], max_iter, tol)
    return R[0], t[0]


# ---------------------------------------------------------------------------- reprojection / GN polish
def reprojection_residuals(obj, img, mask, K, R, t):
    """Pixel residuals ``proj - img`` (V, N, 2), zero where ``mask`` is False (``img`` finite)."""
    Xc = np.einsum("vij,vnj->vni", R, obj) + t[:, None]
    z = Xc[..., 2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    uv = Xc[..., :2] / zs[..., None] * np.stack([K[:, 0, 0], K[:, 1, 1]], 1)[:, None] + K[:, :2, 2][:, None]
    return (uv - img) * np.asarray(mask)[..., None]


def refine_pose(obj, img, mask, K, R, t, free_focal=None, n_iter=8, prior_f=None, prior_sigma_log=None,
                f_bounds=None):
    """Damped Gauss-Newton polish of poses (and focal lengths) on the reprojection error.

    Parameters
    ----------
    obj : (V, N, 3), img : (V, N, 2), mask : (V, N) bool, K : (V, 3, 3), R : (V, 3, 3), t : (V, 3)
        As in :func:`posit_batch`; ``R, t`` the starting poses.
    free_focal : (V,) bool, optional — views whose focal length (fx = fy) is refined too.
    n_iter : int Gauss-Newton iterations.
    prior_f : (V,) float, optional focal prior in pixels (NaN = none); with ``prior_sigma_log``
        it adds the residual ``(log f - log prior_f) / prior_sigma_log`` (in units of 1 px).
    f_bounds : (V, 2) float, optional [min, max] focal length in pixels for free focal lengths.

    Returns
    -------
    R, t, K : refined copies; info dict with ``rms`` (V,) px and ``focal_rel_std`` (V,) the
    relative standard deviation of the focal length implied by the Jacobian (NaN if fixed).
    """
    obj, img = np.asarray(obj, float), np.nan_to_num(np.asarray(img, float))
    m = np.asarray(mask, bool)
    V = len(obj)
    R, t, K = R.copy(), t.copy(), K.copy()
    ff = np.zeros(V, bool) if free_focal is None else np.asarray(free_focal, bool)
    npar = 7
    lam = np.full(V, 1e-3)
    wm = m[..., None].astype(float)
    has_prior = np.zeros(V, bool) if prior_f is None else (np.isfinite(prior_f) & ff)

    def cost(R_, t_, K_):
        r = reprojection_residuals(obj, img, m, K_, R_, t_)
        c = np.einsum("vnk,vnk->v", r, r)
        if np.any(has_prior):
            c = c + np.where(has_prior, (np.log(K_[:, 0, 0] / np.where(has_prior, prior_f, 1.0))
                                         / prior_sigma_log) ** 2, 0.0)
        return c

    c0 = cost(R, t, K)
    H = None
    for _ in range(n_iter):
        Xw = np.einsum("vij,vnj->vni", R, obj)
        Xc = Xw + t[:, None]
        z = np.where(np.abs(Xc[..., 2]) < 1e-9, 1e-9, Xc[..., 2])
        f = K[:, 0, 0][:, None]
        x, y = Xc[..., 0] / z, Xc[..., 1] / z
        r = (np.stack([x, y], -1) * f[..., None] + K[:, :2, 2][:, None] - img) * wm
        # d(u,v)/dXc  (V, N, 2, 3)
        dP = np.zeros(Xc.shape[:2] + (2, 3))
        dP[..., 0, 0] = f / z
        dP[..., 0, 2] = -f * x / z
        dP[..., 1, 1] = f / z
        dP[..., 1, 2] = -f * y / z
        # dXc/d(delta) = -[Xw]_x  (left perturbation R <- exp(delta) R)
        Sx = np.zeros(Xw.shape + (3,))
        Sx[..., 0, 1], Sx[..., 0, 2], Sx[..., 1, 2] = Xw[..., 2], -Xw[..., 1], Xw[..., 0]
        Sx[..., 1, 0], Sx[..., 2, 0], Sx[..., 2, 1] = -Xw[..., 2], Xw[..., 1], -Xw[..., 0]
        J = np.zeros(Xc.shape[:2] + (2, npar))
        J[..., :3] = dP @ Sx
        J[..., 3:6] = dP
        J[..., 0, 6] = x * ff[:, None]
        J[..., 1, 6] = y * ff[:, None]
        J *= wm[..., None]
        H = np.einsum("vnki,vnkj->vij", J, J)
        g = np.einsum("vnki,vnk->vi", J, r)
        if np.any(has_prior):
            fl = K[:, 0, 0]
            jp = np.where(has_prior, 1.0 / (fl * prior_sigma_log), 0.0)
            rp = np.where(has_prior, np.log(fl / np.where(has_prior, prior_f, 1.0)) / prior_sigma_log, 0.0)
            H[:, 6, 6] += jp * jp
            g[:, 6] += jp * rp
        H[~ff, 6, 6] = 1.0
        g[~ff, 6] = 0.0
        accepted = np.zeros(V, bool)
        for _try in range(6):
            Hd = H + lam[:, None, None] * (np.eye(npar) * np.maximum(np.diagonal(H, axis1=1, axis2=2), 1e-9)[:, None, :])
            d = -solve_spd(Hd, g)
            Rn = so3_exp(d[:, :3]) @ R
            tn = t + d[:, 3:6]
            Kn = K.copy()
            Kn[:, 0, 0] = K[:, 0, 0] + d[:, 6] * ff
            if f_bounds is not None:
                Kn[:, 0, 0] = np.clip(Kn[:, 0, 0], f_bounds[:, 0], f_bounds[:, 1])
            Kn[:, 1, 1] = Kn[:, 0, 0]
            cn = cost(Rn, tn, Kn)
            ok = (cn <= c0) & ~accepted & (Kn[:, 0, 0] > 1.0)
            R[ok], t[ok], K[ok], c0[ok] = Rn[ok], tn[ok], Kn[ok], cn[ok]
            lam[ok] *= 0.3
            accepted |= ok
            lam[~accepted] *= 10.0
            if accepted.all():
                break
    n_obs = np.maximum(m.sum(1), 1)
    rf = reprojection_residuals(obj, img, m, K, R, t)
    rms = np.sqrt(np.einsum("vnk,vnk->v", rf, rf) / n_obs)
    rel = np.full(V, np.nan)
    if H is not None and np.any(ff):
        dof = np.maximum(2 * n_obs - 7, 1)
        sig = np.maximum(np.sqrt(c0 / dof), 0.5)     # residual scale, at least half a pixel
        e6 = np.zeros((V, npar))
        e6[:, 6] = 1.0
        cff = solve_spd(H + 1e-12 * np.eye(npar), e6)[:, 6]
        rel = np.where(ff, sig * np.sqrt(np.abs(cff)) / K[:, 0, 0], np.nan)
    return R, t, K, {"rms": rms, "focal_rel_std": rel}


# ---------------------------------------------------------------------------- focal layer
def _pose_error(obj, img, f, size, pp):
    K = make_K(f, size, pp)[None]
    m = np.ones((1, len(obj)), bool)
    R, t, _ = posit_batch(obj[None], img[None], m, K)
    R, t, K, info = refine_pose(obj[None], img[None], m, K, R, t, n_iter=4)
    return float(info["rms"][0]), R[0], t[0]


def estimate_focal(obj, img, size, principal_point=None, view="", names=None, fov_range_deg=(3.0, 120.0),
                   prior_mm=None, sensor_width_mm=None, prior_sigma=0.05, warn_rel_std=0.05, n_grid=25):
    """Focal length as "a layer above POSIT" (thesis 4.1.2): bounded scalar search on log f.

    The objective is the RMS reprojection error of the POSIT (+ Gauss-Newton polished) pose at a
    given focal length, plus an optional prior. A coarse grid over the field-of-view range picks
    the basin; ``scipy.optimize.minimize_scalar(method='bounded')`` finishes it; a final 7-DOF
    Gauss-Newton step (pose + focal) polishes it and yields the focal's standard deviation.

    Parameters
    ----------
    obj : (N, 3) float64 object points (metres); img : (N, 2) float64 ideal pixels.
    size : (w, h) image size; principal_point : (cx, cy) or None (image centre).
    fov_range_deg : (min, max) horizontal field of view searched.
    prior_mm, sensor_width_mm : optional focal prior (e.g. EXIF) -> ``prior_mm / sensor_width_mm * w`` px,
        as a log-normal penalty of relative width ``prior_sigma``.
    warn_rel_std : float; a :class:`MocapWarning` is issued (and ``info['poorly_determined']``
        set) when the focal's relative standard deviation exceeds it (long lenses: the error curve
        is flat because perspective hardly differs from scaled orthography).

    Returns
    -------
    focal_px : float; R : (3, 3); t : (3,); info : dict (``rms``, ``rel_std``, ``poorly_determined``,
    ``curve`` (n_grid, 2) focal/rms samples, ``prior_px``).
    """
    from scipy.optimize import minimize_scalar

    obj, img = np.asarray(obj, float), np.asarray(img, float)
    check_configuration(obj, view, names)
    w = size[0]
    fov = np.radians(np.asarray(fov_range_deg, float))
    f_hi, f_lo = (w / 2) / np.tan(fov[0] / 2), (w / 2) / np.tan(fov[1] / 2)
    prior_px = None
    if prior_mm is not None:
        if not sensor_width_mm:
            raise MocapError(f"view {view}: focal_mm needs sensor_width_mm to convert it to pixels", where=view)
        prior_px = float(prior_mm) / float(sensor_width_mm) * w

    def obj_fn(logf):
        e, _, _ = _pose_error(obj, img, np.exp(logf), size, principal_point)
        val = e * e * len(obj)
        if prior_px is not None:
            val += ((logf - np.log(prior_px)) / prior_sigma) ** 2
        return val

    grid = np.linspace(np.log(f_lo), np.log(f_hi), n_grid)
    # the coarse grid in one batched POSIT call (one "view" per focal length)
    Kg = np.stack([make_K(np.exp(g), size, principal_point) for g in grid])
    og, ig, mg = np.repeat(obj[None], n_grid, 0), np.repeat(img[None], n_grid, 0), np.ones((n_grid, len(obj)), bool)
    Rg, tg, _ = posit_batch(og, ig, mg, Kg)
    _, _, _, gi = refine_pose(og, ig, mg, Kg, Rg, tg, n_iter=4)
    vals = gi["rms"] ** 2 * len(obj)
    if prior_px is not None:
        vals = vals + ((grid - np.log(prior_px)) / prior_sigma) ** 2
    k = int(np.argmin(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
    res = minimize_scalar(obj_fn, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
    f = float(np.exp(res.x))
    _, R, t = _pose_error(obj, img, f, size, principal_point)
    K = make_K(f, size, principal_point)[None]
    m = np.ones((1, len(obj)), bool)
    pf = None if prior_px is None else np.array([prior_px])
    R2, t2, K2, info = refine_pose(obj[None], img[None], m, K, R[None], t[None], free_focal=np.array([True]),
                                   n_iter=10, prior_f=pf, prior_sigma_log=prior_sigma,
                                   f_bounds=np.array([[f_lo, f_hi]]))
    f2 = float(K2[0, 0, 0])
    rel = float(info["focal_rel_std"][0])
    poor = bool(not np.isfinite(rel) or rel > warn_rel_std or k in (0, n_grid - 1))
    if poor:
        warnings.warn(f"view {view}: the focal length is poorly determined (about {f2:.0f} px, "
                      f"relative uncertainty {rel:.0%}); long lenses need a known focal length "
                      f"(focal_px, or focal_mm + sensor_width_mm)", MocapWarning, stacklevel=2)
    curve = np.stack([np.exp(grid), np.sqrt(np.maximum(vals, 0) / len(obj))], 1)
    return f2, R2[0], t2[0], {"rms": float(info["rms"][0]), "rel_std": rel, "poorly_determined": poor,
                              "curve": curve, "prior_px": prior_px}


def estimate_focal_batch(obj, img, mask, sizes, principal_points=None, fov_range_deg=(3.0, 120.0), n_grid=16,
                         prior_f=None, prior_sigma_log=0.05):
    """Initial focal lengths of V views at once: a log-spaced grid (one batched POSIT for all
    views x focal lengths), then a bounded 7-DOF Gauss-Newton polish inside the best grid cell.

    Parameters
    ----------
    obj : (V, N, 3), img : (V, N, 2), mask : (V, N) bool — as :func:`posit_batch`.
    sizes : list of V (w, h); principal_points : list of V (cx, cy) or None.
    prior_f : (V,) focal prior in px (NaN = none).

    Returns
    -------
    focal : (V,) px; R : (V, 3, 3); t : (V, 3); info dict (``rms`` (V,), ``focal_rel_std`` (V,)).
    """
    obj, img, mask = np.asarray(obj, float), np.nan_to_num(np.asarray(img, float)), np.asarray(mask, bool)
    V, N, _ = obj.shape
    pps = principal_points or [None] * V
    fov = np.radians(np.asarray(fov_range_deg, float))
    w = np.array([s[0] for s in sizes], float)
    f_hi, f_lo = (w / 2) / np.tan(fov[0] / 2), (w / 2) / np.tan(fov[1] / 2)
    u = np.linspace(0.0, 1.0, n_grid)
    logf = np.log(f_lo)[:, None] + u[None] * np.log(f_hi / f_lo)[:, None]          # (V, G)
    Kg = np.stack([make_K(np.exp(logf[j, g]), sizes[j], pps[j]) for j in range(V) for g in range(n_grid)])
    og = np.repeat(obj, n_grid, 0)
    ig = np.repeat(img, n_grid, 0)
    mg = np.repeat(mask, n_grid, 0)
    Rg, tg, _ = posit_batch(og, ig, mg, Kg, max_iter=15, tol=1e-4)      # a grid sample, polished below
    Rg, tg, _, gi = refine_pose(og, ig, mg, Kg, Rg, tg, n_iter=3)
    cost = (gi["rms"] ** 2).reshape(V, n_grid) * mask.sum(1)[:, None]
    if prior_f is not None:
        pf = np.asarray(prior_f, float)
        cost = cost + np.where(np.isfinite(pf)[:, None], ((logf - np.log(np.where(np.isfinite(pf), pf, 1.0))[:, None])
                                                          / prior_sigma_log) ** 2, 0.0)
    k = np.argmin(cost, axis=1)
    sel = np.arange(V) * n_grid + k
    lo = np.exp(logf[np.arange(V), np.maximum(k - 1, 0)])
    hi = np.exp(logf[np.arange(V), np.minimum(k + 1, n_grid - 1)])
    R, t, K, info = refine_pose(obj, img, mask, Kg[sel], Rg[sel], tg[sel], free_focal=np.ones(V, bool), n_iter=8,
                                prior_f=prior_f, prior_sigma_log=prior_sigma_log, f_bounds=np.stack([lo, hi], 1))
    return K[:, 0, 0].copy(), R, t, info
