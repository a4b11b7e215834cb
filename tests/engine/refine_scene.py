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


def make_cameras(size=(480, 640), n=6, radius=3.4, focal=None, seed=0, heights=(1.0, 1.4)):
    """``n`` cameras around the origin looking at the body's middle (OpenCV convention); camera
    heights are drawn uniformly in ``heights`` (metres)."""
    rng = np.random.default_rng(seed)
    w, h = size
    focal = focal or 0.82 * h * radius / 1.75
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n + np.radians(15)
        c = np.array([radius * np.sin(a), -radius * np.cos(a), heights[0] + (heights[1] - heights[0]) * rng.random()])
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


def make_photos(masks, seed=0, noise=4.0):
    """Synthetic photos and clean plates for the masks: (images, plates), (H, W, 3) uint8 RGB.

    Background: cluttered random rectangles and discs over a colour gradient, plus sensor noise.
    Subject: skin-coloured head/hands band, a striped shirt and dark trousers (screen-space
    texture inside the mask), composited with the anti-aliased coverage as alpha. Not a renderer:
    the Cycles renders of the synthetic ground-truth generator are the realistic case.
    """
    import cv2

    rng = np.random.default_rng(seed)
    images, plates = [], []
    for m in masks:
        h, w = m.shape
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        bg = np.stack([90 + 60 * xx / w, 110 + 40 * yy / h, 140 - 50 * xx / w], axis=2)
        for _ in range(40):
            c = rng.integers(20, 235, 3).tolist()
            x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
            if rng.random() < 0.5:
                cv2.rectangle(bg, (x0, y0), (x0 + int(rng.integers(10, 120)), y0 + int(rng.integers(10, 120))), c, -1)
            else:
                cv2.circle(bg, (x0, y0), int(rng.integers(5, 50)), c, -1)
        a = m.astype(np.float32) / 255.0
        ys = np.flatnonzero(a.max(axis=1) > 0.5)
        top, bot = ys[0], ys[-1]
        v = (yy - top) / max(bot - top, 1)
        skin = np.array([205, 160, 130], np.float32)
        shirt = np.stack([60 + 120 * (np.sin(yy / 3.0) > 0), 90 + 0 * yy, 170 - 60 * (np.sin(yy / 3.0) > 0)], axis=2)
        trousers = np.stack([50 + 0 * yy, 60 + 10 * np.sin(xx / 2.0), 80 + 0 * yy], axis=2)
        fg = np.where((v < 0.14)[..., None], skin, np.where((v < 0.5)[..., None], shirt, trousers))
        shade = (0.75 + 0.25 * np.cos(xx / 25.0))[..., None]
        fg = fg * shade
        plate = bg + rng.normal(0, noise, bg.shape)
        img = a[..., None] * fg + (1 - a[..., None]) * bg + rng.normal(0, noise, bg.shape)
        images.append(np.clip(img, 0, 255).astype(np.uint8))
        plates.append(np.clip(plate, 0, 255).astype(np.uint8))
    return images, plates
