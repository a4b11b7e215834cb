"""Stance fit (beyond the thesis) and the intermediate subject model (thesis 4.4, 6.3.3).

The thesis warps the generic model's rest mesh straight onto the reconstructed landmarks with an
RBF. When the subject stands differently from the generic rest pose (arms 40 deg away, a leg
stepping), that RBF has to *bend* the limbs — it changes pose, not shape — which stretches and
curves the bones and shears the skin. The stance fit first poses the generic rig (a small
least-squares IK: a global similarity plus shoulders, elbows, forearm twist, wrists, hips, knees
and ankles) so that its landmarks match the reconstructed ones as well as joint rotations allow;
the RBF then only has to change shape.

Output convention (documented choice): the subject rig's REST pose is the subject's fitted
stance. Its bones are the posed generic bones, warped; its rest frames follow the posed frames
(hinge axes rotate with the limbs). Tracking and refinement then start from a rest pose that
already matches the photos; ``info['pose']`` keeps the fitted generic pose (local rotations in the
generic rig's rest frames) to map motion back onto the generic rig.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares

from .calibrate import landmark_height, similarity_fit
from .errors import MocapError
from .posit import so3_exp
from .rbf import RBFWarp
from .skeleton import forward_kinematics, identity_pose, rest_matrices, skin

__all__ = ["fit_stance", "build_intermediate", "skeleton_metrics", "STANCE_JOINTS"]

# role-addressed joints: (role, index in the role's bone list, DOF kind)
STANCE_JOINTS = (("upper_arm", 0, "ball"), ("forearm", 0, "hinge"), ("forearm", -1, "twist"),
                 ("hand", 0, "ball"), ("thigh", 0, "ball"), ("shin", 0, "hinge"), ("foot", 0, "ball"))
TORSO_LANDMARKS = ("head_top", "nose_tip", "chin", "ear_l", "ear_r", "jugular_notch", "c7", "shoulder_l",
                   "shoulder_r", "nipple_l", "nipple_r", "navel", "sacrum", "hip_l", "hip_r", "crotch")


def _stance_bones(rig):
    """[(bone index, kind)] of the fitted joints that the rig maps (missing roles are skipped)."""
    out = []
    for side in ("l", "r"):
        for role, k, kind in STANCE_JOINTS:
            bones = rig.roles.get(f"{role}_{side}") or []
            if not bones:
                continue
            if kind == "twist" and len(bones) < 2:
                continue
            b = rig.bone_index(bones[k])
            if all(b != o[0] for o in out):
                out.append((b, kind))
    return out


def _param_layout(joints):
    """(J, 3) index map from the parameter vector into per-joint rotation vectors (-1 = zero)."""
    idx = np.full((len(joints), 3), -1)
    o = 0
    for k, (_, kind) in enumerate(joints):
        if kind == "ball":
            idx[k] = [o, o + 1, o + 2]
            o += 3
        elif kind == "hinge":          # about the bone's local x (rotation-plane normal)
            idx[k, 0] = o
            o += 1
        else:                          # twist about the bone's own axis (local y)
            idx[k, 1] = o
            o += 1
    return idx


def _pose_from_params(rig, joints, x, layout=None):
    idx = _param_layout(joints) if layout is None else layout
    xx = np.concatenate([x, [0.0]])
    pose = identity_pose(rig)
    pose[[b for b, _ in joints]] = so3_exp(xx[idx])        # one batched Rodrigues
    return pose


def _fk(parents, rest, local, pose):
    """Forward kinematics with precomputed ``local = Rest_parent^-1 @ Rest_b`` (B, 4, 4)."""
    G = np.empty_like(rest)
    L = np.zeros_like(rest)
    L[:, :3, :3] = pose
    L[:, 3, 3] = 1.0
    for b in range(len(parents)):
        p = parents[b]
        G[b] = (rest[b] if p < 0 else G[p] @ local[b]) @ L[b]
    return G


def _n_params(joints):
    return sum(3 if k == "ball" else 1 for _, k in joints)


def fit_stance(rig, points: dict, reg=0.02, max_nfev=60):
    """Pose the generic rig so that its landmarks match ``points`` as well as its joints allow.

    Parameters
    ----------
    rig : Rig (generic, rest pose).
    points : dict landmark -> (3,) target position (metres, world).
    reg : float, metres of landmark error per radian of joint rotation (keeps unobserved joints
        near rest).

    Returns
    -------
    dict with ``pose`` (B, 3, 3), ``scale``, ``R`` (3, 3), ``T`` (3,) (world = scale R X + T of the
    posed generic rig), ``landmarks_posed`` dict, ``residual_m`` dict landmark -> metres,
    ``rms_before_m``, ``rms_after_m``, ``time_s``.
    """
    t0 = time.perf_counter()
    names = [n for n in points if n in rig.landmarks and np.all(np.isfinite(points[n]))]
    if len(names) < 6:
        raise MocapError(f"the stance fit needs at least 6 reconstructed landmarks on the model (got {len(names)})")
    Y = np.array([points[n] for n in names], float)
    vid = np.array([rig.landmarks[n] for n in names])
    W = rig.weights[vid].astype(float)                       # (L, B)
    Xr = rig.verts[vid]
    Xh = np.concatenate([Xr, np.ones((len(Xr), 1))], 1)
    torso = [i for i, n in enumerate(names) if n in TORSO_LANDMARKS]
    sel = torso if len(torso) >= 4 else list(range(len(names)))
    s0, R0, T0 = similarity_fit(Xr[sel], Y[sel])
    joints = _stance_bones(rig)
    nj = _n_params(joints)
    rest = rest_matrices(rig)
    inv_rest = np.zeros_like(rest)          # rigid inverse, no LAPACK
    inv_rest[:, :3, :3] = np.transpose(rest[:, :3, :3], (0, 2, 1))
    inv_rest[:, :3, 3] = -np.einsum("bji,bj->bi", rest[:, :3, :3], rest[:, :3, 3])
    inv_rest[:, 3, 3] = 1.0
    parents = [int(p) for p in rig.bone_parents]
    local = np.stack([rest[b] if p < 0 else inv_rest[p] @ rest[b] for b, p in enumerate(parents)])
    layout = _param_layout(joints)

    def landmarks_of(x):
        pose = _pose_from_params(rig, joints, x[7:], layout)
        G = _fk(parents, rest, local, pose)
        S = G @ inv_rest
        A = np.einsum("lb,bij->lij", W, S[:, :3, :])
        X = np.einsum("lij,lj->li", A, Xh)
        s = s0 * np.exp(x[6])
        R = so3_exp(x[:3]) @ R0
        return s * X @ R.T + T0 + x[3:6] * 1.0, pose, s, R

    def resid(x):
        X, _, _, _ = landmarks_of(x)
        return np.concatenate([(X - Y).ravel(), reg * x[7:]])

    x0 = np.zeros(7 + nj)
    r0 = resid(x0)[:3 * len(names)]
    sol = least_squares(resid, x0, method="trf", x_scale=1.0, max_nfev=max_nfev * (len(x0) + 1), xtol=1e-8,
                        ftol=1e-8)
    X, pose, s, R = landmarks_of(sol.x)
    T = T0 + sol.x[3:6]
    res = np.linalg.norm(X - Y, axis=1)
    return {"pose": pose, "scale": float(s), "R": R, "T": T, "landmarks_posed": dict(zip(names, X)),
            "residual_m": dict(zip(names, res.tolist())),
            "rms_before_m": float(np.sqrt(np.mean(np.sum(r0.reshape(-1, 3) ** 2, 1)))),
            "rms_after_m": float(np.sqrt(np.mean(res ** 2))), "joints": [rig.bone_names[b] for b, _ in joints],
            "time_s": time.perf_counter() - t0}


def skeleton_metrics(warp, heads, tails, bones, samples=9):
    """Straightness of warped bones: max distance of warped bone points from the warped chord.

    Parameters
    ----------
    warp : RBFWarp; heads, tails : (B, 3) bone ends BEFORE the warp; bones : indices to measure.

    Returns
    -------
    dict bone index -> (length ratio warped/unwarped, max deviation / warped length).
    """
    u = np.linspace(0, 1, samples)
    pts = heads[bones, None] + u[None, :, None] * (tails[bones] - heads[bones])[:, None]
    wp = warp(pts.reshape(-1, 3)).reshape(pts.shape)
    a, b = wp[:, 0], wp[:, -1]
    chord = b - a
    L = np.linalg.norm(chord, axis=1)
    rel = wp - a[:, None]
    proj = np.einsum("bsk,bk->bs", rel, chord) / np.maximum(L, 1e-12)[:, None] ** 2
    dev = np.linalg.norm(rel - proj[..., None] * chord[:, None], axis=2).max(1)
    L0 = np.linalg.norm(tails[bones] - heads[bones], axis=1)
    return {int(i): (float(L[k] / L0[k]), float(dev[k] / max(L[k], 1e-12))) for k, i in enumerate(bones)}


def build_intermediate(rig, points3d: dict, subject_height_m=None, stance=True, name=None, smoothing=0.0):
    """The intermediate subject model: stance fit (optional) + RBF warp of skin and skeleton.

    Parameters
    ----------
    rig : Rig, the generic model (rest pose; never modified).
    points3d : dict landmark -> (3,) reconstructed landmark positions (metres, world — e.g.
        :attr:`CalibrationResult.points`).
    subject_height_m : float, optional — rescales ``points3d`` about their centroid so that their
        head-to-feet landmark height is ``subject_height_m`` times the generic model's landmark
        height / mesh height (use when the points are not metric already).
    stance : bool, fit the stance first (False = the thesis: RBF from the rest pose).
    name : str, the new rig's name (default ``<generic>_intermediate``).

    Returns
    -------
    subject : Rig — rest pose = the subject's stance (see module docstring).
    info : dict — ``stance`` (fit_stance output or None), ``landmark_residual_m`` after the warp
        (exactly 0 with smoothing 0), ``bones`` (name -> length ratio, straightness),
        ``time_s`` per stage.
    """
    t0 = time.perf_counter()
    pts = {n: np.asarray(p, float) for n, p in points3d.items() if n in rig.landmarks and np.all(np.isfinite(p))}
    unknown = sorted(set(points3d) - set(rig.landmarks))
    if unknown:
        raise MocapError(f"landmark {unknown[0]} is not defined on the model {rig.name!r}", where=unknown[0])
    if len(pts) < 4:
        raise MocapError(f"the intermediate model needs at least 4 reconstructed landmarks (got {len(pts)})")
    if subject_height_m is not None:
        gh = landmark_height({n: rig.verts[i] for n, i in rig.landmarks.items()})
        h = landmark_height(pts)
        if gh and h:
            s = float(subject_height_m) / rig.height() * gh / h
            c = np.mean(list(pts.values()), 0)
            pts = {n: c + (p - c) * s for n, p in pts.items()}
    names = list(pts)
    P = np.array([pts[n] for n in names])
    timings = {}
    info = {"stance": None}
    if stance:
        st = fit_stance(rig, pts)
        timings["stance"] = st["time_s"]
        pose = st["pose"]
        G = forward_kinematics(rig, pose)
        length = np.linalg.norm(rig.bone_tails - rig.bone_heads, axis=1)
        s, R, T = st["scale"], st["R"], st["T"]
        verts = s * skin(rig, pose) @ R.T + T
        heads = s * G[:, :3, 3] @ R.T + T
        tails = heads + s * (G[:, :3, 1] * length[:, None]) @ R.T
        frames = np.einsum("ij,bjk->bik", R, G[:, :3, :3])
        info["stance"] = {k: v for k, v in st.items() if k != "pose"}
        info["pose"] = pose
    else:
        verts, heads, tails, frames = rig.verts, rig.bone_heads, rig.bone_tails, rig.bone_rest
    t1 = time.perf_counter()
    Gc = verts[[rig.landmarks[n] for n in names]]
    warp = RBFWarp(Gc, P, smoothing=smoothing, names=names)
    out = warp(np.concatenate([verts, heads, tails]))
    V, B = len(verts), len(heads)
    v2, h2, t2 = out[:V], out[V:V + B], out[V + B:]
    timings["rbf"] = time.perf_counter() - t1
    base = replace(rig, bone_rest=np.asarray(frames, float))
    subject = base.copy(name=name or f"{rig.name}_intermediate", verts=v2, bone_heads=h2, bone_tails=t2)
    limb = [rig.bone_index(b) for role in ("upper_arm", "forearm", "thigh", "shin") for side in ("l", "r")
            for b in rig.roles.get(f"{role}_{side}", [])]
    bm = skeleton_metrics(warp, heads, tails, limb)
    info["bones"] = {rig.bone_names[i]: {"length_ratio": v[0], "straightness": v[1]} for i, v in bm.items()}
    info["landmark_residual_m"] = dict(zip(names, np.linalg.norm(v2[[rig.landmarks[n] for n in names]] - P,
                                                                 axis=1).tolist()))
    timings["total"] = time.perf_counter() - t0
    info["time_s"] = timings
    return subject, info
