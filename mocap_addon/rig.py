"""The generic model as plain arrays: mesh, skeleton, skin weights, landmarks, roles and parts.

A :class:`Rig` is what the engine knows of a rigged human. The bridge builds one from a Blender
armature + mesh (``mocap_addon.blender.scene_io``) or the engine loads the embedded sample rig with
:func:`load_sample_rig` (no Blender needed).

Conventions: metres, Blender world axes (Z up, the figure faces -Y), ``.L`` = subject's left (+X).
Each bone has a rest frame ``bone_rest (B, 3, 3)`` whose columns are the bone's local x, y, z axes in
world coordinates, y along head -> tail (Blender's convention) and x the normal of the bone's
rotation plane (the hinge axis of elbows and knees), so a bone's Blender roll follows from it.

Hinge sign (sample rig, tested in ``tests/engine/test_rig.py``): a positive (right-handed) rotation
about a bone's local +x *flexes* the elbow (forearm bones: the hand moves towards the shoulder),
the knee (shin bones: the foot moves backwards, +Y), the spine and neck (forward bend, -Y) and the
shoulder (upper arm swings forward); on the thigh it *extends* the hip (leg moves backwards), since
hip and knee flexion turn opposite ways about the same axis.  Left and right axes are mirror images
(axial vectors: ``(x, y, z) -> (x, -y, -z)``), so the same sign means the same motion on both sides.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .errors import MocapError

SAMPLE_RIG_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "sample_rigs",
                               "makehuman_body.npz")

LANDMARKS = ("head_top", "nose_tip", "chin", "ear_l", "ear_r", "jugular_notch", "c7", "shoulder_l", "shoulder_r",
             "elbow_l", "elbow_r", "wrist_l", "wrist_r", "thumb_tip_l", "thumb_tip_r", "finger_tip_l",
             "finger_tip_r", "nipple_l", "nipple_r", "navel", "sacrum", "hip_l", "hip_r", "crotch", "knee_l",
             "knee_r", "ankle_l", "ankle_r", "heel_l", "heel_r", "toe_l", "toe_r")
"""The default landmark vocabulary (ARCHITECTURE.md section 4); ``_l`` is the subject's left."""

PARTS = ("head", "neck", "torso", "upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r", "hand_l", "hand_r",
         "thigh_l", "thigh_r", "shin_l", "shin_r", "foot_l", "foot_r")
"""Body parts (ARCHITECTURE.md section 5); index in this tuple = part id in label images (id + 1)."""

ROLES = ("root", "spine", "upper_arm_l", "forearm_l", "hand_l", "upper_arm_r", "forearm_r", "hand_r",
         "thigh_l", "shin_l", "foot_l", "thigh_r", "shin_r", "foot_r")

# Sample (MakeHuman) rig: role -> ordered bone list, and bone -> body part.
SAMPLE_ROLES = {"root": ["root"], "spine": ["spine05", "spine04", "spine03", "spine02", "spine01"]}
SAMPLE_PARTS = {"root": "torso", "spine05": "torso", "spine04": "torso", "spine03": "torso", "spine02": "torso",
                "spine01": "torso", "neck01": "neck", "neck02": "neck", "neck03": "head", "head": "head"}
for _s, _x in (("L", "l"), ("R", "r")):
    SAMPLE_ROLES.update({f"upper_arm_{_x}": [f"upperarm01.{_s}", f"upperarm02.{_s}"],
                         f"forearm_{_x}": [f"lowerarm01.{_s}", f"lowerarm02.{_s}"],
                         f"hand_{_x}": [f"wrist.{_s}"],
                         f"thigh_{_x}": [f"upperleg01.{_s}", f"upperleg02.{_s}"],
                         f"shin_{_x}": [f"lowerleg01.{_s}", f"lowerleg02.{_s}"],
                         f"foot_{_x}": [f"foot.{_s}"]})
    SAMPLE_PARTS.update({f"clavicle.{_s}": "torso", f"shoulder01.{_s}": "torso",
                         f"upperarm01.{_s}": f"upper_arm_{_x}", f"upperarm02.{_s}": f"upper_arm_{_x}",
                         f"lowerarm01.{_s}": f"forearm_{_x}", f"lowerarm02.{_s}": f"forearm_{_x}",
                         f"wrist.{_s}": f"hand_{_x}", f"pelvis.{_s}": "torso",
                         f"upperleg01.{_s}": f"thigh_{_x}", f"upperleg02.{_s}": f"thigh_{_x}",
                         f"lowerleg01.{_s}": f"shin_{_x}", f"lowerleg02.{_s}": f"shin_{_x}",
                         f"foot.{_s}": f"foot_{_x}"})

