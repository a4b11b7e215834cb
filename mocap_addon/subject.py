"""Synthetic subjects: a rig of a different shape and size with known skeleton (ground truth).

:func:`make_subject` turns a generic rig (the sample MakeHuman body) into a *subject*:

1. MakeHuman macro shape targets (``rig.sample_targets()``: gender, weight, muscle, height,
   proportions) blended as MakeHuman does; the joints are re-fitted with fixed affine coordinates
   over their neighbouring skin vertices (computed once on the generic rest mesh), so a joint keeps
   its place relative to the surrounding flesh.
2. Non-uniform limb lengths: each bone segment of a role is stretched along its axis by a factor; the
   skin follows with the skin weights (a vertex moves with the clipped axial stretch of each bone it
   is weighted to, and every child bone is translated by its parent's tail displacement).
3. Girth: radial scaling of arm / leg vertices about their role's bone axis by a factor (e.g. 1.2),
   blended by the role's summed skin weight (joints lie on the axes and do not move).
4. Optional clothing offset: displacement along the vertex normals on torso and limbs.
5. Uniform scale to the preset's height, feet on the ground (z = 0).

Every step moves the joints consistently with the skin, so the subject's ``bone_heads / bone_tails``
are the true joint positions.  Deterministic from ``seed`` (small seeded variations of the preset).
"""
from __future__ import annotations

import numpy as np

from .errors import MocapError
from .rig import Rig, sample_targets

PRESETS = {
    "big_man": dict(gender=1.0, muscle=0.35, weight=0.95, height=0.55, proportions=0.5, height_m=1.90,
                    limb_length={"upper_arm": 1.07, "forearm": 1.04, "thigh": 1.03, "shin": 1.05},
                    girth={"upper_arm": 1.20, "forearm": 1.18, "thigh": 1.15, "shin": 1.12},
                    skin_tone=(0.80, 0.60, 0.48)),
    "small_man": dict(gender=1.0, muscle=0.55, weight=0.1, height=0.45, proportions=0.3, height_m=1.62,
                      limb_length={"upper_arm": 0.95, "forearm": 0.94, "thigh": 0.97, "shin": 0.96},
                      girth={"upper_arm": 0.80, "forearm": 0.82, "thigh": 0.85, "shin": 0.88},
                      skin_tone=(0.55, 0.38, 0.27)),
    "average": dict(gender=0.5, muscle=0.5, weight=0.5, height=0.5, proportions=0.0, height_m=1.72,
                    limb_length={}, girth={}, skin_tone=(0.72, 0.53, 0.42)),
    "tall_woman": dict(gender=0.0, muscle=0.5, weight=0.45, height=0.75, proportions=0.6, height_m=1.80,
                       limb_length={"upper_arm": 1.03, "forearm": 1.05, "thigh": 1.04, "shin": 1.02},
                       girth={"upper_arm": 0.88, "forearm": 0.9, "thigh": 1.05, "shin": 0.95},
                       skin_tone=(0.85, 0.68, 0.58)),
}
"""Preset parameters: MakeHuman macros in [0, 1] (0.5 = average; ``proportions`` in [-1, 1]),
``height_m`` final standing height, per-limb length and girth factors, RGB skin tone."""

LIMBS = ("upper_arm", "forearm", "thigh", "shin")
CLOTHED_PARTS = ("torso", "upper_arm", "forearm", "thigh", "shin")


def macro_weights(gender=0.5, muscle=0.5, weight=0.5, height=0.5, proportions=0.0) -> dict:
    """MakeHuman macro-target blend weights.

    Returns
    -------
    dict target-name (as in ``rig.sample_targets()``) -> weight; the average/average universal
    target is the base mesh itself.
    """
    def tri(v, names):  # min / average / max weights for a value in [0, 1]
        lo, hi = max(0.0, (0.5 - v) * 2), max(0.0, (v - 0.5) * 2)
        return {names[0]: lo, names[1]: 1.0 - lo - hi, names[2]: hi}

    g = {"female": 1.0 - gender, "male": gender}
    mus = tri(muscle, ("minmuscle", "averagemuscle", "maxmuscle"))
    wt = tri(weight, ("minweight", "averageweight", "maxweight"))
    out = {}
    for gn, gw in g.items():
        if gw <= 0:
            continue
        for mn, mw in mus.items():
            for wn, ww in wt.items():
                if mn == "averagemuscle" and wn == "averageweight":
                    continue
                if gw * mw * ww > 0:
                    out[f"universal-{gn}-young-{mn}-{wn}"] = gw * mw * ww
        base = f"{gn}-young-averagemuscle-averageweight"
        if height > 0.5:
            out[f"height__{base}-maxheight"] = gw * (height - 0.5) * 2
        elif height < 0.5:
            out[f"height__{base}-minheight"] = gw * (0.5 - height) * 2
        if proportions > 0:
            out[f"proportions__{base}-idealproportions"] = gw * proportions
        elif proportions < 0:
            out[f"proportions__{base}-uncommonproportions"] = -gw * proportions
    return out


