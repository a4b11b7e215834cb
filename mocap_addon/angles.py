"""Anatomical arm angles (ARCHITECTURE.md section 5): pose <-> elbow flexion, shoulder swing/twist,
forearm twist.

All angles are measured from the *neutral* pose — arm hanging straight down beside the trunk, palm
facing the thigh (thumb forward) — not from the rig's rest pose (the sample rig's A-pose has the
arms abducted ~50 deg and the elbows bent ~45 deg).  Everything is computed from posed geometry, so
the definitions hold for any rig whose roles are mapped:

* **thorax frame** — the rest world axes carried by the last spine bone (``roles["spine"][-1]``, the
  bone the clavicles hang from): ``up`` (+Z), ``forward`` (-Y), ``lateral`` (+X for the left arm,
  -X for the right arm).
* **upper-arm direction** ``u`` — shoulder joint (head of the first upper-arm bone) to elbow joint
  (head of the first forearm bone).  **forearm direction** ``f`` — elbow to wrist (head of the hand
  bone, i.e. tail of the last forearm bone).
* **elbow hinge** ``h`` — the first forearm bone's rest x axis (rotation-plane normal) carried by the
  humerus (last upper-arm bone), oriented so that the rest pose's flexion is positive.
* ``elbow_flexion`` = 180 deg minus the angle between upper arm and forearm, measured in the elbow's
  flexion plane (normal ``h``; 0 = straight, positive = flexed, negative = hyper-extended).  Where a
  rig's hinge is not exactly perpendicular to the shoulder-elbow line (the sample rig: 0.4 deg) the
  forearm leaves that plane slightly; the out-of-plane part is not counted.
* ``shoulder_elevation`` = angle between ``u`` and straight down (0 hanging, 90 horizontal);
  ``shoulder_plane`` = azimuth of ``u`` in the thorax's horizontal plane, 0 = abduction (lateral),
  90 = forward flexion, -90 = extension, >90 = horizontal adduction across the chest (ISB plane of
  elevation); ``shoulder_rotation`` = axial rotation of the humerus after the minimal swing from the
  neutral direction, internal rotation positive (measured with the humerus' anterior axis
  ``a = h x u``, the direction in which elbow flexion moves the forearm; forward in neutral).
  Singular only with the arm straight up (elevation 180).
* ``forearm_twist`` = axial rotation of the hand about ``f`` relative to the elbow-flexion plane:
  the angle from ``h x f`` to the hand's radial (thumb-side) axis, pronation positive.  The radial
  axis is the hand's middle principal axis (across the palm), pointing to the thumb tip.

:func:`arm_pose` inverts :func:`arm_angles`: it writes the upper-arm and forearm role bones with the
role rule of :data:`mocap_addon.rig.ROLE_TWIST_RULE` (rotation on a role's first bone, the axial
twist shared equally by its bones) and solves the five parameters so that the measured angles equal
the requested ones (to ~1e-9 deg).
"""
from __future__ import annotations

import numpy as np

from .errors import MocapError
from .skeleton import axis_angle, forward_kinematics, identity_pose

