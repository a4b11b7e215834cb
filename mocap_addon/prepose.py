"""Pre-positioning (thesis 3.4, automated): the starting pose of tracking from first-frame landmarks.

The thesis poses the puppet on the first frames by hand.  Here the arm parameters
(:mod:`mocap_addon.joints`) are fitted so that the model's landmark vertices (shoulders, elbows,
wrists, thumb and finger tips), skinned with the rig's weights, project onto the pixels marked (or
predicted) in the first frame of each tracking view.  Fitting reprojection errors directly works with
any number of views (one view included) and needs no triangulation; with two or more views the
landmarks are also triangulated and the 3D residuals reported.  The torso is static (as in the
tracker): torso landmarks are only used to report how well the model's torso sits on the frame.

A small Tikhonov term pulls each parameter towards the start pose (``reg`` pixels per radian), so
DOFs the landmarks do not fix (forearm twist without hand landmarks) stay where they were.
Several starts (the given pose and elbow/twist variants) guard against the elbow folding the wrong way.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .errors import MocapError
from .joints import ArmDofs, JointConfig
from .skeleton import skinning_matrices

ARM_LANDMARKS = ("shoulder", "elbow", "wrist", "thumb_tip", "finger_tip")
TORSO_LANDMARKS = ("jugular_notch", "c7", "nipple_l", "nipple_r", "navel", "sacrum", "hip_l", "hip_r")


@dataclass
class PreposeResult:
    """Outcome of :func:`prepose`.

    Attributes
    ----------
    pose : (B, 3, 3) starting pose.  params : dict side -> (5,) radians.
    rms_px : float, RMS reprojection error of the arm landmarks used.
    per_landmark_px : dict name -> mean reprojection error over the views that marked it.
    torso_px : float or None, mean reprojection error of the torso landmarks (static torso check).
    points3d : dict name -> (3,) triangulated landmark (>= 2 views), for the report.
    used : list of landmark names that entered the fit.
    """

    pose: np.ndarray
    params: dict
    rms_px: float
    per_landmark_px: dict
    torso_px: float | None
    points3d: dict
    used: list


def landmark_positions(rig, pose, names, verts=None) -> np.ndarray:
    """(N, 3) skinned (linear-blend) positions of the landmark vertices ``names`` at ``pose``."""
    S = skinning_matrices(rig, pose)
    vi = [rig.landmarks[n] for n in names]
    v = (rig.verts if verts is None else verts)[vi]
    A = np.einsum("nb,bij->nij", rig.weights[vi].astype(np.float64), S[:, :3, :])
    return np.einsum("nij,nj->ni", A[:, :, :3], v) + A[:, :, 3]


def _project(cam, X):
    xc = X @ cam.R.T + cam.t
    return (xc[:, :2] / xc[:, 2:3]) @ cam.K[:2, :2].T + cam.K[:2, 2]


def prepose(rig, cameras, landmarks, pose0, sides=("l", "r"), config: JointConfig | None = None,
            reg=2.0) -> PreposeResult:
    """Fit the arms to first-frame landmarks.

    Parameters
    ----------
    rig : Rig (the subject; needs ``rig.landmarks`` vertex ids for the names used).
    cameras : list of Camera (tracking views, ideal pinhole pixels of the video frames).
    landmarks : dict view name -> {landmark name: (x, y)} on the first frame (OpenCV pixels).
    pose0 : (B, 3, 3) start of the fit (the rig's current pose).
    sides : arms to fit.
    config : JointConfig (limits).
    reg : float, pixels of residual per radian of departure from ``pose0``.

    Returns
    -------
    PreposeResult

    Raises
    ------
    MocapError when an arm has fewer than 2 usable landmarks (shoulder/elbow/wrist...) in all views.
    """
    arms = {s: ArmDofs(rig, s, config) for s in sides}
    by_name = {c.name: c for c in cameras}
    obs = []  # (camera, landmark name, (2,) pixel)
    for view, lms in (landmarks or {}).items():
        if view not in by_name:
            continue
        for name, xy in lms.items():
            if name in rig.landmarks:
                obs.append((by_name[view], name, np.asarray(xy, float)))
    arm_names = {s: [f"{b}_{s}" for b in ARM_LANDMARKS] for s in sides}
    used = sorted({n for _, n, _ in obs if any(n in arm_names[s] for s in sides)})
    for s in sides:
        have = [n for n in arm_names[s] if n in used]
        if len([n for n in have if n != f"shoulder_{s}"]) < 2:
            raise MocapError(f"pre-positioning the {'left' if s == 'l' else 'right'} arm needs at least the "
                             f"elbow_{s} and wrist_{s} landmarks on the first frame of a tracking view "
                             f"(found: {', '.join(have) or 'none'}); mark them, or set \"initial_pose\": "
                             f"\"scene\" to start from the rig's pose")
    arm_obs = [(c, n, xy) for c, n, xy in obs if n in used]
    names = [n for _, n, _ in arm_obs]
    xy = np.array([o[2] for o in arm_obs])
    p0 = {s: arms[s].clip(arms[s].params_from_pose(pose0)) for s in sides}
    x0 = np.concatenate([p0[s] for s in sides])
    lo = np.concatenate([arms[s].lower for s in sides])
    hi = np.concatenate([arms[s].upper_bounds for s in sides])
    uniq = sorted(set(names))
    col = {n: i for i, n in enumerate(uniq)}

    def pose_of(x):
        p = np.array(pose0, dtype=np.float64, copy=True)
        for k, s in enumerate(sides):
            p = arms[s].apply(p, x[5 * k:5 * k + 5])[0]
        return p

    def residuals(x):
        P = landmark_positions(rig, pose_of(x), uniq)
        r = np.empty((len(arm_obs), 2))
        for i, (c, n, _) in enumerate(arm_obs):
            r[i] = _project(c, P[col[n]][None])[0]
        return np.concatenate([(r - xy).ravel(), reg * (x - x0)])

    starts = [x0]
    for k, s in enumerate(sides):  # elbow and twist variants against a wrongly folded elbow
        for de, dt in ((np.radians(60), 0.0), (0.0, np.radians(90)), (0.0, -np.radians(90))):
            x = starts[0].copy()
            x[5 * k + 3] += de
            x[5 * k + 2] += dt
            starts.append(np.clip(x, lo, hi))
    best = None
    for x in starts:
        sol = least_squares(residuals, np.clip(x, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), x_scale=0.3,
                            max_nfev=200)
        if best is None or sol.cost < best.cost:
            best = sol
    pose = pose_of(best.x)
    r = residuals(best.x)[:2 * len(arm_obs)].reshape(-1, 2)
    err = np.linalg.norm(r, axis=1)
    per = {n: float(np.mean(err[[i for i, m in enumerate(names) if m == n]])) for n in uniq}
    torso = [(c, n, p) for c, n, p in obs if n in TORSO_LANDMARKS]
    torso_px = None
    if torso:
        T = landmark_positions(rig, pose, [n for _, n, _ in torso])
        torso_px = float(np.mean([np.linalg.norm(_project(c, T[i][None])[0] - p)
                                  for i, (c, _, p) in enumerate(torso)]))
    pts = {}
    if len(cameras) >= 2:
        from .triangulate import triangulate
        allnames = sorted({n for _, n, _ in obs})
        V = len(cameras)
        px = np.zeros((V, len(allnames), 2))
        m = np.zeros((V, len(allnames)), bool)
        for c, n, p in obs:
            j = [cc.name for cc in cameras].index(c.name)
            px[j, allnames.index(n)] = p
            m[j, allnames.index(n)] = True
        X, st = triangulate(cameras, px, m, names=allnames)
        pts = {n: X[i] for i, n in enumerate(allnames) if st[i] == 0}
    return PreposeResult(pose=pose, params={s: best.x[5 * k:5 * k + 5].copy() for k, s in enumerate(sides)},
                         rms_px=float(np.sqrt(np.mean(err ** 2))), per_landmark_px=per, torso_px=torso_px,
                         points3d=pts, used=uniq)