def joint_points(rig):
    """Unique joint positions of a rig.

    Returns
    -------
    points : (J, 3) float64; head_idx, tail_idx : (B,) int index of each bone's head / tail.
    """
    P = np.concatenate([rig.bone_heads, rig.bone_tails])
    key = np.round(P / 1e-6).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    B = rig.n_bones
    return P[first], inv[:B], inv[B:]


def affine_coordinates(verts, points, k=48, reg=1e-10):
    """Affine (sum-to-one, minimum-norm) coordinates of ``points`` over their ``k`` nearest vertices.

    ``points[j] == sum_i a[j, i] * verts[idx[j, i]]`` exactly at rest, and the reconstruction follows
    any affine map of the neighbourhood exactly.

    Returns
    -------
    idx : (J, k) int vertex indices; a : (J, k) float64 coefficients.
    """
    from scipy.spatial import cKDTree

    _, idx = cKDTree(verts).query(points, k=k)
    Vn = verts[idx]  # (J, k, 3)
    A = np.concatenate([np.swapaxes(Vn, 1, 2), np.ones((len(points), 1, k))], axis=1)  # (J, 4, k)
    b = np.concatenate([points, np.ones((len(points), 1))], axis=1)  # (J, 4)
    M = A @ np.swapaxes(A, 1, 2) + reg * np.eye(4)
    a = np.einsum("jik,ji->jk", A, np.linalg.solve(M, b[:, :, None])[:, :, 0])
    return idx, a


def _role_factors(rig, table):
    """(B,) per-bone factor from a ``{"upper_arm": f}`` table (both sides) or ``{"upper_arm_l": f}``."""
    fac = np.ones(rig.n_bones)
    for key, f in table.items():
        roles = [key] if key in rig.roles else [f"{key}_l", f"{key}_r"]
        for role in roles:
            if role in rig.roles:
                fac[rig.role_bones(role)] = f
    return fac


def stretch_limbs(rig, factors):
    """Scale bone segments along their axes, skin following the bones via the skin weights.

    Parameters
    ----------
    rig : Rig
    factors : (B,) length factor per bone (1 = unchanged).

    Returns
    -------
    verts (V, 3), heads (B, 3), tails (B, 3) float64.
    """
    H, T = rig.bone_heads, rig.bone_tails
    L = np.linalg.norm(T - H, axis=1)
    Y = (T - H) / L[:, None]
    dh = np.zeros_like(H)
    dt = np.zeros_like(T)

    def field(b, x):  # displacement of points x (N,3) that move with bone b
        t = np.clip((x - H[b]) @ Y[b], 0.0, L[b])
        return dh[b] + (factors[b] - 1.0) * t[:, None] * Y[b]

    for b in range(rig.n_bones):  # parents come before children
        p = rig.bone_parents[b]
        dh[b] = field(p, H[b:b + 1])[0] if p >= 0 else 0.0
        dt[b] = dh[b] + (factors[b] - 1.0) * L[b] * Y[b]
    t = np.clip(np.einsum("vbk,bk->vb", rig.verts[:, None, :] - H[None], Y), 0.0, L[None])  # (V, B)
    disp = rig.weights @ dh + np.einsum("vb,bk->vk", rig.weights * t * (factors - 1.0)[None], Y)
    return rig.verts + disp, H + dh, T + dt


def scale_girth(rig, verts, heads, tails, girth):
    """Radially scale limb vertices about their role's bone axis.

    Parameters
    ----------
    girth : dict limb or role name -> factor (e.g. ``{"upper_arm": 1.2}``).

    Returns
    -------
    (V, 3) float64 vertices.
    """
    out = verts.copy()
    for key, g in girth.items():
        roles = [key] if key in rig.roles else [f"{key}_l", f"{key}_r"]
        for role in roles:
            if role not in rig.roles or g == 1.0:
                continue
            bones = rig.role_bones(role)
            w = rig.weights[:, bones].sum(axis=1)
            sel = w > 1e-4
            a, b = heads[bones[0]], tails[bones[-1]]
            d = b - a
            x = verts[sel]
            t = np.clip((x - a) @ d / (d @ d), 0.0, 1.0)
            perp = x - (a + t[:, None] * d)
            out[sel] += (g - 1.0) * w[sel, None] * perp
    return out


def vertex_normals(verts, faces):
    """(V, 3) unit area-weighted vertex normals."""
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    n = np.zeros_like(verts)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def clothed_weight(rig) -> np.ndarray:
    """(V,) summed skin weight of the bones of clothed parts (torso and limbs; not head/hands/feet)."""
    parts = [rig.bone_parts.get(b, "torso") for b in rig.bone_names]
    sel = [i for i, p in enumerate(parts) if p.rsplit("_", 1)[0] in CLOTHED_PARTS or p in CLOTHED_PARTS]
    return rig.weights[:, sel].sum(axis=1)