ANGLE_NAMES = ("shoulder_elevation", "shoulder_plane", "shoulder_rotation", "elbow_flexion", "forearm_twist")
"""Keys of an arm-angle dict (degrees)."""
SIDES = ("l", "r")


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _signed_angle(a, b, axis):
    """Angle (radians) rotating ``a`` to ``b`` right-handed about ``axis`` (all (3,), a,b ⟂ axis)."""
    return float(np.arctan2(np.dot(np.cross(a, b), axis), np.dot(a, b)))


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class ArmFrame:
    """Per-rig, per-side constants of the angle definitions (bones, hinge, hand radial axis).

    Parameters
    ----------
    rig : Rig
    side : "l" | "r"
    """

    def __init__(self, rig, side):
        if side not in SIDES:
            raise MocapError(f"arm side must be 'l' or 'r', not {side!r}")
        self.side = side
        self.s = 1.0 if side == "l" else -1.0
        self.upper = rig.role_bones(f"upper_arm_{side}")
        self.fore = rig.role_bones(f"forearm_{side}")
        hand = rig.role_bones(f"hand_{side}")
        self.hand = hand[0]
        spine = rig.role_bones("spine") if rig.roles.get("spine") else []
        # thorax: nearest spine-role ancestor of the upper arm (else the upper arm's root ancestor)
        anc, b = [], rig.bone_parents[self.upper[0]]
        while b >= 0:
            anc.append(int(b))
            b = rig.bone_parents[b]
        cands = [a for a in anc if a in spine]
        self.thorax = cands[0] if cands else (anc[-1] if anc else -1)
        rest = rig.bone_rest
        u = _unit(rig.bone_heads[self.fore[0]] - rig.bone_heads[self.upper[0]])
        f = _unit(rig.bone_heads[self.hand] - rig.bone_heads[self.fore[0]])
        h = rest[self.fore[0]][:, 0].copy()
        if np.dot(np.cross(u, f), h) < 0:  # orient: the rest elbow bend is a positive flexion
            h = -h
        # a straight rest elbow: make flexion bring the forearm forward (-Y)
        if np.linalg.norm(np.cross(u, f)) < 1e-3 and np.dot(np.cross(h, u), [0, -1.0, 0]) < 0:
            h = -h
        self.h_local = rest[self.upper[-1]].T @ h  # hinge in the humerus' rest frame
        # hand radial axis (thumb side) from the hand vertices' principal axes
        dom = rig.dominant_bone()
        P = rig.verts[dom == self.hand]
        thumb = rig.verts[rig.landmarks[f"thumb_tip_{side}"]] if f"thumb_tip_{side}" in rig.landmarks else None
        if len(P) >= 10:
            C = P - P.mean(0)
            _, _, Vt = np.linalg.svd(C, full_matrices=False)
            radial = Vt[1]
            ref = (thumb - P.mean(0)) if thumb is not None else np.cross(f, h)
            if np.dot(radial, ref) < 0:
                radial = -radial
        else:
            radial = np.cross(h, f)
        self.radial_local = rest[self.hand].T @ radial  # in the hand's rest frame


def arm_frame(rig, side) -> ArmFrame:
    """The (cached) :class:`ArmFrame` of ``rig`` for ``side``."""
    cache = rig.__dict__.setdefault("_arm_frames", {})
    key = (side, id(rig.bone_heads), id(rig.verts))
    if key not in cache:
        cache[key] = ArmFrame(rig, side)
    return cache[key]


def _vectors(rig, fr: ArmFrame, G):
    """Posed thorax axes and arm vectors from world bone matrices ``G (B, 4, 4)``."""
    rest = rig.bone_rest
    if fr.thorax >= 0:
        Rt = G[fr.thorax, :3, :3] @ rest[fr.thorax].T
    else:
        Rt = np.eye(3)
    up, fwd, lat = Rt[:, 2], -Rt[:, 1], fr.s * Rt[:, 0]
    S, E, W = G[fr.upper[0], :3, 3], G[fr.fore[0], :3, 3], G[fr.hand, :3, 3]
    u, f = _unit(E - S), _unit(W - E)
    h = G[fr.upper[-1], :3, :3] @ fr.h_local
    radial = G[fr.hand, :3, :3] @ fr.radial_local
    return up, fwd, lat, u, f, h, radial


def _measure(rig, fr, G):
    """(5,) radians in ANGLE_NAMES order, plus the anterior axis ``a`` and ``u``."""
    up, fwd, lat, u, f, h, radial = _vectors(rig, fr, G)
    down = -up
    elev = float(np.arccos(np.clip(np.dot(u, down), -1.0, 1.0)))
    plane = float(np.arctan2(np.dot(u, fwd), np.dot(u, lat)))
    a = _unit(np.cross(h, u))
    a0 = _swing(down, u) @ fwd
    a0 = _unit(a0 - np.dot(a0, u) * u)
    rot = fr.s * _signed_angle(a0, a, u)
    hp = _unit(h - np.dot(h, u) * u)
    flex = float(np.arctan2(np.dot(np.cross(u, f), hp), np.dot(u, f)))
    ref = _unit(np.cross(h, f))
    rp = radial - np.dot(radial, f) * f
    twist = fr.s * _signed_angle(ref, _unit(rp), f)
    return np.array([elev, plane, rot, flex, twist]), a, u


