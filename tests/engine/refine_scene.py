"""Ground truth for the refinement tests and bench (no Blender).

True subject: the sample rig with per-limb girth changes (radial scaling about the bone axes,
blended by the skin weights, so there are no seams), a clothing offset along the vertex normals,
and a global scale. Intermediate model: the generic rig RBF-warped (phi(r) = r + affine) through the
subject's landmarks only, as chapter 4 would produce it: right landmarks, generic girth.
Cameras: six views around the subject (``camera.look_at``). Masks: the true mesh rasterised
(unbiased pixel-centre test, supersampled into an anti-aliased coverage mask).
"""
from __future__ import annotations

import numpy as np

from mocap_addon.camera import Camera, look_at, make_K
from mocap_addon.refine import IncrementalRBF
from mocap_addon.rig import PARTS, load_sample_rig
from mocap_addon.silhouette import rasterize

GIRTH = {"upper_arm_l": 1.20, "forearm_l": 1.20, "hand_l": 1.0, "upper_arm_r": 0.80, "forearm_r": 0.80,
         "thigh_l": 0.80, "shin_l": 0.80, "thigh_r": 1.20, "shin_r": 1.20}
CLOTH = {"torso": 0.010, "thigh_l": 0.008, "thigh_r": 0.008, "shin_l": 0.006, "shin_r": 0.006,
         "upper_arm_l": 0.004, "upper_arm_r": 0.004, "forearm_l": 0.003, "forearm_r": 0.003}


def vertex_normals(verts, faces):
    n = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    vn = np.zeros_like(verts)
    for k in range(3):
        np.add.at(vn, faces[:, k], n)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def make_true_subject(rig=None, girth=GIRTH, cloth=CLOTH, scale=1.03):
    """(true Rig, girth per part) — limbs scaled radially, clothing offset, global scale."""
    rig = rig or load_sample_rig()
    V = rig.verts
    W = rig.weights.astype(np.float64)
    part_of_bone = [rig.bone_parts.get(b, "torso") for b in rig.bone_names]
    fb = np.array([girth.get(p, 1.0) for p in part_of_bone])
    cb = np.array([cloth.get(p, 0.0) for p in part_of_bone])
    # closest point on every bone segment, blended by the weights
    h, t = rig.bone_heads, rig.bone_tails
    d = t - h
    s = np.clip(np.einsum("vbk,bk->vb", V[:, None, :] - h[None], d) / np.sum(d * d, axis=1), 0, 1)
    foot = h[None] + s[..., None] * d[None]                     # (V, B, 3)
    f = W @ fb
    axis_pt = np.einsum("vb,vbk->vk", W, foot)
    Vn = axis_pt + f[:, None] * (V - axis_pt)
    Vn = Vn + (W @ cb)[:, None] * vertex_normals(V, rig.faces)
    c = np.array([0.0, 0.0, 0.0])
    Vn = c + scale * (Vn - c)
    true = rig.copy(name="truth", verts=Vn, bone_heads=c + scale * (h - c), bone_tails=c + scale * (t - c))
    return true


def make_intermediate(generic, true):
    """The generic rig RBF-warped through the true landmarks (phi(r)=r, affine), skin and skeleton."""
    names = list(generic.landmarks)
    src = generic.landmark_positions(names)
    dst = true.landmark_positions(names)
    pts = np.vstack([generic.verts, generic.bone_heads, generic.bone_tails])
    rbf = IncrementalRBF(src, dst - src, eval_points=pts)
    disp = rbf.field()
    V = len(generic.verts)
    B = generic.n_bones
    out = pts + disp
    return generic.copy(name="intermediate", verts=out[:V], bone_heads=out[V:V + B], bone_tails=out[V + B:])


def make_cameras(size=(480, 640), n=6, radius=3.4, focal=None, seed=0):
    """``n`` cameras around the origin looking at the body's middle (OpenCV convention)."""
    rng = np.random.default_rng(seed)
    w, h = size
    focal = focal or 0.82 * h * radius / 1.75
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n + np.radians(15)
        c = np.array([radius * np.sin(a), -radius * np.cos(a), 1.0 + 0.4 * rng.random()])
        R, t = look_at(c, [0.0, 0.0, 0.88])
        cams.append(Camera(make_K(focal, size), R, t, size, name=f"cam{k + 1}"))
    return cams


def make_masks(true, cameras, supersample=4):
    return [rasterize(true.verts, true.faces, c, supersample=supersample) for c in cameras]


def limb_groups():
    return {"arm_l": ("upper_arm_l", "forearm_l"), "arm_r": ("upper_arm_r", "forearm_r"),
            "leg_l": ("thigh_l", "shin_l"), "leg_r": ("thigh_r", "shin_r"), "torso": ("torso",),
            "head": ("head", "neck")}


def group_vertices(rig):
    parts = rig.vertex_parts()
    return {g: np.flatnonzero(np.isin(parts, [PARTS.index(p) for p in ps])) for g, ps in limb_groups().items()}
