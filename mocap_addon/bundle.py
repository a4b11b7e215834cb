"""Bundle adjustment (beyond the thesis): joint least squares over poses, focal lengths and points.

``scipy.optimize.least_squares`` (trust-region reflective) on the pixel residuals with an analytic,
sparse Jacobian (``jac`` returns a ``scipy.sparse`` matrix; its pattern is ``jac_sparsity``).
Parameters per camera: a rotation increment ``w`` (axis-angle, ``R = exp(w) R0``), the translation
``t`` and, for views whose focal length is unknown, a zoom-dolly ``rho``: ``f = f0 e^rho`` while the
camera moves along its axis by ``(e^rho - 1) d0`` (``d0`` the start depth of the points' centroid),
which decouples the focal length from the badly conditioned focal/distance direction; then
every 3D point.




Gauge: the 7-DOF similarity of the world is left free (the solver's trust region keeps the step
bounded in the null space); callers fix it afterwards (metric scale + alignment, as
:func:`.calibrate.calibrate` does), and accuracy is always measured after a similarity fit.
An optional log-normal focal prior (e.g. from EXIF ``focal_mm``) adds one residual per view.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix

from .posit import so3_exp

__all__ = ["bundle_adjust"]


def bundle_adjust(R, t, K, P, pix, mask, free_focal=None, fix_cameras=None, prior_f=None, prior_sigma_log=0.05,
                  f_bounds=None, loss="linear", f_scale=2.0, max_nfev=100, xtol=1e-8, ftol=1e-9,
                  shape_prior=None, shape_sigma=0.05):
    """Refine cameras and points on the reprojection error.

    Parameters
    ----------
    R : (V, 3, 3), t : (V, 3), K : (V, 3, 3) starting cameras (OpenCV convention).
    P : (N, 3) starting points (metres).
    pix : (V, N, 2) ideal pixels; mask : (V, N) bool observations.
    free_focal : (V,) bool, views whose focal length is refined (default none).
    fix_cameras : (V,) bool, cameras kept fixed (default none).
    prior_f : (V,) focal prior in px (NaN = none), with ``prior_sigma_log`` (relative width).
    f_bounds : (V, 2) float, optional focal bounds in px (box constraints of the solver).
    loss, f_scale : robust loss of ``least_squares`` (default plain least squares).
    shape_prior : (N, 3) float, optional expected point positions (metres, NaN rows = no prior), e.g.
        the generic model's landmarks aligned onto the start points; each adds a residual
        ``(P_n - prior_n) / shape_sigma`` per coordinate. With a loose ``shape_sigma`` (5 cm, far above
        what a pixel is worth) it only decides the directions the pixels leave free: a side view that
        sees few landmarks can otherwise turn with the points it shares with one other view.

    Returns
    -------
    R, t, K, P : refined copies; info : dict (``success``, ``message``, ``nfev``, ``cost``,
    ``rms_px``).
    """
    R0, t0, K0, P0 = np.asarray(R, float), np.asarray(t, float), np.asarray(K, float), np.asarray(P, float)
    m = np.asarray(mask, bool)
    V, N = m.shape
    ff = np.zeros(V, bool) if free_focal is None else np.asarray(free_focal, bool)
    fc = np.zeros(V, bool) if fix_cameras is None else np.asarray(fix_cameras, bool)
    ff = ff & ~fc
    vi, ni = np.nonzero(m)                        # observations (view, point)
    M = len(vi)
    obs = pix[vi, ni]
    pri = np.zeros(V, bool) if prior_f is None else (np.isfinite(prior_f) & ff)
    prior_f = np.where(pri, prior_f if prior_f is not None else 1.0, 1.0)
    shp_idx = (np.zeros(0, int) if shape_prior is None
               else np.flatnonzero(np.all(np.isfinite(shape_prior), axis=1)))
    n_shape = 3 * len(shp_idx)
    shp_P0, shp_X = (P0[shp_idx], np.asarray(shape_prior, float)[shp_idx]) if n_shape else (None, None)

    d0 = np.einsum("vj,vj->v", R0[:, 2], np.broadcast_to(P0.mean(0), (V, 3))) + t0[:, 2]   # centroid depth
    # parameter layout
    cam_par = np.where(fc, 0, 6 + ff.astype(int))
    cam_off = np.concatenate([[0], np.cumsum(cam_par)])
    n_cam = int(cam_off[-1])
    n_par = n_cam + 3 * N

    def unpack(x):
        Rn, tn, Kn = R0.copy(), t0.copy(), K0.copy()
        for j in np.flatnonzero(~fc):
            o = cam_off[j]
            Rn[j] = so3_exp(x[o:o + 3]) @ R0[j]
            tn[j] = t0[j] + x[o + 3:o + 6]
            if ff[j]:   # zoom-dolly: f = f0 e^rho, and the camera moves along its axis to keep the scale
                e = np.exp(x[o + 6])
                Kn[j, 0, 0] = Kn[j, 1, 1] = K0[j, 0, 0] * e
                tn[j, 2] += (e - 1.0) * d0[j]
        Pn = P0 + x[n_cam:].reshape(N, 3)
        return Rn, tn, Kn, Pn

    def project(x):
        Rn, tn, Kn, Pn = unpack(x)
        Xw = np.einsum("mij,mj->mi", Rn[vi], Pn[ni])
        Xc = Xw + tn[vi]
        z = Xc[:, 2]
        f = Kn[vi, 0, 0]
        xy = Xc[:, :2] / z[:, None]
        return Rn, Kn, Xw, Xc, z, f, xy

    def fun(x):
        Rn, Kn, _, _, _, f, xy = project(x)
        r = (xy * f[:, None] + Kn[vi, :2, 2] - obs).ravel()
        if pri.any():
            rp = np.log(Kn[pri, 0, 0] / prior_f[pri]) / prior_sigma_log
            r = np.concatenate([r, rp])
        if n_shape:
            Ps = shp_P0 + x[n_cam:].reshape(N, 3)[shp_idx]  # the prior's points at x
            r = np.concatenate([r, ((Ps - shp_X) / shape_sigma).ravel()])
        return r

    # sparsity pattern: rows (2M [+ priors]) x columns
    rows, cols = [], []
    for k in range(2):
        rr = 2 * np.arange(M) + k
        for c in range(7):
            has = (~fc[vi]) & ((c < 6) | ff[vi])
            rows.append(rr[has])
            cols.append(cam_off[vi[has]] + c)
        for c in range(3):
            rows.append(rr)
            cols.append(n_cam + 3 * ni + c)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    n_pri = int(pri.sum())
    n_res = 2 * M + n_pri + n_shape
    prior_rows = 2 * M + np.arange(n_pri)
    prior_cols = cam_off[np.flatnonzero(pri)] + 6
    shape_rows = 2 * M + n_pri + np.arange(n_shape)
    shape_cols = n_cam + (3 * shp_idx[:, None] + np.arange(3)[None]).ravel()
    rows_all = np.concatenate([rows, prior_rows, shape_rows])
    cols_all = np.concatenate([cols, prior_cols, shape_cols])
    order = np.lexsort((cols_all, rows_all))
    rows_all, cols_all = rows_all[order], cols_all[order]
    sparsity = csr_matrix((np.ones(len(rows_all)), (rows_all, cols_all)), shape=(n_res, n_par))

    def jac(x):
        Rn, Kn, Xw, Xc, z, f, xy = project(x)
        dP = np.zeros((M, 2, 3))
        dP[:, 0, 0] = f / z
        dP[:, 0, 2] = -f * xy[:, 0] / z
        dP[:, 1, 1] = f / z
        dP[:, 1, 2] = -f * xy[:, 1] / z
        Sx = np.zeros((M, 3, 3))
        Sx[:, 0, 1], Sx[:, 0, 2], Sx[:, 1, 2] = Xw[:, 2], -Xw[:, 1], Xw[:, 0]
        Sx[:, 1, 0], Sx[:, 2, 0], Sx[:, 2, 1] = -Xw[:, 2], Xw[:, 1], -Xw[:, 0]
        Jw = dP @ Sx                                   # (M, 2, 3)
        Jp = dP @ Rn[vi]                               # (M, 2, 3) w.r.t. the point
        vals = {}
        blocks = []
        for k in range(2):
            for c in range(7):
                has = (~fc[vi]) & ((c < 6) | ff[vi])
                if c < 3:
                    blocks.append(Jw[has, k, c])
                elif c < 6:
                    blocks.append(dP[has, k, c - 3])
                else:
                    vh = vi[has]
                    blocks.append(xy[has, k] * f[has] + d0[vh] * Kn[vh, 0, 0] / K0[vh, 0, 0] * dP[has, k, 2])
            for c in range(3):
                blocks.append(Jp[:, k, c])
        data = np.concatenate(blocks)
        if pri.any():
            data = np.concatenate([data, np.full(int(pri.sum()), 1.0 / prior_sigma_log)])
        if n_shape:
            data = np.concatenate([data, np.full(n_shape, 1.0 / shape_sigma)])
        del vals
        J = csr_matrix((data[order], (rows_all, cols_all)), shape=(n_res, n_par))
        return J.toarray() if dense else J

    x0 = np.zeros(n_par)
    dense = False               # (the dense exact solver was slower here; LSMR on the sparse Jacobian)
    lb, ub = np.full(n_par, -np.inf), np.full(n_par, np.inf)
    if f_bounds is not None and ff.any():
        jf = np.flatnonzero(ff)
        lb[cam_off[jf] + 6] = np.minimum(np.log(f_bounds[jf, 0] / K0[jf, 0, 0]), -1e-6)
        ub[cam_off[jf] + 6] = np.maximum(np.log(f_bounds[jf, 1] / K0[jf, 0, 0]), 1e-6)
    sol = least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf",
                        tr_solver="exact" if dense else "lsmr", x_scale="jac", loss=loss,
                        f_scale=f_scale, max_nfev=max_nfev, xtol=xtol, ftol=ftol)
    Rn, tn, Kn, Pn = unpack(sol.x)
    r = fun(sol.x)[:2 * M].reshape(M, 2)
    info = {"success": bool(sol.success), "message": str(sol.message), "nfev": int(sol.nfev),
            "cost": float(sol.cost), "rms_px": float(np.sqrt((r ** 2).sum(1).mean())),
            "mean_px": float(np.linalg.norm(r, axis=1).mean()), "sparsity": sparsity}
    return Rn, tn, Kn, Pn, info