def _swing(a, b):
    """Minimal rotation (3, 3) taking unit ``a`` to unit ``b``."""
    c = np.cross(a, b)
    s = np.linalg.norm(c)
    d = float(np.clip(np.dot(a, b), -1, 1))
    if s < 1e-12:
        if d > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        return axis_angle(perp, np.pi)
    return axis_angle(c / s, np.arctan2(s, d))


def arm_angles(rig, pose, side) -> dict:
    """Anatomical angles of one arm (module docstring definitions).

    Parameters
    ----------
    rig : Rig
    pose : (B, 3, 3) local rotations (bone rest frames).
    side : "l" | "r"

    Returns
    -------
    dict ANGLE_NAMES -> float degrees.
    """
    fr = arm_frame(rig, side)
    vals, _, _ = _measure(rig, fr, forward_kinematics(rig, np.asarray(pose, float)))
    return dict(zip(ANGLE_NAMES, np.degrees(vals).tolist()))


def all_arm_angles(rig, pose) -> dict:
    """``{"l": arm_angles(..., "l"), "r": ...}`` for the sides whose roles are mapped."""
    return {s: arm_angles(rig, pose, s) for s in SIDES if rig.roles.get(f"upper_arm_{s}")}


def apply_arm_params(rig, fr: ArmFrame, pose, p):
    """Write the five role parameters into a copy of ``pose``.

    ``p = (swing_x, swing_z, twist_upper, elbow_local, twist_forearm)`` radians: the upper-arm role
    rotation is ``Rotvec(swing_x, 0, swing_z) @ Ry(twist_upper)`` in the first upper-arm bone's rest
    frame, the forearm role rotation ``Rx(elbow_local) @ Ry(twist_forearm)`` in the first forearm
    bone's rest frame (change of flexion relative to the rest pose), twists shared equally
    (ROLE_TWIST_RULE).  Returns (B, 3, 3).
    """
    out = np.array(pose, dtype=np.float64, copy=True)
    nu, nf = len(fr.upper), len(fr.fore)
    sw = np.array([p[0], 0.0, p[1]])
    ang = np.linalg.norm(sw)
    Sw = axis_angle(sw, ang) if ang > 1e-15 else np.eye(3)
    tu = axis_angle([0, 1.0, 0], p[2] / nu)
    out[fr.upper[0]] = Sw @ tu
    for b in fr.upper[1:]:
        out[b] = tu
    tf = axis_angle([0, 1.0, 0], p[4] / nf)
    out[fr.fore[0]] = axis_angle([1.0, 0, 0], p[3]) @ tf
    for b in fr.fore[1:]:
        out[b] = tf
    return out


def _targets(rig, fr, G, ang):
    up, fwd, lat, *_ = _vectors(rig, fr, G)
    el, pl, rot = ang[0], ang[1], ang[2]
    u = -np.cos(el) * up + np.sin(el) * (np.cos(pl) * lat + np.sin(pl) * fwd)
    a0 = _swing(-up, u) @ fwd
    a = axis_angle(u, fr.s * rot) @ a0
    return u, _unit(a - np.dot(a, u) * u)