def make_subject(rig: Rig, preset="big_man", seed=0, clothing_offset_m=0.0, targets=None, **overrides):
    """A subject rig of a different shape and size, with its true skeleton.

    Parameters
    ----------
    rig : Rig
        Generic rig (e.g. :func:`mocap_addon.rig.load_sample_rig`), rest pose.
    preset : str
        Key of :data:`PRESETS`.
    seed : int
        Seeds small variations (macros +-0.05, limb/girth factors +-1.5 %, height +-1.5 %).
    clothing_offset_m : float
        Normal displacement of torso and limb skin (metres), e.g. 0.01 for loose clothing.
    targets : dict, optional
        Shape targets (default ``sample_targets()``).
    **overrides
        Any preset key (``height_m=1.85``, ``girth={"upper_arm": 1.2}``, ``weight=0.7`` ...);
        ``vary=False`` disables the seeded variation.

    Returns
    -------
    subject : Rig  (same topology, weights, landmarks and roles; new verts, heads, tails, frames)
    info : dict  parameters actually used (JSON-serialisable).
    """
    if preset not in PRESETS:
        raise MocapError(f"unknown subject preset {preset!r}; choose one of {sorted(PRESETS)}")
    vary = overrides.pop("vary", True)
    unknown = set(overrides) - set(PRESETS[preset])
    if unknown:
        raise MocapError(f"unknown subject parameter(s) {sorted(unknown)}; known: {sorted(PRESETS[preset])}")
    p = {k: (dict(v) if isinstance(v, dict) else v) for k, v in PRESETS[preset].items()}
    p.update(overrides)
    rng = np.random.default_rng(seed)
    if vary:
        for k in ("muscle", "weight", "height"):
            p[k] = float(np.clip(p[k] + rng.uniform(-0.05, 0.05), 0.0, 1.0))
        for tab in ("limb_length", "girth"):
            p[tab] = {k: float(v * (1 + rng.uniform(-0.015, 0.015))) for k, v in sorted(p[tab].items())}
        p["height_m"] = float(p["height_m"] * (1 + rng.uniform(-0.015, 0.015)))

    # 1. macro targets, joints re-fitted by affine coordinates over nearby skin
    targets = sample_targets() if targets is None else targets
    mw = macro_weights(p["gender"], p["muscle"], p["weight"], p["height"], p["proportions"])
    verts = rig.verts.copy()
    for name, w in mw.items():
        if name in targets and w:
            idx, off = targets[name]
            verts[idx] += w * off
    J, hi, ti = joint_points(rig)
    nidx, coef = affine_coordinates(rig.verts, J)
    J1 = np.einsum("jk,jkd->jd", coef, verts[nidx])
    stage = rig.copy(verts=verts, bone_heads=J1[hi], bone_tails=J1[ti])

    # 2. limb lengths (exact joints), 3. girth (joints on the axes stay), 4. clothing
    verts, heads, tails = stretch_limbs(stage, _role_factors(stage, p["limb_length"]))
    verts = scale_girth(stage, verts, heads, tails, p["girth"])
    if clothing_offset_m:
        verts = verts + clothing_offset_m * clothed_weight(rig)[:, None] * vertex_normals(verts, rig.faces)

    # 5. height and ground
    z0 = verts[:, 2].min()
    s = p["height_m"] / (verts[:, 2].max() - z0)
    shift = np.array([0.0, 0.0, -z0])
    verts, heads, tails = ((a + shift) * s for a in (verts, heads, tails))
    subj = rig.copy(name=f"{rig.name}_{preset}", verts=verts, bone_heads=heads, bone_tails=tails)
    info = dict(preset=preset, seed=int(seed), clothing_offset_m=float(clothing_offset_m),
                macro={k: float(p[k]) for k in ("gender", "muscle", "weight", "height", "proportions")},
                macro_targets={k: float(v) for k, v in mw.items()},
                limb_length=p["limb_length"], girth=p["girth"], height_m=float(subj.height()),
                scale=float(s), skin_tone=list(p["skin_tone"]))
    return subj, info


def limb_girth(rig, role, verts=None, heads=None, tails=None) -> float:
    """Mean radial distance (m) of a role's dominant vertices from its bone axis (girth measure)."""
    verts = rig.verts if verts is None else verts
    heads = rig.bone_heads if heads is None else heads
    tails = rig.bone_tails if tails is None else tails
    bones = rig.role_bones(role)
    sel = np.isin(rig.dominant_bone(), bones) & (rig.weights[:, bones].sum(1) > 0.95)
    a, b = heads[bones[0]], tails[bones[-1]]
    d = b - a
    x = verts[sel]
    t = np.clip((x - a) @ d / (d @ d), 0.0, 1.0)
    return float(np.linalg.norm(x - (a + t[:, None] * d), axis=1).mean())