ROLE_TWIST_RULE = ("A role's rotation is applied to its first bone, except the axial (twist) component "
                   "about the bone axis, which is shared equally by all bones of the role; the 02 bones "
                   "of the sample rig thus carry half the twist, as MakeHuman's rig intends.")


@dataclass
class Rig:
    """A rigged generic (or subject) model as arrays.

    Attributes
    ----------
    name : str
    verts : (V, 3) float64 rest-pose vertex positions, metres.
    faces : (F, 3) int32 triangles (for rendering, ray casts, silhouettes).
    polys : (P, 4) int32 original quads (or None); ``loop_uv (P, 4, 2)`` their UVs.
    bone_names : list[str], length B, parents before children.
    bone_parents : (B,) int32, -1 for roots.
    bone_heads, bone_tails : (B, 3) float64 rest positions.
    bone_rest : (B, 3, 3) float64 rest frames (columns = local x, y, z in world).
    weights : (V, B) float32 skin weights, rows sum to 1.
    landmarks : dict name -> vertex index.
    roles : dict role -> list of bone names.
    bone_parts : dict bone name -> body part name.
    """

    name: str
    verts: np.ndarray
    faces: np.ndarray
    bone_names: list
    bone_parents: np.ndarray
    bone_heads: np.ndarray
    bone_tails: np.ndarray
    bone_rest: np.ndarray
    weights: np.ndarray
    landmarks: dict = field(default_factory=dict)
    roles: dict = field(default_factory=dict)
    bone_parts: dict = field(default_factory=dict)
    polys: np.ndarray | None = None
    loop_uv: np.ndarray | None = None

    # -------------------------------------------------------------- derived
    @property
    def n_bones(self) -> int:
        return len(self.bone_names)

    def bone_index(self, name: str) -> int:
        try:
            return self.bone_names.index(name)
        except ValueError:
            raise MocapError(f"rig {self.name!r} has no bone {name!r}") from None

    def role_bones(self, role: str) -> list:
        """Indices of the bones mapped to ``role`` (ordered), or a MocapError naming the role."""
        if role not in self.roles or not self.roles[role]:
            raise MocapError(f"rig {self.name!r}: bone role {role!r} is not mapped; map it in the Model panel "
                             f"or with \"bones\": {{\"{role}\": \"<bone name>\"}} in the take file")
        return [self.bone_index(b) for b in self.roles[role]]

    def dominant_bone(self) -> np.ndarray:
        """(V,) int index of the bone with the largest weight per vertex."""
        return np.argmax(self.weights, axis=1)

    def vertex_parts(self) -> np.ndarray:
        """(V,) int part id (index into :data:`PARTS`): part with the largest summed weight."""
        part_of_bone = np.array([PARTS.index(self.bone_parts.get(b, "torso")) for b in self.bone_names])
        P = np.zeros((len(self.verts), len(PARTS)))
        for b in range(self.n_bones):
            P[:, part_of_bone[b]] += self.weights[:, b]
        return np.argmax(P, axis=1)

    def landmark_positions(self, names=None, verts=None) -> np.ndarray:
        """(N, 3) positions of the landmark vertices (on ``verts``, default the rest mesh)."""
        names = list(self.landmarks) if names is None else list(names)
        v = self.verts if verts is None else verts
        return v[[self.landmarks[n] for n in names]]

    def height(self) -> float:
        return float(self.verts[:, 2].max() - self.verts[:, 2].min())

    def copy(self, name=None, verts=None, bone_heads=None, bone_tails=None) -> "Rig":
        """A copy with new geometry (frames recomputed from the new bone directions)."""
        heads = self.bone_heads.copy() if bone_heads is None else np.asarray(bone_heads, float)
        tails = self.bone_tails.copy() if bone_tails is None else np.asarray(bone_tails, float)
        rest = rest_frames(heads, tails, self.bone_rest[:, :, 0])
        return Rig(name=name or self.name, verts=(self.verts if verts is None else np.asarray(verts, float)).copy(),
                   faces=self.faces, bone_names=list(self.bone_names), bone_parents=self.bone_parents,
                   bone_heads=heads, bone_tails=tails, bone_rest=rest, weights=self.weights,
                   landmarks=dict(self.landmarks), roles={k: list(v) for k, v in self.roles.items()},
                   bone_parts=dict(self.bone_parts), polys=self.polys, loop_uv=self.loop_uv)


def rest_frames(heads, tails, x_hint):
    """Orthonormal bone frames from bone directions and an x-axis hint.

    Parameters
    ----------
    heads, tails : (B, 3) bone ends.
    x_hint : (B, 3) desired local x (e.g. rotation-plane normal); made orthogonal to y.

    Returns
    -------
    (B, 3, 3) frames, columns x, y, z.
    """
    y = tails - heads
    y = y / np.linalg.norm(y, axis=1, keepdims=True)
    x = x_hint - np.sum(x_hint * y, axis=1, keepdims=True) * y
    bad = np.linalg.norm(x, axis=1) < 1e-6
    if np.any(bad):  # fall back to a world axis not parallel to y
        alt = np.where(np.abs(y[bad, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]])
        x[bad] = np.cross(y[bad], alt)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=2)