def arm_pose(rig, side, angles, pose=None, tol=1e-12) -> np.ndarray:
    """Pose one arm to anatomical angles (inverse of :func:`arm_angles`).

    Parameters
    ----------
    rig : Rig
    side : "l" | "r"
    angles : dict with any of ANGLE_NAMES (degrees); missing keys are 0 (neutral).
    pose : (B, 3, 3) base pose (other bones kept; default the rest pose).

    Returns
    -------
    (B, 3, 3) float64 pose whose measured angles equal ``angles``.
    """
    from scipy.optimize import least_squares

    unknown = set(angles) - set(ANGLE_NAMES)
    if unknown:
        raise MocapError(f"unknown arm angle(s) {sorted(unknown)}; expected {list(ANGLE_NAMES)}")
    fr = arm_frame(rig, side)
    base = identity_pose(rig) if pose is None else np.asarray(pose, float)
    tgt = np.radians([float(angles.get(k, 0.0)) for k in ANGLE_NAMES])
    p0 = np.zeros(5)
    G0 = forward_kinematics(rig, apply_arm_params(rig, fr, base, p0))
    u_t, a_t = _targets(rig, fr, G0, tgt)

    def resid(p):
        G = forward_kinematics(rig, apply_arm_params(rig, fr, base, p))
        m, a, u = _measure(rig, fr, G)
        return np.concatenate([u - u_t, a - a_t, [_wrap(m[3] - tgt[3]), _wrap(m[4] - tgt[4])]])

    # analytic start: the humerus rotation that takes (u0, a0) to the targets, in its rest frame
    m0, a0, u0 = _measure(rig, fr, G0)
    F0 = np.stack([u0, a0, np.cross(u0, a0)], axis=1)
    F1 = np.stack([u_t, a_t, np.cross(u_t, a_t)], axis=1)
    Pw = G0[fr.upper[0], :3, :3]
    L = Pw.T @ (F1 @ F0.T) @ Pw
    from scipy.spatial.transform import Rotation

    # split L = Swing @ Ry(twist)
    q = Rotation.from_matrix(L).as_quat()  # x, y, z, w
    tw = 2 * np.arctan2(q[1], q[3])
    Sw = L @ axis_angle([0, 1.0, 0], -tw)
    rv = Rotation.from_matrix(Sw).as_rotvec()
    p_start = np.array([rv[0], rv[2], tw, tgt[3] - m0[3], 0.0])
    best = None
    for tws in (1.0, -1.0):  # the forearm-twist sign of the parameter is rig dependent: try both
        p_try = p_start.copy()
        p_try[4] = tws * _wrap(tgt[4] - m0[4])
        r = least_squares(resid, p_try, method="lm", xtol=tol, ftol=tol, gtol=tol, max_nfev=400)
        if best is None or r.cost < best.cost:
            best = r
        if r.cost < 1e-18:
            break
    x = best.x
    # A twist parameter off by 2 pi leaves the hand (what the angles measure) almost where it was but
    # turns each of the role's bones by 2 pi / n — a candy-wrapped arm. Bring the twists back into
    # (-pi, pi] and polish from there, so equal angles always give the anatomical pose.
    wrapped = x.copy()
    wrapped[[2, 4]] = _wrap(x[[2, 4]])
    if not np.allclose(wrapped, x):
        r = least_squares(resid, wrapped, method="lm", xtol=tol, ftol=tol, gtol=tol, max_nfev=400)
        if r.cost <= max(best.cost, 1e-18) * 10 or r.cost < 1e-12:
            best, x = r, r.x
    if best.cost > 1e-8:
        raise MocapError(f"arm_pose({side!r}): could not reach {angles} (residual {np.sqrt(2 * best.cost):.2g})")
    return apply_arm_params(rig, fr, base, x)


def pose_from_angles(rig, angles_by_side: dict, pose=None) -> np.ndarray:
    """Both arms: ``{"l": {...}, "r": {...}}`` -> (B, 3, 3) pose (see :func:`arm_pose`)."""
    out = identity_pose(rig) if pose is None else np.asarray(pose, float).copy()
    for side, ang in angles_by_side.items():
        out = arm_pose(rig, side, ang, out)
    return out


def neutral_pose(rig, pose=None) -> np.ndarray:
    """(B, 3, 3) pose with both arms hanging straight, palms facing the thighs (all angles 0)."""
    return pose_from_angles(rig, {s: {} for s in SIDES if rig.roles.get(f"upper_arm_{s}")}, pose)
