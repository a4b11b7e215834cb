"""Degrees of freedom of the tracked arms (thesis 7.2) on top of :mod:`mocap_addon.skeleton`.

One arm has five parameters (radians), in this order (:data:`DOF_NAMES`)::

    shoulder_x, shoulder_z   swing of the upper arm: rotation vector (shoulder_x, 0, shoulder_z) in
                             the first upper-arm bone's rest frame (x = rotation-plane normal,
                             y = along the bone), i.e. a swing about an axis perpendicular to the arm
    shoulder_twist           axial rotation about the upper arm (applied before the swing)
    elbow                    elbow flexion, anatomical: 180 deg minus the angle between upper arm and
                             forearm (0 = straight), a hinge about the first forearm bone's rest x axis
    forearm_twist            axial rotation of the forearm about its own axis, relative to the rest

All axes come from the rig's rest frames (``Rig.bone_rest``: hinge axis = rotation-plane normal),
never from an assumed bone roll.  A role's rotation goes to its first bone, the twist is shared
equally by all bones of the role (:data:`mocap_addon.rig.ROLE_TWIST_RULE`).  The shoulder and
forearm-twist parameters are 0 at the rest pose; the elbow parameter is the rest pose's flexion there.

Limits are a box per DOF in degrees (:class:`JointConfig`, parsable from a take file's ``"dofs"``
object); a DOF can be fixed (``"fixed": ["forearm_twist"]``), which removes it from the search.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import MocapError

DOF_NAMES = ("shoulder_x", "shoulder_z", "shoulder_twist", "elbow", "forearm_twist")

TWIST_DOFS = (DOF_NAMES.index("shoulder_twist"), DOF_NAMES.index("forearm_twist"))
"""Indices of the two axial rotations, which the images show least (the tracker's priors treat them apart)."""

DEFAULT_LIMITS_DEG = {
    "shoulder_x": (-150.0, 150.0),
    "shoulder_z": (-150.0, 150.0),
    "shoulder_twist": (-100.0, 100.0),
    "elbow": (0.0, 150.0),
    "forearm_twist": (-110.0, 110.0),
}
"""Anatomical box limits (degrees).  Shoulder components are relative to the rig's rest pose, elbow
flexion is absolute (anatomical), forearm twist relative to the rest."""

DEFAULT_STEPS_DEG = {"shoulder_x": 12.0, "shoulder_z": 12.0, "shoulder_twist": 20.0, "elbow": 12.0,
                     "forearm_twist": 25.0}
"""Initial simplex steps lambda_i (eq. 7.2), degrees."""

_JOINT_AXIS = {("shoulder", "x"): "shoulder_x", ("shoulder", "z"): "shoulder_z",
               ("shoulder", "twist"): "shoulder_twist", ("elbow", "flexion"): "elbow",
               ("forearm", "twist"): "forearm_twist"}

STAGES = (("upper_arm", (0, 1, 2)), ("forearm", (3, 4)))
"""Hierarchical search order within an arm: parent part first (thesis 7.3), DOF indices."""


@dataclass
class JointConfig:
    """Per-DOF limits and initial steps (degrees) and fixed DOFs, shared by both arms.

    ``JointConfig.from_dict({"limits": {"elbow": [0, 140]}, "steps": {"elbow": 8}, "fixed": []})``
    """

    limits: dict = field(default_factory=lambda: dict(DEFAULT_LIMITS_DEG))
    steps: dict = field(default_factory=lambda: dict(DEFAULT_STEPS_DEG))
    fixed: tuple = ()

    @classmethod
    def from_dict(cls, d: dict | None) -> "JointConfig":
        d = dict(d or {})
        bad = sorted(set(d) - {"limits", "steps", "fixed"})
        if bad:
            raise MocapError(f"unknown dofs option(s) {bad}; known: limits, steps, fixed", where="dofs")
        cfg = cls()
        for key in ("limits", "steps"):
            for name, v in (d.get(key) or {}).items():
                if name not in DOF_NAMES:
                    raise MocapError(f"dofs.{key}: unknown DOF {name!r}; DOFs are {list(DOF_NAMES)}",
                                     where=f"dofs.{key}")
                if key == "limits":
                    lo, hi = (float(x) for x in v)
                    if not lo < hi:
                        raise MocapError(f"dofs.limits.{name}: lower {lo} must be below upper {hi}")
                    cfg.limits[name] = (lo, hi)
                else:
                    cfg.steps[name] = float(v)
        fixed = tuple(d.get("fixed", ()))
        for name in fixed:
            if name not in DOF_NAMES:
                raise MocapError(f"dofs.fixed: unknown DOF {name!r}; DOFs are {list(DOF_NAMES)}")
        cfg.fixed = fixed
        return cfg

    @classmethod
    def from_take(cls, limits: dict | None, fixed=None) -> "JointConfig":
        """From a take's ``"limits": {joint: {axis: [lo, hi]}}`` and ``"fixed": [joint, ...]``.

        Joints / axes: ``shoulder`` {``x``, ``z``, ``twist``}, ``elbow`` {``flexion``},
        ``forearm`` {``twist``}; a full DOF name (``"forearm_twist"``) is accepted in ``fixed`` too.
        """
        lim = {}
        for joint, axes in (limits or {}).items():
            for ax, lohi in axes.items():
                name = _JOINT_AXIS.get((joint, ax))
                if name is None:
                    known = ", ".join(f"{j}.{a}" for j, a in _JOINT_AXIS)
                    raise MocapError(f"limits.{joint}.{ax}: unknown joint axis (known: {known})",
                                     where=f"limits.{joint}.{ax}")
                lim[name] = list(lohi)
        fx = []
        for j in fixed or ():
            names = [n for (jj, _), n in _JOINT_AXIS.items() if jj == j] or ([j] if j in DOF_NAMES else [])
            if not names:
                raise MocapError(f"fixed: unknown joint {j!r} (joints: shoulder, elbow, forearm; "
                                 f"or a DOF: {', '.join(DOF_NAMES)})", where="fixed")
            fx += names
        return cls.from_dict({"limits": lim, "fixed": fx})

    def bounds(self):
        """(lower (5,), upper (5,)) radians."""
        lo = np.radians([self.limits[n][0] for n in DOF_NAMES])
        hi = np.radians([self.limits[n][1] for n in DOF_NAMES])
        return lo, hi

    def step(self):
        """(5,) radians."""
        return np.radians([self.steps[n] for n in DOF_NAMES])

    def free(self, idx):
        """The DOF indices of ``idx`` that are searched (not fixed)."""
        return tuple(i for i in idx if DOF_NAMES[i] not in self.fixed)


# ------------------------------------------------------------------ rotation helpers (vectorised)
def rotvec_to_matrix(v) -> np.ndarray:
    """(..., 3) rotation vectors -> (..., 3, 3) matrices (Rodrigues)."""
    v = np.asarray(v, dtype=np.float64)
    th = np.linalg.norm(v, axis=-1)[..., None, None]
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    small = th < 1e-12
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ths) / ths)
    b = np.where(small, 0.5, (1 - np.cos(ths)) / ths ** 2)
    return np.eye(3) + a * k + b * (k @ k)