def triangulate_quads(quads):
    """(P, 4) quads -> (2P, 3) triangles (split along the 0-2 diagonal)."""
    q = np.asarray(quads)
    return np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]).astype(np.int32)


def load_sample_rig(path=SAMPLE_RIG_PATH) -> Rig:
    """The embedded MakeHuman body (CC0): 13,380 vertices, 36 bones, 32 landmarks."""
    d = np.load(path)
    names = [str(n) for n in d["bone_names"]]
    heads = d["bone_heads"].astype(np.float64)
    tails = d["bone_tails"].astype(np.float64)
    planes = d["bone_planes"].astype(np.float64)
    normal = np.cross(planes[:, 1] - planes[:, 0], planes[:, 2] - planes[:, 0])
    # make left/right hinge normals mirror images and point to the subject's lateral side consistently
    normal = _consistent_normals(names, heads, tails, normal)
    normal = _flexion_sign(names, heads, tails, normal)
    rest = rest_frames(heads, tails, normal)
    V = len(d["verts"])
    W = np.zeros((V, len(names)), dtype=np.float32)
    np.put_along_axis(W, d["weight_index"].astype(np.int64), d["weight_value"], axis=1)
    quads = d["quads"].astype(np.int32)
    lms = {str(n): int(i) for n, i in zip(d["landmark_names"], d["landmark_vertices"])}
    return Rig(name="MakeHuman", verts=d["verts"].astype(np.float64), faces=triangulate_quads(quads),
               bone_names=names, bone_parents=d["bone_parents"].astype(np.int32), bone_heads=heads,
               bone_tails=tails, bone_rest=rest, weights=W, landmarks=lms,
               roles={k: list(v) for k, v in SAMPLE_ROLES.items()}, bone_parts=dict(SAMPLE_PARTS),
               polys=quads, loop_uv=d["loop_uv"].astype(np.float64))


def _consistent_normals(names, heads, tails, normal):
    """Hinge normals: unit, never degenerate, and x of ``.R`` bones mirrored from ``.L`` bones."""
    n = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    out = n.copy()
    for i, nm in enumerate(names):
        # orient every normal so that its x-component is >= 0 for .L (its mirror image for .R):
        # for limbs the rotation plane is roughly sagittal-ish, so this fixes a consistent sign
        ref = n[i]
        if nm.endswith(".R") and nm[:-2] + ".L" in names:
            j = names.index(nm[:-2] + ".L")
            ref = n[j] * np.array([1.0, -1.0, -1.0])  # mirror of an axial vector across x=0
        if np.dot(ref, n[i]) < 0:
            out[i] = -n[i]
        else:
            out[i] = n[i]
        if np.linalg.norm(out[i]) < 0.5:
            out[i] = [1.0, 0.0, 0.0]
    return out


def _flexion_sign(names, heads, tails, normal):
    """Flip all hinge normals together so that +x of ``lowerarm01.L`` flexes the elbow.

    A right-handed rotation of the forearm's first bone about its +x must bring the wrist towards
    the shoulder (smaller elbow angle).  The sign is global (left/right stay mirror images), so
    with the sample data +x also flexes the knee (shin), the spine and neck (forward bend) and
    the shoulder (arm forward), while +x of the thigh extends the hip (leg backward).
    """
    if "lowerarm01.L" not in names or "upperarm01.L" not in names:
        return normal
    f, u = names.index("lowerarm01.L"), names.index("upperarm01.L")
    d_up = heads[f] - heads[u]
    d_fore = tails[f] - heads[f]
    x = normal[f] / np.linalg.norm(normal[f])
    # small rotation about x: d' = d + eps * (x cross d); flexion reduces the angle between
    # -d_up (elbow -> shoulder) and d_fore, i.e. increases d_fore . (-d_up)
    if np.dot(np.cross(x, d_fore), -d_up) < 0:
        return -normal
    return normal


def sample_targets(path=SAMPLE_RIG_PATH) -> dict:
    """MakeHuman macro shape targets on the sample body: name -> (indices (K,), offsets (K, 3) metres)."""
    d = np.load(path)
    out = {}
    for k in d.files:
        if k.startswith("target:") and k.endswith(":index"):
            name = k[len("target:"):-len(":index")]
            if d[k].size == 0:
                continue
            out[name] = (d[k].astype(np.int64), d[f"target:{name}:vector"].astype(np.float64) * 1e-4)
    return out
