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
