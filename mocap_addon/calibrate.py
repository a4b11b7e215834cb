"""Calibration from the body itself: the alternating POSIT / triangulation loop (thesis 4.3).

Three setups (thesis 4.5.1):

1. ``cameras given`` — every view carries a fixed camera: one triangulation.
2. ``initial poses`` — views carry initial cameras: triangulate first, then alternate.
3. ``nothing given`` — the generic model's landmarks (scaled to the subject's height) are the
   first 3D points: POSIT first, then alternate.

The loop stops when the relative change of the mean reprojection error stays below ``tol`` for
``patience`` consecutive iterations, or at ``max_iter``; it always returns the BEST iterate (the
plain alternation can drift after its first iterations; ``history`` records every iteration so
that the drift can be seen). Beyond the thesis: rays weighted to pixels in the triangulation,
a Gauss-Newton polish after POSIT, focal lengths refined inside the loop for views without one,
and an optional final bundle adjustment (:mod:`.bundle`), reported separately.

Gauge: in setup 3 the reconstruction is brought to metric scale (``subject_height_m``, else the
generic model's height) and rigidly aligned with the generic model's landmarks (Z up, standing
where the generic model stands). In setups 1 and 2 the given cameras define the world.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .camera import Camera, make_K
from .errors import MocapError, MocapWarning
from .posit import check_configuration, estimate_focal_batch, posit_batch, refine_pose, reprojection_residuals
from .small_linalg import inv3
from .triangulate import triangulate_rays

__all__ = ["View", "CalibrationResult", "calibrate", "landmark_height", "similarity_fit", "MIN_LANDMARKS"]

MIN_LANDMARKS = 6
FOOT_LANDMARKS = ("heel_l", "heel_r", "toe_l", "toe_r", "ankle_l", "ankle_r")


@dataclass
class View:
    """One photo's input to the calibration.

    Attributes
    ----------
    name : str view name.
    landmarks : dict name -> (2,) pixel (OpenCV centres, already undistorted), or a pair
        ``(names list, (n, 2) array)``.
    size : (w, h) image size in pixels.
    focal_px : float or None (None = estimate it).
    principal_point : (cx, cy) or None (image centre).
    focal_mm, sensor_width_mm : optional focal prior for an estimated focal length.
    camera : Camera or None — initial (setup 2) or fixed (setup 1, with ``fixed=True``) camera.
    fixed : bool.
    """

    name: str
    landmarks: object
    size: tuple
    focal_px: float | None = None
    principal_point: tuple | None = None
    focal_mm: float | None = None
    sensor_width_mm: float | None = None
    camera: Camera | None = None
    fixed: bool = False

    def names_pixels(self):
        if isinstance(self.landmarks, dict):
            names = list(self.landmarks)
            px = np.array([np.asarray(self.landmarks[n], float).reshape(2) for n in names]).reshape(-1, 2)
        else:
            names, px = self.landmarks
            names, px = list(names), np.asarray(px, float).reshape(-1, 2)
        return names, px


@dataclass
class CalibrationResult:
    """Output of :func:`calibrate`.

    Attributes
    ----------
    cameras : dict view -> Camera (solved or given).
    points : dict landmark -> (3,) float64 reconstructed world position (metres).
    view_errors : dict view -> mean reprojection error (px); view_max : dict view -> max (px).
    landmark_errors : dict landmark -> mean reprojection error over its views (px).
    residuals : dict view -> dict landmark -> px.
    mean_error, std_error : float px over all observations.
    history : list of dicts per iteration (``iter``, ``mean_px``, ``rot_change_deg``, ``pos_change_m``).
    best_iter : int; converged : bool; stop_reason : str; setup : int (1, 2, 3).
    given : dict of flags (``cameras_fixed``, ``cameras_initial``, ``focal_given`` per view,
        ``subject_height``), for the report.
    focal_estimated : dict view -> {focal_px, rel_std, poorly_determined}.
    loop : dict — the loop's own result (``mean_error``, cameras/points) when bundle adjustment ran.
    warnings : list[str]; timings : dict stage -> seconds.
    """

    cameras: dict
    points: dict
    view_errors: dict
    view_max: dict
    landmark_errors: dict
    residuals: dict
    mean_error: float
    std_error: float
    history: list
    best_iter: int
    converged: bool
    stop_reason: str
    setup: int
    given: dict
    focal_estimated: dict = field(default_factory=dict)
    focal_starts: list = field(default_factory=list)
    """With focal lengths estimated: per start tried (``start``, ``mean_error_px``, ``focal_px`` per view;
    None for a start that failed), see :data:`FOCAL_STARTS_DEG`."""
    loop: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    scale: float = 1.0

    def to_report(self) -> dict:
        """Plain-JSON summary for report.json."""
        return {"setup": self.setup, "given": self.given, "mean_error_px": self.mean_error,
                "std_error_px": self.std_error, "view_errors_px": self.view_errors,
                "view_max_px": self.view_max, "landmark_errors_px": self.landmark_errors,
                "residuals_px": self.residuals, "iterations": len(self.history), "best_iter": self.best_iter,
                "converged": self.converged, "stop_reason": self.stop_reason, "history": self.history,
                "focal_estimated": self.focal_estimated, "focal_starts": self.focal_starts,
                "loop": {k: v for k, v in self.loop.items() if k in ("mean_error_px", "iterations")},
                "cameras": {k: c.to_dict() for k, c in self.cameras.items()},
                "warnings": list(self.warnings), "timings_s": self.timings}


# ---------------------------------------------------------------------------- geometry helpers
def similarity_fit(X, Y, scale=True):
    """Umeyama: ``s, R, T`` minimising ``|s R X + T - Y|^2`` for (N, 3) point sets."""
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    mx, my = X.mean(0), Y.mean(0)
    A, B = X - mx, Y - my
    U, S, Vt = np.linalg.svd(B.T @ A / len(X))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (A ** 2).sum(1).mean()) if scale else 1.0
    return s, R, my - s * R @ mx


def landmark_height(points: dict):
    """Standing height proxy (m): ``head_top`` to the mean of the foot landmarks, or None."""
    if "head_top" not in points:
        return None
    feet = [points[n] for n in FOOT_LANDMARKS if n in points and np.all(np.isfinite(points[n]))]
    if not feet:
        return None
    return float(np.linalg.norm(np.asarray(points["head_top"]) - np.mean(feet, 0)))


def _transform_cameras(R, t, s, Rs, Ts):
    """Apply the world similarity ``X' = s Rs X + Ts`` to cameras (V,3,3), (V,3)."""
    C = -np.einsum("vji,vj->vi", R, t)
    C2 = s * C @ Rs.T + Ts
    R2 = R @ Rs.T
    return R2, -np.einsum("vij,vj->vi", R2, C2)