def axis_rotation(axis: int, angle) -> np.ndarray:
    """(..., 3, 3) rotations of ``angle (...)`` radians about the local axis 0=x, 1=y, 2=z (closed form:
    cos and sin in the plane of the other two axes, a quarter of the Rodrigues formula's time)."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def matrix_to_quat(R) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (w, x, y, z), w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    w = np.sqrt(np.maximum(0.0, 1 + R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2])) / 2
    x = np.sqrt(np.maximum(0.0, 1 + R[..., 0, 0] - R[..., 1, 1] - R[..., 2, 2])) / 2
    y = np.sqrt(np.maximum(0.0, 1 - R[..., 0, 0] + R[..., 1, 1] - R[..., 2, 2])) / 2
    z = np.sqrt(np.maximum(0.0, 1 - R[..., 0, 0] - R[..., 1, 1] + R[..., 2, 2])) / 2
    x = np.copysign(x, R[..., 2, 1] - R[..., 1, 2])
    y = np.copysign(y, R[..., 0, 2] - R[..., 2, 0])
    z = np.copysign(z, R[..., 1, 0] - R[..., 0, 1])
    q = np.stack([w, x, y, z], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def swing_twist(R):
    """Split (..., 3, 3) rotations as ``R = Swing @ Ry(twist)`` (twist about local y).

    Returns
    -------
    swing_xz : (..., 2) the swing's rotation-vector components along local x and z (its y is 0).
    twist : (...,) radians.
    """
    q = matrix_to_quat(R)
    w, y = q[..., 0], q[..., 2]
    twist = 2 * np.arctan2(y, w)
    n = np.hypot(w, y)
    ok = n > 1e-9
    tw = np.where(ok, w / np.where(ok, n, 1), 1.0)
    ty = np.where(ok, y / np.where(ok, n, 1), 0.0)
    # swing = q * conj(twist), twist = (tw, 0, ty, 0)
    sw = q[..., 0] * tw + q[..., 2] * ty
    sx = q[..., 1] * tw + q[..., 3] * ty
    sz = q[..., 3] * tw - q[..., 1] * ty
    ang = 2 * np.arctan2(np.hypot(sx, sz), sw)
    s = np.hypot(sx, sz)
    f = np.where(s > 1e-12, ang / np.where(s > 1e-12, s, 1), 2.0)
    twist = np.where(ok, twist, 0.0)
    return np.stack([sx * f, sz * f], axis=-1), (twist + np.pi) % (2 * np.pi) - np.pi


# ------------------------------------------------------------------ the arm
class ArmDofs:
    """Parameter vector <-> pose for one arm of a rig.

    Parameters
    ----------
    rig : Rig
    side : "l" | "r"  (the subject's left / right)
    config : JointConfig, optional

    Attributes
    ----------
    upper, fore : lists of bone indices of the ``upper_arm_<side>`` and ``forearm_<side>`` roles.
    elbow_rest : float, rest-pose elbow flexion (radians).
    elbow_sign : +1/-1, sign of the forearm's local-x rotation that increases flexion.
    lower, upper_bounds, step : (5,) radians.
    """

    def __init__(self, rig, side: str, config: JointConfig | None = None):
        if side not in ("l", "r"):
            raise MocapError(f"arm side must be 'l' or 'r', not {side!r}")
        self.rig, self.side = rig, side
        self.config = config or JointConfig()
        self.upper = rig.role_bones(f"upper_arm_{side}")
        self.fore = rig.role_bones(f"forearm_{side}")
        hand = rig.roles.get(f"hand_{side}") or []
        self.hand = [rig.bone_index(b) for b in hand]
        self.parts = (f"upper_arm_{side}", f"forearm_{side}")
        d1 = rig.bone_tails[self.upper[-1]] - rig.bone_heads[self.upper[0]]
        d2 = rig.bone_tails[self.fore[-1]] - rig.bone_heads[self.fore[0]]
        self.upper_length = float(np.linalg.norm(d1))
        self.fore_length = float(np.linalg.norm(d2))
        d1, d2 = d1 / np.linalg.norm(d1), d2 / np.linalg.norm(d2)
        self.elbow_rest = float(np.arccos(np.clip(d1 @ d2, -1, 1)))
        # the sign of a local-x rotation of the forearm that bends the elbow further
        x = rig.bone_rest[self.fore[0]][:, 0]
        bent = _rot(x, 0.05) @ d2
        self.elbow_sign = 1.0 if np.arccos(np.clip(d1 @ bent, -1, 1)) > self.elbow_rest else -1.0
        self.lower, self.upper_bounds = self.config.bounds()
        self.step = self.config.step()

    @property
    def bones(self):
        """Bone indices this arm's parameters drive."""
        return list(self.upper) + list(self.fore)

    def rest_params(self) -> np.ndarray:
        """(5,) parameters of the rest pose."""
        return np.array([0.0, 0.0, 0.0, self.elbow_rest, 0.0])

    def apply(self, pose, params) -> np.ndarray:
        """Write parameters into poses.

        Parameters
        ----------
        pose : (B, 3, 3) or (K, B, 3, 3) base pose (other bones are kept).
        params : (5,) or (K, 5) radians.

        Returns
        -------
        (K, B, 3, 3) float64 poses (K = 1 for a single parameter vector).
        """
        p = np.atleast_2d(np.asarray(params, dtype=np.float64))
        K = len(p)
        base = np.asarray(pose, dtype=np.float64)
        out = (np.broadcast_to(base, (K,) + base.shape).copy() if base.ndim == 3 else base.copy())
        nu, nf = len(self.upper), len(self.fore)
        swing = np.zeros((K, 3))
        swing[:, 0], swing[:, 2] = p[:, 0], p[:, 1]
        tw_u = axis_rotation(1, p[:, 2] / nu)
        out[:, self.upper[0]] = rotvec_to_matrix(swing) @ tw_u
        for b in self.upper[1:]:
            out[:, b] = tw_u
        tw_f = axis_rotation(1, p[:, 4] / nf)
        out[:, self.fore[0]] = axis_rotation(0, self.elbow_sign * (p[:, 3] - self.elbow_rest)) @ tw_f
        for b in self.fore[1:]:
            out[:, b] = tw_f
        return out

    def params_from_pose(self, pose) -> np.ndarray:
        """(5,) parameters closest to a pose (exact for poses made by :meth:`apply`).

        The first forearm bone's swing component about local z (not a DOF here) is dropped.
        """
        pose = np.asarray(pose, dtype=np.float64)
        sw_u, t_u = swing_twist(pose[self.upper])
        sw_f, t_f = swing_twist(pose[self.fore])
        return np.array([sw_u[0, 0], sw_u[0, 1], t_u.sum(),
                         self.elbow_rest + self.elbow_sign * sw_f[0, 0], t_f.sum()])

    def clip(self, params) -> np.ndarray:
        return np.clip(params, self.lower, self.upper_bounds)


def _rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return rotvec_to_matrix(a * angle)


def elbow_flexion(rig, pose, arm: ArmDofs) -> float:
    """Elbow flexion (radians) measured on the posed skeleton: angle between upper arm and forearm
    directions (independent of the parameterisation; used to check it)."""
    from .skeleton import posed_joints

    h, t = posed_joints(rig, pose)
    d1 = t[arm.upper[-1]] - h[arm.upper[0]]
    d2 = t[arm.fore[-1]] - h[arm.fore[0]]
    c = d1 @ d2 / (np.linalg.norm(d1) * np.linalg.norm(d2))
    return float(np.arccos(np.clip(c, -1, 1)))
