"""Arm motions with known anatomical joint angles (ground truth for tracking).

A motion is a list of keyframes in normalised time ``[0, 1]``, each giving some of the
:data:`mocap_addon.angles.ANGLE_NAMES` (degrees, section 5 definitions) for the left ``"l"`` and/or
right ``"r"`` arm; unspecified angles hold their previous key.  Between keys the angles ease with a
smoothstep (C1, zero velocity at the keys).  :func:`make_motion` samples a motion on ``frames``
frames and turns every frame's angles into a rig pose with :func:`mocap_addon.angles.arm_pose`, so
the angles are exact for the pose that is rendered.

Library (:data:`MOTIONS`): ``elbow_flexion`` (0–140°), ``shoulder`` (elevation to 100°, abduction ->
flexion plane, internal/external rotation ±45°), ``forearm_twist`` (±80° at a right-angled elbow),
``stretch_cross`` (the left forearm crossing in front of the right one), ``combined`` (all four in
sequence).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .angles import ANGLE_NAMES, arm_pose, SIDES
from .errors import MocapError
from .skeleton import identity_pose

STANCE = {"shoulder_elevation": 25.0, "shoulder_plane": 10.0, "shoulder_rotation": 0.0, "elbow_flexion": 15.0,
          "forearm_twist": 0.0}
"""Starting angles of every motion (arms slightly away from the body, elbows a little bent)."""


def _both(**a):
    return {"l": dict(a), "r": dict(a)}


MOTIONS = {
    "elbow_flexion": [
        (0.0, _both(**STANCE)),
        (0.45, {"l": {"elbow_flexion": 140.0, "shoulder_plane": 40.0}, "r": {"elbow_flexion": 70.0}}),
        (0.75, {"l": {"elbow_flexion": 40.0}, "r": {"elbow_flexion": 130.0, "shoulder_plane": 50.0}}),
        (1.0, {"l": {"elbow_flexion": 0.0}, "r": {"elbow_flexion": 10.0}}),
    ],
    "shoulder": [
        (0.0, _both(**STANCE)),
        (0.25, {"l": {"shoulder_elevation": 95.0, "shoulder_plane": 0.0}, "r": {"shoulder_elevation": 60.0}}),
        (0.5, {"l": {"shoulder_plane": 80.0, "elbow_flexion": 90.0}, "r": {"shoulder_plane": 70.0,
                                                                           "elbow_flexion": 80.0}}),
        (0.7, {"l": {"shoulder_rotation": 45.0}, "r": {"shoulder_rotation": -40.0}}),
        (0.88, {"l": {"shoulder_rotation": -40.0}, "r": {"shoulder_rotation": 35.0}}),
        (1.0, {"l": {"shoulder_rotation": 0.0, "shoulder_elevation": 30.0, "shoulder_plane": 20.0},
               "r": {"shoulder_rotation": 0.0, "shoulder_elevation": 25.0}}),
    ],
    "forearm_twist": [
        (0.0, _both(**STANCE)),
        (0.2, _both(shoulder_elevation=35.0, shoulder_plane=50.0, elbow_flexion=90.0)),
        (0.45, {"l": {"forearm_twist": 80.0}, "r": {"forearm_twist": -80.0}}),
        (0.75, {"l": {"forearm_twist": -80.0}, "r": {"forearm_twist": 80.0}}),
        (1.0, {"l": {"forearm_twist": 0.0}, "r": {"forearm_twist": 0.0}}),
    ],
    "stretch_cross": [  # cross-body shoulder stretch: the straight left arm across the chest, its
        # forearm crossing in front of the raised right forearm that holds it
        (0.0, _both(**STANCE)),
        (0.35, {"l": dict(shoulder_elevation=70.0, shoulder_plane=90.0, elbow_flexion=30.0),
                "r": dict(shoulder_elevation=25.0, shoulder_plane=45.0, elbow_flexion=90.0, shoulder_rotation=10.0)}),
        (0.55, {"l": dict(shoulder_elevation=85.0, shoulder_plane=135.0, elbow_flexion=15.0),
                "r": dict(elbow_flexion=130.0)}),
        (0.75, {"l": dict(shoulder_elevation=85.0, shoulder_plane=135.0, elbow_flexion=15.0), "r": {}}),
        (1.0, {"l": dict(STANCE), "r": dict(STANCE)}),
    ],
}


def _combined():
    keys, names = [], ["elbow_flexion", "shoulder", "forearm_twist", "stretch_cross"]
    for i, n in enumerate(names):
        for t, k in MOTIONS[n]:
            if i and t == 0.0:
                continue
            keys.append(((i + t) / len(names), k))
    return keys


MOTIONS["combined"] = _combined()


@dataclass
class Motion:
    """A sampled motion.

    Attributes
    ----------
    name : str
    frames : (N,) int frame numbers (``frame_start`` … ``frame_start + N - 1``).
    angles : dict side -> dict angle name -> (N,) float64 degrees (true anatomical angles).
    poses : (N, B, 3, 3) float64 rig poses (local rotations, bone rest frames).
    keys : the keyframe list it was sampled from.
    """

    name: str
    frames: np.ndarray
    angles: dict
    poses: np.ndarray
    keys: list = field(default_factory=list)

    def angles_at(self, i) -> dict:
        """``{side: {angle: degrees}}`` of frame index ``i`` (0-based)."""
        return {s: {k: float(v[i]) for k, v in a.items()} for s, a in self.angles.items()}

    def to_dict(self) -> dict:
        """JSON-ready ``{"frames": [...], "angles": {side: {angle: [...]}}}``."""
        return {"name": self.name, "frames": self.frames.tolist(),
                "angles": {s: {k: np.round(v, 6).tolist() for k, v in a.items()} for s, a in self.angles.items()}}


def sample_tracks(keys, n) -> dict:
    """Angle tracks of a keyframe list sampled at ``n`` evenly spaced times in [0, 1].

    Returns
    -------
    dict side -> dict angle -> (n,) float64 degrees.
    """
    if n < 1:
        raise MocapError(f"a motion needs at least 1 frame, not {n}")
    keys = sorted(keys, key=lambda k: k[0])
    # fill the held values so every key has every angle of every side
    full, cur = [], {s: dict(STANCE) for s in SIDES}
    for t, k in keys:
        for s, a in k.items():
            bad = set(a) - set(ANGLE_NAMES)
            if bad:
                raise MocapError(f"motion key at t={t}: unknown angle(s) {sorted(bad)}")
            cur[s].update(a)
        full.append((t, {s: dict(cur[s]) for s in SIDES}))
    times = np.array([t for t, _ in full])
    ts = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    j = np.clip(np.searchsorted(times, ts, side="right") - 1, 0, len(times) - 1)
    j1 = np.minimum(j + 1, len(times) - 1)
    span = np.where(j1 > j, times[j1] - times[j], 1.0)
    u = np.clip((ts - times[j]) / span, 0.0, 1.0)
    u = u * u * (3 - 2 * u)
    out = {}
    for s in SIDES:
        out[s] = {}
        for a in ANGLE_NAMES:
            v = np.array([k[s][a] for _, k in full])
            out[s][a] = v[j] + (v[j1] - v[j]) * u
    return out


def make_motion(rig, name="combined", frames=120, frame_start=1, keys=None, sides=SIDES) -> Motion:
    """Sample a library motion (or custom ``keys``) on ``frames`` frames and pose the rig.

    Parameters
    ----------
    rig : Rig (subject)
    name : key of :data:`MOTIONS` (ignored when ``keys`` is given).
    frames : int number of frames.
    sides : arms to move (others stay in the rest pose).

    Returns
    -------
    Motion (angles re-measured on the poses, equal to the tracks to ~1e-9 deg).
    """
    if keys is None:
        if name not in MOTIONS:
            raise MocapError(f"unknown motion {name!r}; choose one of {sorted(MOTIONS)}")
        keys = MOTIONS[name]
    tracks = sample_tracks(keys, frames)
    base = identity_pose(rig)
    poses = np.repeat(base[None], frames, axis=0)
    for i in range(frames):
        for s in sides:
            poses[i] = arm_pose(rig, s, {a: tracks[s][a][i] for a in ANGLE_NAMES}, poses[i])
    return Motion(name=name, frames=np.arange(frame_start, frame_start + frames), angles={s: tracks[s] for s in sides},
                  poses=poses, keys=list(keys))


def still_pose(rig, angles=None):
    """(B, 3, 3) pose for the capture stills: both arms at ``angles`` (default :data:`STANCE` with
    the arms a little further out, so arm silhouettes separate from the trunk)."""
    a = dict(STANCE, shoulder_elevation=35.0, elbow_flexion=20.0) if angles is None else angles
    if isinstance(a, dict) and set(a) <= set(SIDES):
        per = a
    else:
        per = {"l": a, "r": a}
    pose = identity_pose(rig)
    for s, v in per.items():
        pose = arm_pose(rig, s, v, pose)
    return pose


# ---------------------------------------------------------------------- retargeting captured motion
BVH_JOINTS = {
    "hips": ("hips", "pelvis", "root"),
    "neck": ("neck", "neck1", "neck01", "head"),
    "shoulder_l": ("leftarm", "leftupperarm", "lupperarm", "upperarml", "larm"),
    "elbow_l": ("leftforearm", "leftlowerarm", "lforearm", "forearml", "lowerarml", "leftelbow"),
    "wrist_l": ("lefthand", "lhand", "handl", "leftwrist", "wristl"),
    "shoulder_r": ("rightarm", "rightupperarm", "rupperarm", "upperarmr", "rarm"),
    "elbow_r": ("rightforearm", "rightlowerarm", "rforearm", "forearmr", "lowerarmr", "rightelbow"),
    "wrist_r": ("righthand", "rhand", "handr", "rightwrist", "wristr"),
}
"""Candidate source bone names (lower case, without ``:``/``_``/``.``/spaces/prefixes) per joint."""


def _norm_name(n):
    n = n.split(":")[-1].lower()
    for ch in "_. -":
        n = n.replace(ch, "")
    return n


def match_source_joints(names) -> dict:
    """Map source skeleton bone names to the joints of :data:`BVH_JOINTS`.

    Returns
    -------
    dict joint -> source bone name; MocapError naming the joints that are missing.
    """
    norm = {_norm_name(n): n for n in names}
    out, missing = {}, []
    for j, cands in BVH_JOINTS.items():
        hit = next((norm[c] for c in cands if c in norm), None)
        if hit is None:
            missing.append(j)
        else:
            out[j] = hit
    if missing:
        raise MocapError(f"captured skeleton lacks {missing} (bones found: {sorted(names)[:30]})")
    return out


def retarget_arm_angles(joints: dict, min_flexion_deg=10.0) -> dict:
    """Anatomical arm angles of a captured skeleton from its joint positions.

    The source's thorax frame: up = hips -> neck, lateral = right -> left shoulder (made perpendicular
    to up), forward = lateral x up.  Per arm: elevation and plane of the shoulder -> elbow direction,
    elbow flexion = angle between upper arm and forearm, shoulder rotation from the elbow-flexion
    plane (held from the previous frame while the elbow is straighter than ``min_flexion_deg``).
    Forearm twist is not observable from joint positions and is set to 0.

    Parameters
    ----------
    joints : dict joint name (keys of :data:`BVH_JOINTS`) -> (N, 3) world positions.

    Returns
    -------
    dict side -> dict angle -> (N,) degrees.
    """
    from .angles import _signed_angle, _swing

    def unit(v):
        return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)

    up = unit(joints["neck"] - joints["hips"])
    lat = joints["shoulder_l"] - joints["shoulder_r"]
    lat = unit(lat - np.sum(lat * up, axis=1, keepdims=True) * up)
    fwd = np.cross(lat, up)
    N = len(up)
    out = {}
    for side, s in (("l", 1.0), ("r", -1.0)):
        S, E, W = joints[f"shoulder_{side}"], joints[f"elbow_{side}"], joints[f"wrist_{side}"]
        u, f = unit(E - S), unit(W - E)
        la = s * lat
        el = np.degrees(np.arccos(np.clip(np.sum(u * -up, 1), -1, 1)))
        pl = np.degrees(np.arctan2(np.sum(u * fwd, 1), np.sum(u * la, 1)))
        fl = np.degrees(np.arccos(np.clip(np.sum(u * f, 1), -1, 1)))
        rot = np.zeros(N)
        prev = 0.0
        for i in range(N):
            if fl[i] >= min_flexion_deg:
                a = unit(f[i] - np.dot(f[i], u[i]) * u[i])
                a0 = _swing(-up[i], u[i]) @ fwd[i]
                a0 = unit(a0 - np.dot(a0, u[i]) * u[i])
                prev = s * np.degrees(_signed_angle(a0, a, u[i]))
            rot[i] = prev
        out[side] = {"shoulder_elevation": el, "shoulder_plane": pl, "shoulder_rotation": rot,
                     "elbow_flexion": fl, "forearm_twist": np.zeros(N)}
    return out


def motion_from_angles(rig, angles: dict, name="retargeted", frame_start=1, limits=None) -> Motion:
    """A :class:`Motion` on ``rig`` from per-frame angle tracks (``{side: {angle: (N,)}}``).

    ``limits`` (default elbow 0–150 deg, rotation ±100 deg) clip the tracks to the rig's range.
    """
    limits = limits or {"elbow_flexion": (0.0, 150.0), "shoulder_rotation": (-100.0, 100.0),
                        "shoulder_elevation": (0.0, 175.0)}
    tr = {s: {k: np.clip(np.asarray(v, float), *limits.get(k, (-np.inf, np.inf))) for k, v in a.items()}
          for s, a in angles.items()}
    N = len(next(iter(next(iter(tr.values())).values())))
    base = identity_pose(rig)
    poses = np.repeat(base[None], N, axis=0)
    for i in range(N):
        for s, a in tr.items():
            poses[i] = arm_pose(rig, s, {k: float(v[i]) for k, v in a.items()}, poses[i])
    return Motion(name=name, frames=np.arange(frame_start, frame_start + N), angles=tr, poses=poses)