def _rot_change_deg(Ra, Rb):
    c = (np.einsum("vij,vij->v", Ra, Rb) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


# ---------------------------------------------------------------------------- validation
def _validate(views, model_points):
    warn = []
    seen = {}
    for v in views:
        names, px = v.names_pixels()
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise MocapError(f"view {v.name}: landmark {dup[0]} is given more than once", where=f"{v.name}:{dup[0]}")
        for n, p in zip(names, px):
            if n not in model_points:
                raise MocapError(f"view {v.name}: unknown landmark {n!r} (the model has no such landmark)",
                                 where=f"{v.name}:{n}")
            if not np.all(np.isfinite(p)):
                raise MocapError(f"view {v.name}: landmark {n} has a non-finite pixel {p.tolist()}",
                                 where=f"{v.name}:{n}")
            w, h = v.size
            if not (-0.5 <= p[0] <= w - 0.5 and -0.5 <= p[1] <= h - 0.5):
                raise MocapError(f"view {v.name}: landmark {n} at ({p[0]:.1f}, {p[1]:.1f}) is outside the "
                                 f"{w}x{h} image", where=f"{v.name}:{n}")
            seen.setdefault(n, []).append(v.name)
    single = sorted(n for n, vs in seen.items() if len(vs) < 2)
    for n in single:
        warn.append(f"landmark {n} is marked in one view only ({seen[n][0]}); it is skipped "
                    f"(a point needs two views to be reconstructed)")
    used = [n for n in model_points if n in seen and n not in single]
    for v in views:
        names, _ = v.names_pixels()
        k = sum(1 for n in names if n in used)
        if k < MIN_LANDMARKS:
            raise MocapError(f"view {v.name} has {k} landmarks seen in at least two views; calibration needs at "
                             f"least {MIN_LANDMARKS}", where=v.name)
    return used, warn


# ---------------------------------------------------------------------------- the loop
FOCAL_STARTS_DEG = (35.0, 55.0, 75.0)
"""Horizontal fields of view (deg) also tried as the starting focal length of every view without one,
besides the estimate fitted to the generic model's landmarks (:func:`calibrate`'s ``focal_starts_deg``):
the loop holds the starting focal lengths and only the final bundle adjustment frees them, so a start
far off (the generic model's stance and proportions are not the subject's; with wide lenses and a
camera ring the fit often ends at a bound of its 3-120 deg range) can leave the solution in a wrong
minimum, or on the slide towards an orthographic camera. The start whose calibration reprojects best
is kept (``CalibrationResult.focal_starts`` lists those tried). Tried only when the fitted start leaves
doubt (:data:`FOCAL_STARTS_TRUST_PX`)."""


FOCAL_STARTS_TRUST_PX = 2.0
"""The other focal starts are tried only when the fitted start's calibration leaves doubt: an estimated
focal length poorly determined (``focal_estimated``), or a mean reprojection error above this (px)."""


FOCAL_PRIOR_SIGMA_LOG = 0.05
"""Width (relative) of every focal-length prior: ``focal_mm``'s and a tie's (:data:`TIE_FOCAL`), in the
loop's pose refinement and in the bundle adjustment (unless ``bundle_kwargs`` sets
``prior_sigma_log``); a zoom difference of a few percent passes."""

TIE_FOCAL = True
"""With focal lengths estimated, a view whose focal length stays poorly determined after the starts
(:data:`FOCAL_STARTS_DEG`) is tied, as a prior of :data:`FOCAL_PRIOR_SIGMA_LOG`, to the focal length the
well-determined views of the same image size agree on (their precision-weighted geometric mean; all
such views' when none is well determined): the clicks leave that focal length to their noise, and the
cameras of a capture are often of one model. Kept only if the mean reprojection error rises by at
most :data:`TIE_ACCEPT` (the data would contradict the tie otherwise)."""

TIE_ACCEPT = (1.10, 0.3)
"""(ratio, px): the tied calibration is kept when its mean reprojection error is at most ratio x the
untied one's + px. Not tighter: with the few landmarks a side or back view shares, the untied fit
follows the clicks' noise (a 4-camera ring whose cameras all had one focal length, clicks with 1.5 px
noise: 0.29 px untied with one focal length 120 % too long, 0.49 px tied)."""


def _tie_references(views, res, free):
    """(V,) px focal length each poorly determined free view of ``res`` is tied to (NaN = not tied), see
    :data:`TIE_FOCAL`."""
    V = len(views)
    ref = np.full(V, np.nan)
    info = res.focal_estimated
    for j, v in enumerate(views):
        e = info.get(v.name)
        if not free[j] or e is None or not e["poorly_determined"] or v.focal_mm is not None:
            continue
        same = [i for i, u in enumerate(views) if i != j and free[i] and tuple(u.size) == tuple(v.size)
                and u.name in info and np.isfinite(info[u.name]["rel_std"])]
        good = [i for i in same if not info[views[i].name]["poorly_determined"]]
        use = good or ([j] + same if same else [])
        if not use:
            continue
        f = np.array([info[views[i].name]["focal_px"] for i in use])
        w = np.array([1.0 / max(info[views[i].name]["rel_std"], 1e-3) ** 2 for i in use])
        ref[j] = float(np.exp(np.sum(w * np.log(f)) / w.sum()))
    return ref


def _trusted(res, reliable_px):
    """True when a calibration with estimated focal lengths needs no other start (see
    :data:`FOCAL_STARTS_TRUST_PX`)."""
    return (res.mean_error <= reliable_px
            and not any(v["poorly_determined"] for v in res.focal_estimated.values()))


def calibrate(views, model_points, subject_height_m=None, model_height_m=None, bundle=False,
              max_iter=100, tol=1e-4, patience=3, weights="pixel", polish=True, fail_px=50.0,
              bundle_kwargs=None, loop_focal=False, gauge_each_iter=True, on_iter=None, shape_prior_m=0.02,
              focal_starts_deg=FOCAL_STARTS_DEG, focal_init=None, tie_focal=TIE_FOCAL, focal_tie_px=None):
    """Calibrate the cameras and reconstruct the landmarks (thesis ch. 4, setups 1-3).

    With focal lengths to estimate (setup 3, views without ``focal_px``) the calibration starts from the
    focal lengths fitted to the generic model's landmarks; when that leaves doubt (:func:`_trusted`) it
    runs again from each of ``focal_starts_deg`` (the same field of view for all those views; None or
    () = the fitted start only) and the start with the lowest mean reprojection error after the bundle
    adjustment wins (``on_iter`` sees every run's iterations). ``focal_init`` (V,) px (NaN = fit it) sets
    one start directly (what each of those runs uses). Then, with ``tie_focal``, a focal length still
    poorly determined is tied to the other views' (:data:`TIE_FOCAL`; ``focal_tie_px`` (V,) px, NaN =
    none, sets such ties directly, as a prior of :data:`FOCAL_PRIOR_SIGMA_LOG`). The other parameters are
    those of a single run:

    Parameters
    ----------
    views : list of :class:`View`.
    model_points : dict landmark -> (3,) generic-model landmark position (metres, the rest mesh).
    subject_height_m : float, optional subject standing height (metric scale, setup 3).
    model_height_m : float, optional generic model height; default the landmark height of the
        generic model (head_top to feet) is scaled by ``subject_height_m / model_height_m``.
    bundle : bool, run the final bundle adjustment (:func:`.bundle.bundle_adjust`).
    max_iter, tol, patience : stopping rule (relative change of mean reprojection error < tol for
        ``patience`` iterations, or the cap).
    weights : ``'pixel'`` (rays weighted by (f/depth)^2) or ``None`` (the thesis's unit weights).
    polish : bool, Gauss-Newton polish after POSIT (False = the thesis's plain POSIT).
    loop_focal : bool, also refine unknown focal lengths inside the loop after it converged with
        the initial ones (coordinate descent; slow and weak). By default they are held in the loop
        and freed in the final joint least squares, which then always runs for unknown focals.
    gauge_each_iter : bool, re-fix the metric scale after every triangulation (setup 3); False lets
        the plain alternation's scale drift as in the thesis (it is fixed once at the end).
    on_iter : callable ``(iteration, R (V,3,3), t (V,3), K (V,3,3), P (N,3), names)``, optional
        — observes every iterate (e.g. to measure drift against ground truth).
    fail_px : float, a best iterate whose mean error exceeds this raises :class:`MocapError`.
    shape_prior_m : float or None, beyond the thesis (setup 3, bundle adjustment): the generic model's
        head and trunk landmarks (:data:`SHAPE_PRIOR_LANDMARKS`, little changed by a stance), aligned
        onto the reconstruction by a similarity, pull their points with this standard deviation
        (metres). Loose enough that the pixels decide wherever they can; it settles the directions
        they leave free (a side view that sees few landmarks turning with the points it shares with
        one other view). Used only when a view has fewer than :data:`SHAPE_PRIOR_MIN_LANDMARKS`
        landmarks (elsewhere the pixels pin everything down and the prior only costs time). None = off.

    Returns
    -------
    :class:`CalibrationResult`
    """
    views = list(views)
    starts = list(focal_starts_deg or ())
    free = [v.focal_px is None and v.camera is None for v in views]
    if focal_init is None and starts and any(free) and len(views) >= 2:
        kw = dict(subject_height_m=subject_height_m, model_height_m=model_height_m, bundle=bundle,
                  max_iter=max_iter, tol=tol, patience=patience, weights=weights, polish=polish, fail_px=fail_px,
                  bundle_kwargs=bundle_kwargs, loop_focal=loop_focal, gauge_each_iter=gauge_each_iter,
                  on_iter=on_iter, shape_prior_m=shape_prior_m, focal_starts_deg=None, tie_focal=False)
        t0 = time.perf_counter()
        inits = [None] + [np.array([(v.size[0] / 2) / np.tan(np.radians(fov) / 2) if f else np.nan
                                    for v, f in zip(views, free)]) for fov in starts]
        runs, errors = [], []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for i, init in enumerate(inits):
                try:
                    runs.append(calibrate(views, model_points, focal_init=init, **kw))
                except MocapError as e:   # this start failed (e.g. did not converge); another may not
                    runs.append(None)
                    errors.append(e)
                if i == 0 and runs[0] is not None and _trusted(runs[0], reliable_px=FOCAL_STARTS_TRUST_PX):
                    break   # the fitted start gave a sound calibration: the other starts are not needed
        ok = [r for r in runs if r is not None]
        if not ok:
            raise errors[0]
        k = min((i for i, r in enumerate(runs) if r is not None), key=lambda i: runs[i].mean_error)
        best = runs[k]
        tried = [{"start": "generic model fit" if i == 0 else f"{starts[i - 1]:g} deg",
                  "mean_error_px": None if r is None else r.mean_error,
                  "focal_px": None if r is None else {n: float(c.K[0, 0]) for n, c in r.cameras.items()}}
                 for i, r in enumerate(runs)]
        best.focal_starts = tried
        best.timings["focal_starts"] = time.perf_counter() - t0
        if k != 0:
            best.warnings.append(f"focal lengths: the calibration from a {starts[k - 1]:g} deg start reprojected "
                                 f"best ({best.mean_error:.2f} px; the fit to the generic model "
                                 + (f"{runs[0].mean_error:.2f} px)" if runs[0] is not None else "failed)"))
        if tie_focal:
            ref = _tie_references(views, best, free)
            if np.isfinite(ref).any():
                init = np.array([float(best.cameras[v.name].K[0, 0]) if f else np.nan for v, f in zip(views, free)])
                init = np.where(np.isfinite(ref), ref, init)
                with warnings.catch_warnings(record=True) as caught_tied:
                    warnings.simplefilter("always")
                    try:
                        tied = calibrate(views, model_points, focal_init=init, focal_tie_px=ref, **kw)
                    except MocapError:
                        tied = None
                names = ", ".join(v.name for v, r in zip(views, ref) if np.isfinite(r))
                ratio, px = TIE_ACCEPT
                if tied is not None and tied.mean_error <= ratio * best.mean_error + px:
                    tied.focal_starts, tied.timings["focal_starts"] = best.focal_starts, best.timings["focal_starts"]
                    tied.warnings = [w_ for w_ in best.warnings if w_.startswith("focal lengths: the calibration from")
                                     ] + tied.warnings
                    best = tied
                    caught = caught_tied
                else:
                    best.warnings.append(
                        f"focal lengths: tying the poorly determined focal length of {names} to the other views' "
                        + (f"failed to converge" if tied is None else
                           f"raised the mean reprojection error from {best.mean_error:.2f} to {tied.mean_error:.2f} "
                           f"px") + "; kept untied")
        # re-issue the chosen run's warnings only (the others' concern solutions that were not kept)
        issued = set()
        for w_ in caught:
            m = str(w_.message)
            if m in best.warnings and m not in issued:
                issued.add(m)
                warnings.warn(w_.message, w_.category, stacklevel=2)
        return best
    t_start = time.perf_counter()
    timings = {}
    if not views:
        raise MocapError("no views to calibrate")
    if len(views) < 2:
        raise MocapError(f"calibration needs at least 2 views; got 1 ({views[0].name})")
    used, warn = _validate(views, model_points)
    L = used
    lidx = {n: i for i, n in enumerate(L)}
    V, N = len(views), len(L)
    pix = np.zeros((V, N, 2))
    mask = np.zeros((V, N), bool)
    parsed = [v.names_pixels() for v in views]   # (names, (n, 2) pixels) per view
    for j, (names, px) in enumerate(parsed):
        for n, p in zip(names, px):
            if n in lidx:
                pix[j, lidx[n]] = p
                mask[j, lidx[n]] = True
    G = np.array([np.asarray(model_points[n], float) for n in L])

    fixed = np.array([v.camera is not None and v.fixed for v in views])
    init = np.array([v.camera is not None for v in views])
    if fixed.any() and not fixed.all():
        raise MocapError("either all views have fixed cameras (setup 1) or none; views "
                         + ", ".join(v.name for v, f in zip(views, fixed) if not f) + " have none")
    if init.any() and not init.all():
        raise MocapError("initial cameras must be given for all views or none; missing for "
                         + ", ".join(v.name for v, f in zip(views, init) if not f))
    setup = 1 if fixed.all() else (2 if init.all() else 3)
    focal_given = np.array([v.focal_px is not None or (v.camera is not None and setup < 3) for v in views])
    free_focal = ~focal_given & (setup != 1)

    # metric scale of the generic landmarks (setup 3)
    gpts = {n: np.asarray(model_points[n], float) for n in model_points}
    gh = landmark_height(gpts)
    scale0 = 1.0
    if subject_height_m is not None:
        if gh is None:
            raise MocapError("subject_height_m needs the landmarks head_top and a foot landmark (heel, toe or "
                             "ankle) on the model")
        # model_height_m: the generic mesh's standing height; without it the landmark height stands for it
        scale0 = float(subject_height_m) / float(model_height_m or gh)
    target_h = gh * scale0 if gh is not None else None
    G0 = G.mean(0) + (G - G.mean(0)) * scale0

    K = np.zeros((V, 3, 3))
    for j, v in enumerate(views):
        if v.focal_px is not None:
            K[j] = make_K(float(v.focal_px), v.size, v.principal_point)
        elif v.camera is not None:
            K[j] = v.camera.K
    prior = np.full(V, np.nan)
    for j, v in enumerate(views):
        if v.focal_mm is not None and v.sensor_width_mm:
            prior[j] = float(v.focal_mm) / float(v.sensor_width_mm) * v.size[0]
    tie = np.full(V, np.nan) if focal_tie_px is None else np.asarray(focal_tie_px, float)
    tie = np.where(free_focal & np.isnan(prior), tie, np.nan)
    prior = np.where(np.isfinite(tie), tie, prior)   # a tie is a focal prior like focal_mm's

    focal_info = {}
    t0 = time.perf_counter()
    if setup in (1, 2):
        R = np.stack([v.camera.R for v in views])
        t = np.stack([v.camera.t for v in views])
        P = _triangulate(R, t, K, pix, mask, weights)
        refused = ~np.all(np.isfinite(P), 1)
        for i in np.flatnonzero(refused):
            warn.append(f"landmark {L[i]} could not be triangulated from the given cameras (nearly parallel "
                        f"rays); it is left out")
        if refused.sum() > N - 4:
            raise MocapError(f"only {N - int(refused.sum())} landmarks could be triangulated from the given cameras "
                             f"(their rays are nearly parallel: are the cameras at the same place?)")
        if refused.any():
            P[refused] = G0[refused] - G0.mean(0) + np.nanmean(P, 0)   # placeholder, masked out below
            mask[:, refused] = False
    else:
        for j, v in enumerate(views):
            check_configuration(G0[mask[j]], v.name, [n for n, m in zip(L, mask[j]) if m])
        jf = np.flatnonzero(free_focal)
        if focal_init is not None:   # a given start for some views: fit only the others
            fi = np.asarray(focal_init, float)
            for j in jf[np.isfinite(fi[jf])]:
                K[j] = make_K(float(fi[j]), views[j].size, views[j].principal_point)
            jf = jf[~np.isfinite(fi[jf])]
        if len(jf):
            obj0 = np.broadcast_to(G0, (V, N, 3))[jf]
            f0, _, _, _ = estimate_focal_batch(obj0, pix[jf], mask[jf], [views[j].size for j in jf],
                                               [views[j].principal_point for j in jf], prior_f=prior[jf])
            for j, f in zip(jf, f0):
                K[j] = make_K(float(f), views[j].size, views[j].principal_point)
        R = t = None
        P = G0.copy()
    timings["init"] = time.perf_counter() - t0

    history = []
    best = None
    calm = 0
    stop = "iteration cap"
    converged = setup == 1
    prev_err = None
    t0 = time.perf_counter()
    n_loop = 0 if setup == 1 else max_iter
    if setup == 1:
        err = _mean_err(P, pix, mask, K, R, t)
        history.append({"iter": 0, "mean_px": err, "rot_change_deg": 0.0, "pos_change_m": 0.0})
        best = (err, 0, R.copy(), t.copy(), K.copy(), P.copy())
        stop = "cameras given: one triangulation"
    # unknown focal lengths: first converge with the initial focal lengths held, then free them
    # (freeing them from the generic model's points lets the focal/depth pairs slide off to the
    # orthographic limit); bounded to a 3-120 deg field of view
    loop_free = np.zeros(V, bool)
    fb = np.array([[(v.size[0] / 2) / np.tan(np.radians(60)), (v.size[0] / 2) / np.tan(np.radians(1.5))]
                   for v in views])
    phase = 1
    for it in range(1, n_loop + 1):
        obj = np.broadcast_to(P, (V, N, 3))
        # with the Gauss-Newton polish after it, POSIT need not be iterated to machine precision
        Rn, tn, _ = posit_batch(obj, pix, mask, K, max_iter=20 if polish else 100, tol=1e-5 if polish else 1e-8,
                                R0=R, t0=t)
        if polish or loop_free.any():
            Rn, tn, K, _ = refine_pose(obj, pix, mask, K, Rn, tn, free_focal=loop_free, n_iter=2,
                                       prior_f=prior, prior_sigma_log=FOCAL_PRIOR_SIGMA_LOG, f_bounds=fb)
        Pn = _triangulate(Rn, tn, K, pix, mask, weights, ref=P.mean(0))
        bad = ~np.all(np.isfinite(Pn), 1)
        if bad.any():
            Pn[bad] = P[bad]
        if setup == 3 and target_h is not None and gauge_each_iter:   # keep the metric gauge every iteration
            h = landmark_height(dict(zip(L, Pn)))
            if h:
                s = target_h / h
                c = Pn.mean(0)
                Pn = c + (Pn - c) * s
                Rn, tn = _transform_cameras(Rn, tn, s, np.eye(3), (1 - s) * c)
        err = _mean_err(Pn, pix, mask, K, Rn, tn)
        if R is not None:
            drot = float(_rot_change_deg(Rn, R).max())
            dpos = float(np.linalg.norm(_centers(Rn, tn) - _centers(R, t), axis=1).max())
        else:
            drot = dpos = None       # no previous cameras (setup 3, first iteration)
        R, t, P = Rn, tn, Pn
        if on_iter is not None:
            on_iter(it, R, t, K, P, L)
        history.append({"iter": it, "mean_px": err, "rot_change_deg": drot, "pos_change_m": dpos, "phase": phase})
        if best is None or err < best[0]:
            best = (err, it, R.copy(), t.copy(), K.copy(), P.copy())
        if prev_err is not None and (abs(prev_err - err) / max(prev_err, 1e-12) < tol or abs(prev_err - err) < 1e-7):
            calm += 1
            if calm >= patience and phase == 1 and free_focal.any() and loop_focal:
                phase, loop_free, calm = 2, free_focal.copy(), 0
            elif calm >= patience:
                stop = f"relative change of the mean reprojection error < {tol:g} for {patience} iterations"
                converged = True
                break
        else:
            calm = 0
        prev_err = err
    timings["loop"] = time.perf_counter() - t0
    err, best_it, R, t, K, P = best
    if not converged:
        warn.append(f"the calibration loop did not meet its stopping rule in {max_iter} iterations; "
                    f"kept its best iterate (#{best_it}, {err:.2f} px)")

    loop_info = {}
    auto_bundle = bool(free_focal.any() and not bundle and setup != 1)
    if auto_bundle:
        warn.append("focal lengths were estimated: the joint least squares over poses, focal lengths and points "
                    "(bundle adjustment) ran after the loop, since the alternation alone does not pin them down")
    if (bundle or auto_bundle) and setup != 1:
        from .bundle import bundle_adjust

        loop_info = {"mean_error_px": err, "iterations": len(history), "cameras": (R.copy(), t.copy(), K.copy()),
                     "points": P.copy()}
        t0 = time.perf_counter()
        kw = dict(bundle_kwargs or {})
        kw.setdefault("prior_sigma_log", FOCAL_PRIOR_SIGMA_LOG)
        weak = [v.name for j, v in enumerate(views) if mask[j].sum() < SHAPE_PRIOR_MIN_LANDMARKS]
        extra = []
        if shape_prior_m and setup == 3 and "shape_prior" not in kw and weak:
            # head/trunk landmarks marked in one view only join the adjustment at their prior position:
            # one ray and the prior pin such a point, and its pixel then helps pin its camera
            marked = {n for names, _ in parsed for n in names}
            extra = [n for n in SHAPE_PRIOR_LANDMARKS if n in model_points and n not in lidx
                     and n in marked] if SINGLE_VIEW_IN_BUNDLE else []
            Gx = G.mean(0) + (np.array([np.asarray(model_points[n], float) for n in extra]).reshape(-1, 3)
                              - G.mean(0)) * scale0
            prior_pts, prior_x = _shape_prior(P, G0, L, Gx)
            if prior_pts is not None:
                kw.update(shape_prior=np.concatenate([prior_pts, prior_x]), shape_sigma=float(shape_prior_m))
                warn.append(f"view(s) {', '.join(weak)} have fewer than {SHAPE_PRIOR_MIN_LANDMARKS} landmarks: the "
                            f"bundle adjustment also used the generic model's head and trunk layout as a loose "
                            f"prior ({100 * shape_prior_m:.0f} cm); mark more landmarks there if you can")
                if extra:
                    warn.append(f"landmark(s) {', '.join(extra)}, marked in one view only, helped place their "
                                f"cameras in the bundle adjustment (at the generic model's layout, "
                                f"{100 * shape_prior_m:.0f} cm); they are not reconstructed")
            else:
                extra = []
        if extra:
            pix_x, mask_x = np.zeros((V, len(extra), 2)), np.zeros((V, len(extra)), bool)
            for j, (names, px) in enumerate(parsed):
                for n, p in zip(names, px):
                    if n in extra:
                        pix_x[j, extra.index(n)], mask_x[j, extra.index(n)] = p, True
            R, t, K, Px, binfo = bundle_adjust(R, t, K, np.concatenate([P, prior_x]), np.concatenate([pix, pix_x], 1),
                                               np.concatenate([mask, mask_x], 1), free_focal=free_focal,
                                               prior_f=prior, f_bounds=fb, **kw)
            P = Px[:N]
        else:
            R, t, K, P, binfo = bundle_adjust(R, t, K, P, pix, mask, free_focal=free_focal, prior_f=prior,
                                              f_bounds=fb, **kw)
        timings["bundle"] = time.perf_counter() - t0
        if not binfo["success"]:
            warn.append(f"bundle adjustment did not converge ({binfo['message']})")

    # gauge: metric scale + align with the generic model (setup 3)
    scale = 1.0
    if setup == 3:
        if target_h is not None:
            h = landmark_height(dict(zip(L, P)))
            if h:
                scale = target_h / h
        _, Rs, Ts = similarity_fit(P * scale, G0, scale=False)
        P = (P * scale) @ Rs.T + Ts
        R, t = _transform_cameras(R, t, scale, Rs, Ts)
    elif setup == 2:
        # the alternation lets the world drift (gauge freedom): bring it back onto the initial
        # cameras (similarity on the camera centres), so that the given world frame is kept
        C_init = np.stack([v.camera.center for v in views])
        s2, Rs, Ts = similarity_fit(_centers(R, t), C_init, scale=True)
        P = s2 * P @ Rs.T + Ts
        R, t = _transform_cameras(R, t, s2, Rs, Ts)
    if setup == 2 and subject_height_m is not None and gh is not None:
        h = landmark_height(dict(zip(L, P)))
        if h:
            scale = target_h / h
            c = P.mean(0)
            P = c + (P - c) * scale
            R, t = _transform_cameras(R, t, scale, np.eye(3), (1 - scale) * c)

    keep = mask.any(0)
    res = reprojection_residuals(np.broadcast_to(P, (V, N, 3)), pix, mask, K, R, t)
    rn = np.linalg.norm(res, axis=2)
    all_r = rn[mask]
    cams = {}
    for j, v in enumerate(views):
        cams[v.name] = Camera(K[j].copy(), R[j].copy(), t[j].copy(), v.size, name=v.name)
    for j in np.flatnonzero(free_focal):
        v = views[j]
        obj = np.broadcast_to(P, (V, N, 3))[j:j + 1]
        _, _, _, inf = refine_pose(obj, pix[j:j + 1], mask[j:j + 1], K[j:j + 1], R[j:j + 1], t[j:j + 1],
                                   free_focal=np.array([True]), n_iter=1)
        rel = float(inf["focal_rel_std"][0])
        poor = bool(not np.isfinite(rel) or rel > 0.05)
        focal_info[v.name] = {"focal_px": float(K[j, 0, 0]), "rel_std": rel, "poorly_determined": poor,
                              "prior_px": None if not np.isfinite(prior[j]) else float(prior[j]),
                              "tied_to_px": None if not np.isfinite(tie[j]) else float(tie[j])}
        fov = float(np.degrees(2 * np.arctan(v.size[0] / 2 / K[j, 0, 0])))
        if np.isfinite(tie[j]):
            msg = (f"view {v.name}: its focal length, poorly determined by the clicks alone ({int(mask[j].sum())} "
                   f"landmarks shared with other views), was tied to the other views' ({tie[j]:.0f} px, a "
                   f"{100 * FOCAL_PRIOR_SIGMA_LOG:.0f} % prior): {K[j, 0, 0]:.0f} px, {fov:.0f} deg wide (relative "
                   f"uncertainty now {rel:.0%}); give it (focal_px, or focal_mm with sensor_width_mm) if its camera "
                   f"or zoom differs")
            warn.append(msg)
            warnings.warn(msg, MocapWarning, stacklevel=2)
        elif poor:
            msg = (f"view {v.name}: the focal length is poorly determined ({K[j, 0, 0]:.0f} px, {fov:.0f} deg "
                   f"wide, relative uncertainty {rel:.0%}); give it (focal_px, or focal_mm with sensor_width_mm) "
                   f"if you know it: a long lens, or few landmarks shared with other views ({int(mask[j].sum())} "
                   f"here), leaves it to the clicks' noise")
            warn.append(msg)
            warnings.warn(msg, MocapWarning, stacklevel=2)
    view_err = {v.name: float(rn[j, mask[j]].mean()) for j, v in enumerate(views)}
    view_max = {v.name: float(rn[j, mask[j]].max()) for j, v in enumerate(views)}
    lm_err = {n: float(rn[mask[:, i], i].mean()) for i, n in enumerate(L) if keep[i]}
    resid = {v.name: {n: float(rn[j, i]) for i, n in enumerate(L) if mask[j, i]} for j, v in enumerate(views)}
    mean_err = float(all_r.mean())
    if mean_err > fail_px:
        worst_v = max(view_err, key=view_err.get)
        worst_l = max(resid[worst_v], key=resid[worst_v].get)
        raise MocapError(f"calibration did not converge: mean reprojection error {mean_err:.1f} px (worst view "
                         f"{worst_v}, {view_err[worst_v]:.1f} px, worst landmark there {worst_l}); check the "
                         f"landmark clicks (left/right swapped?) and focal lengths", where=worst_v)
    for w_ in warn:
        if "did not meet" in w_ or "one view only" in w_:
            warnings.warn(w_, MocapWarning, stacklevel=2)
    timings["total"] = time.perf_counter() - t_start
    given = {"setup": setup, "cameras_fixed": bool(fixed.all()), "cameras_initial": bool(init.all() and not fixed.all()),
             "focal_given": {v.name: bool(g) for v, g in zip(views, focal_given)},
             "subject_height_m": subject_height_m, "bundle_adjustment": bool((bundle or auto_bundle) and setup != 1)}
    if loop_info:
        Rl, tl, Kl = loop_info.pop("cameras")
        loop_info["raw"] = (Rl, tl, Kl, loop_info.pop("points"))
    return CalibrationResult(cameras=cams, points={n: P[i].copy() for i, n in enumerate(L) if keep[i]},
                             view_errors=view_err,
                             view_max=view_max, landmark_errors=lm_err, residuals=resid, mean_error=mean_err,
                             std_error=float(all_r.std()), history=history, best_iter=best_it, converged=converged,
                             stop_reason=stop, setup=setup, given=given, focal_estimated=focal_info, loop=loop_info,
                             warnings=warn, timings=timings, scale=scale)


SHAPE_PRIOR_LANDMARKS = ("head_top", "nose_tip", "chin", "ear_l", "ear_r", "c7", "jugular_notch", "nipple_l",
                         "nipple_r", "navel", "sacrum", "hip_l", "hip_r", "crotch")
"""Landmarks of the head and trunk: their layout on the generic model is a usable prior for the
subject's (a stance moves the limbs, not these)."""


SINGLE_VIEW_IN_BUNDLE = True
"""With the shape prior on, head/trunk landmarks (:data:`SHAPE_PRIOR_LANDMARKS`) marked in one view only
join the bundle adjustment at their prior position (one ray and the prior pin such a point; its pixel
helps pin its camera). They are not returned as reconstructed points."""


SHAPE_PRIOR_MIN_LANDMARKS = 12
"""A view with fewer landmarks than this turns the shape prior of the bundle adjustment on."""


def _shape_prior(P, G, names, extra=None):
    """(N, 3) the generic model's head/trunk landmarks aligned onto the points ``P`` by a similarity
    (NaN rows for the other landmarks), and the (M, 3) generic points ``extra`` moved by the same
    similarity; (None, None) when fewer than 4 of them are reconstructed."""
    sel = np.array([n in SHAPE_PRIOR_LANDMARKS for n in names]) & np.all(np.isfinite(P), axis=1)
    if sel.sum() < 4:
        return None, None
    s, Rs, Ts = similarity_fit(G[sel], P[sel])
    out = np.full_like(P, np.nan)
    out[sel] = s * G[sel] @ Rs.T + Ts
    ex = np.zeros((0, 3)) if extra is None else s * np.asarray(extra, float).reshape(-1, 3) @ Rs.T + Ts
    return out, ex


def _centers(R, t):
    return -np.einsum("vji,vj->vi", R, t)


def _mean_err(P, pix, mask, K, R, t):
    V, N = mask.shape
    r = reprojection_residuals(np.broadcast_to(P, (V, N, 3)), pix, mask, K, R, t)
    return float(np.linalg.norm(r, axis=2)[mask].mean())


def _triangulate(R, t, K, pix, mask, weights, ref=None):
    """Batched triangulation from arrays (see :func:`.triangulate.triangulate`)."""
    V, N = mask.shape
    C = _centers(R, t)
    h = np.concatenate([pix, np.ones((V, N, 1))], 2)
    dc = np.einsum("vij,vnj->vni", inv3(K), h)
    d = np.einsum("vni,vij->vnj", dc, R)
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    w = None
    if weights == "pixel":
        if ref is None:   # the subject's centre from an unweighted first pass
            P0, st = triangulate_rays(C, d, mask, None)
            ok = st == 0
            ref = P0[ok].mean(0) if ok.any() else np.zeros(3)
        w = (K[:, 0, 0] / np.linalg.norm(C - ref, axis=1)) ** 2
        w = w / w.mean()
    elif weights is not None:
        w = np.asarray(weights, float)
    P, _ = triangulate_rays(C, d, mask, w)
    return P
