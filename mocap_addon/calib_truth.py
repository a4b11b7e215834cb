"""Numpy ground truth for the calibration tests and bench (no Blender, no renderer).

A synthetic subject is made from the sample rig with different proportions — MakeHuman macro
shape targets plus smooth, non-uniform changes of leg and arm length and torso girth (not a
uniform scale) — posed away from the rig's rest (left arm abducted 40 deg, right arm flexed 40 deg
forward, right leg stepping), placed and turned in the world. Six cameras follow the thesis's
layout (Table 4.2 distances 5.4-17.9 m, Table 4.3 angles between optical axes 38-177 deg, 720x576
images, focal lengths making the subject fill ~70 % of the image height). Landmarks are given only
where visible (ray cast against the posed subject mesh) and inside the image, with seeded Gaussian
click noise of sigma px per axis (ARCHITECTURE.md section 10).

This is the private equivalent of ``subject.make_subject`` / ``camrigs.thesis_layout`` owned by the
synthetic ground-truth engineer; it exists so that chapter 4 can be tested without rendering.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Camera, look_at, make_K
from .rig import load_sample_rig, sample_targets
from .skeleton import axis_angle, identity_pose, posed_joints, skin, world_to_local_rotation

# thesis Table 4.2 distances (m) and azimuths reproducing Table 4.3's angles between optical axes
THESIS_DISTANCES = (17.92, 7.92, 5.36, 7.89, 5.59, 6.16)
THESIS_AZIMUTHS_DEG = (0.0, 90.0, 177.0, 219.0, 270.0, 322.0)
THESIS_HEIGHTS = (2.4, 1.8, 1.6, 2.2, 1.5, 1.9)


@dataclass
class Truth:
    """Ground truth of one synthetic capture.

    Attributes
    ----------
    generic : Rig, the generic (sample) rig at rest.
    subject : Rig, the subject in its REST pose (its proportions, generic topology).
    pose : (B, 3, 3) the subject's stance (local rotations); ``verts`` the posed, placed mesh.
    verts : (V, 3) posed subject vertices in the world; heads, tails : (B, 3) posed bones.
    points : dict landmark -> (3,) world position (truth).
    cameras : dict view -> Camera (truth).
    observations : dict view -> (names list, (n, 2) noisy ideal pixels) — visible landmarks only.
    clean : dict view -> (names, (n, 2) noise-free pixels).
    """

    generic: object
    subject: object
    pose: np.ndarray
    verts: np.ndarray
    heads: np.ndarray
    tails: np.ndarray
    points: dict
    cameras: dict
    observations: dict
    clean: dict

    @property
    def sizes(self):
        return {k: c.size for k, c in self.cameras.items()}

    @property
    def focals(self):
        return {k: c.focal for k, c in self.cameras.items()}


def _ramp(x, a, b):
    return np.clip((x - a) / (b - a), 0.0, 1.0)


def reshape_field(P):
    """Smooth non-uniform proportion change (legs +6 %, arms +7 %, torso girth +9 %), (N,3)->(N,3)."""
    P = np.array(P, float)
    z_hip = 0.86
    below = z_hip - P[:, 2]
    P[:, 2] = np.where(below > 0, z_hip - below * 1.06, P[:, 2])          # longer legs
    ax = np.abs(P[:, 0])
    arm = _ramp(ax, 0.19, 0.24) * _ramp(P[:, 2], 0.8, 0.95)              # longer arms (from the shoulder)
    shoulder = np.stack([np.sign(P[:, 0]) * 0.19, P[:, 1], np.full(len(P), 1.38)], 1)
    P = shoulder + (P - shoulder) * (1 + 0.07 * arm)[:, None]
    ax = np.abs(P[:, 0])
    torso = _ramp(P[:, 2], 0.75, 0.9) * (1 - _ramp(P[:, 2], 1.35, 1.45)) * (1 - _ramp(ax, 0.17, 0.24))
    P[:, :2] *= (1 + 0.09 * torso)[:, None]                              # girth
    return P


def make_subject_rig(generic=None, targets=("universal-male-young-averagemuscle-maxweight",
                                              "proportions__male-young-averagemuscle-averageweight-uncommonproportions"),
                     target_weights=(0.6, 0.8)):
    """The subject at rest: shape targets + :func:`reshape_field` on mesh and bones; feet on z=0."""
    g = load_sample_rig() if generic is None else generic
    v = g.verts.copy()
    tg = sample_targets()
    for name, wt in zip(targets, target_weights):
        if name in tg:
            idx, off = tg[name]
            v[idx] += wt * off
    v = reshape_field(v)
    h, t = reshape_field(g.bone_heads), reshape_field(g.bone_tails)
    dz = v[:, 2].min()
    v[:, 2] -= dz
    h[:, 2] -= dz
    t[:, 2] -= dz
    return g.copy(name="subject", verts=v, bone_heads=h, bone_tails=t)


def stance_pose(rig, arm_deg=40.0, step=True):
    """(B, 3, 3) stance: left arm abducted, right arm flexed forward, right leg stepping."""
    pose = identity_pose(rig)
    a = np.radians(arm_deg)
    for bone, R in (("upperarm01.L", axis_angle([0, 1, 0], -a)), ("upperarm01.R", axis_angle([1, 0, 0], -a))):
        b = rig.bone_index(bone)
        pose[b] = world_to_local_rotation(rig, pose, b, R)
    if step:
        for bone, R in (("upperleg01.R", axis_angle([1, 0, 0], np.radians(-22))),
                        ("lowerleg01.R", axis_angle([1, 0, 0], np.radians(25)))):
            b = rig.bone_index(bone)
            pose[b] = world_to_local_rotation(rig, pose, b, R)
    return pose


def thesis_cameras(target, subject_height=1.8, size=(720, 576), fill=0.7, distances=THESIS_DISTANCES,
                   azimuths_deg=THESIS_AZIMUTHS_DEG, heights=THESIS_HEIGHTS, rng=None):
    """Six cameras around ``target`` (3,), focal making the subject fill ``fill`` of the height."""
    cams = {}
    for k, (d, az, hz) in enumerate(zip(distances, azimuths_deg, heights)):
        a = np.radians(az)
        c = np.asarray(target, float) + np.array([d * np.sin(a), -d * np.cos(a), 0.0])
        c[2] = hz
        R, t = look_at(c, target)
        f = fill * size[1] * d / subject_height
        cams[f"cam{k + 1}"] = Camera(make_K(f, size), R, t, size, name=f"cam{k + 1}")
    return cams


def wide_cameras(target, size=(720, 576), fov_deg=(40, 48, 55, 62, 45, 52), azimuths_deg=THESIS_AZIMUTHS_DEG,
                 fill=0.7, subject_height=1.8):
    """Six wide-angle (>= 30 deg horizontal FOV) views at the distance that fills ``fill``."""
    cams = {}
    for k, (fov, az) in enumerate(zip(fov_deg, azimuths_deg)):
        f = (size[0] / 2) / np.tan(np.radians(fov) / 2)
        d = f * subject_height / (fill * size[1])
        a = np.radians(az)
        c = np.asarray(target, float) + np.array([d * np.sin(a), -d * np.cos(a), 0.0])
        c[2] = 1.2 + 0.15 * k
        R, t = look_at(c, target)
        cams[f"cam{k + 1}"] = Camera(make_K(f, size), R, t, size, name=f"cam{k + 1}")
    return cams


def visible(verts, faces, origin, points, skip_vertices=None, tol=0.01, chunk=8):
    """(N,) bool: segment origin -> point unobstructed by the mesh (Moller-Trumbore, vectorised).

    Parameters
    ----------
    verts : (V, 3), faces : (F, 3) the occluding mesh; origin : (3,) camera centre;
    points : (N, 3) targets; skip_vertices : (N,) vertex index of each target (its own triangles
    are ignored); tol : metres before the target within which hits are ignored.
    """
    v0, v1, v2 = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    s = origin - v0
    out = np.ones(len(points), bool)
    for a in range(0, len(points), chunk):
        P = points[a:a + chunk]
        D = P - origin                                       # (n, 3), t = 1 at the target
        L = np.linalg.norm(D, axis=1)
        pv = np.cross(D[:, None], e2[None])                 # (n, F, 3)
        det = np.einsum("nfk,fk->nf", pv, e1)
        inv = 1.0 / np.where(np.abs(det) < 1e-14, np.nan, det)
        u = np.einsum("nfk,fk->nf", pv, s) * inv
        q = np.cross(s, e1)                                  # (F, 3)
        vv = np.einsum("nk,fk->nf", D, q) * inv
        tt = np.einsum("fk,fk->f", e2, q)[None] * inv
        hit = (u >= 0) & (vv >= 0) & (u + vv <= 1) & (tt > 1e-6) & (tt < 1 - tol / L[:, None])
        if skip_vertices is not None:
            own = np.any(faces[None] == np.asarray(skip_vertices[a:a + chunk])[:, None, None], axis=2)
            hit &= ~own
        out[a:a + chunk] = ~np.any(hit, axis=1)
    return out


def make_truth(sigma=0.0, seed=0, layout="thesis", arm_deg=40.0, step=True, yaw_deg=20.0,
               location=(0.4, -0.3, 0.0), generic=None, cameras=None, preset=None):
    """Ground truth + noisy clicks (see module docstring).

    Parameters
    ----------
    sigma : float click noise (px per axis, Gaussian, seeded by ``seed``).
    layout : ``'thesis'`` (Table 4.2/4.3 geometry, long lenses), ``'camrigs'`` (the synthetic
        ground-truth module's ``camrigs.thesis_layout``, seeded) or ``'wide'`` (>= 40 deg FOV).
    preset : str, optional — build the subject with ``subject.make_subject(generic, preset)``
        (e.g. ``'big_man'``) instead of :func:`make_subject_rig`.
    cameras : dict view -> Camera, optional, overrides the layout.

    Returns
    -------
    :class:`Truth`
    """
    g = load_sample_rig() if generic is None else generic
    if preset is not None:
        from .subject import make_subject

        subj, _ = make_subject(g, preset, seed=seed)
    else:
        subj = make_subject_rig(g)
    pose = stance_pose(subj, arm_deg, step)
    R0 = axis_angle([0, 0, 1], np.radians(yaw_deg))
    M = np.eye(4)
    M[:3, :3] = R0
    M[:3, 3] = location
    verts = skin(subj, pose, root_offset=None) @ R0.T + np.asarray(location)
    heads, tails = posed_joints(subj, pose)
    heads, tails = heads @ R0.T + location, tails @ R0.T + location
    names = list(g.landmarks)
    lm_idx = np.array([g.landmarks[n] for n in names])
    P = verts[lm_idx]
    target = P.mean(0)
    height = float(verts[:, 2].max() - verts[:, 2].min())
    if cameras is None:
        if layout == "camrigs":
            from .camrigs import thesis_layout

            cameras = {c.name: c for c in thesis_layout(subject_height=height, seed=seed, center=target)}
        elif layout == "thesis":
            cameras = thesis_cameras(target, height)
        else:
            cameras = wide_cameras(target, subject_height=height)
    rng = np.random.default_rng(seed)
    obs, clean = {}, {}
    for vn, cam in cameras.items():
        uv = cam.project(P)
        vis = visible(verts, g.faces, cam.center, P, lm_idx) & cam.in_image(uv, margin=1.0)
        noise = rng.normal(0.0, sigma, uv.shape) if sigma > 0 else np.zeros_like(uv)
        sel = np.flatnonzero(vis)
        clean[vn] = ([names[i] for i in sel], uv[sel])
        w, h = cam.size   # a click cannot leave the photo
        obs[vn] = ([names[i] for i in sel], np.clip(uv[sel] + noise[sel], [-0.5, -0.5], [w - 0.5, h - 0.5]))
    return Truth(generic=g, subject=subj, pose=pose, verts=verts, heads=heads, tails=tails,
                 points={n: P[i] for i, n in enumerate(names)}, cameras=cameras, observations=obs, clean=clean)
