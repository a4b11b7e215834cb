"""Forward kinematics and skinning on a :class:`~mocap_addon.rig.Rig`.

A *pose* is ``(B, 3, 3)`` float64 local rotations, one per bone, expressed in the bone's own rest
frame — exactly Blender's ``pose_bone.rotation_*`` semantics (``matrix_basis``), so a pose computed
here keys onto the Blender armature unchanged. The identity pose is the rest pose.

World matrix of a posed bone (Blender's rule)::

    G_b = G_parent @ (Rest_parent^-1 @ Rest_b) @ [R_b | 0]

with ``Rest_b = [bone_rest_b | head_b]`` (4x4). The skinning matrix is ``S_b = G_b @ Rest_b^-1``.
"""
from __future__ import annotations

import numpy as np


def rest_matrices(rig) -> np.ndarray:
    """(B, 4, 4) rest bone matrices (frame columns + head translation)."""
    B = rig.n_bones
    M = np.zeros((B, 4, 4))
    M[:, :3, :3] = rig.bone_rest
    M[:, :3, 3] = rig.bone_heads
    M[:, 3, 3] = 1.0
    return M


def _rest_cache(rig):
    """(rest (B,4,4), offsets (B,4,4)) cached on the rig: offsets = Rest_parent^-1 @ Rest_b (roots: Rest_b).

    The cache is keyed by the identity of the rest arrays, so a rig whose geometry is replaced
    (``Rig.copy``) gets fresh matrices. Do not edit ``bone_heads``/``bone_rest`` in place; copy the rig.
    """
    key = (id(rig.bone_rest), id(rig.bone_heads))
    c = getattr(rig, "_fk_cache", None)
    if c is not None and c[0] == key:
        return c[1], c[2]
    rest = rest_matrices(rig)
    inv = np.linalg.inv(rest)
    off = rest.copy()
    par = np.asarray(rig.bone_parents)
    has = par >= 0
    off[has] = inv[par[has]] @ rest[has]
    try:
        rig._fk_cache = (key, rest, off)
    except AttributeError:
        pass
    return rest, off


def identity_pose(rig) -> np.ndarray:
    """(B, 3, 3) identity local rotations."""
    return np.repeat(np.eye(3)[None], rig.n_bones, axis=0)


def forward_kinematics(rig, pose, root_offset=None) -> np.ndarray:
    """Posed world bone matrices.

    Parameters
    ----------
    rig : Rig
    pose : (B, 3, 3) local rotations (bone rest frames).
    root_offset : (4, 4) optional world transform applied to root bones (root motion).

    Returns
    -------
    G : (B, 4, 4) posed bone matrices in world coordinates.
    """
    rest, off = _rest_cache(rig)
    L = np.zeros_like(rest)
    L[:, :3, :3] = pose
    L[:, 3, 3] = 1.0
    local = off @ L  # (B,4,4): parent-relative posed transforms
    G = np.empty_like(rest)
    parents = rig.bone_parents
    for b in range(rig.n_bones):  # B ~ 40: the loop is over bones, not vertices
        p = parents[b]
        if p < 0:
            G[b] = local[b] if root_offset is None else root_offset @ local[b]
        else:
            G[b] = G[p] @ local[b]
    return G


def skinning_matrices(rig, pose, root_offset=None) -> np.ndarray:
    """(B, 4, 4) matrices taking rest-pose points to posed points for each bone."""
    G = forward_kinematics(rig, pose, root_offset)
    rest, _ = _rest_cache(rig)
    return G @ _inv_rest(rig, rest)


def _inv_rest(rig, rest):
    c = getattr(rig, "_inv_rest_cache", None)
    if c is not None and c[0] is rest:
        return c[1]
    inv = np.linalg.inv(rest)
    try:
        rig._inv_rest_cache = (rest, inv)
    except AttributeError:
        pass
    return inv


def skin(rig, pose, verts=None, rigid=False, root_offset=None, ids=None, S=None) -> np.ndarray:
    """Posed vertex positions.

    Parameters
    ----------
    rig : Rig
    pose : (B, 3, 3) local rotations.
    verts : (V, 3) rest positions (default ``rig.verts``, or its rows ``ids``).
    rigid : bool — each vertex follows its dominant bone only (the thesis's rigid skinning);
        otherwise linear-blend skinning with ``rig.weights``.
    ids : (n,) int, optional — pose only these vertices of the rig (their weights and dominant bones).
    S : (B, 4, 4) optional — ``skinning_matrices(rig, pose, root_offset)`` when the caller has them.

    Returns
    -------
    (V, 3) float64 posed positions (``(n, 3)`` with ``ids``).
    """
    S = skinning_matrices(rig, pose, root_offset) if S is None else S
    v = (rig.verts if ids is None else rig.verts[ids]) if verts is None else verts
    if rigid:
        d = rig.dominant_bone() if ids is None else rig.dominant_bone()[ids]
        return np.einsum("vij,vj->vi", S[d, :3, :3], v) + S[d, :3, 3]
    # (V, B) x (B, 12) -> (V, 3, 4) blended matrices (one BLAS product: ~6x faster than the einsum),
    # then applied to each vertex
    B = S.shape[0]
    W = rig.weights if ids is None else rig.weights[ids]
    A = (W @ S[:, :3, :].reshape(B, 12)).reshape(-1, 3, 4)
    return (A[:, :, :3] @ v[:, :, None])[..., 0] + A[:, :, 3]


def posed_joints(rig, pose, root_offset=None):
    """Posed bone heads and tails ``((B, 3), (B, 3))``."""
    G = forward_kinematics(rig, pose, root_offset)
    length = np.linalg.norm(rig.bone_tails - rig.bone_heads, axis=1)
    heads = G[:, :3, 3]
    tails = heads + G[:, :3, 1] * length[:, None]
    return heads, tails


def axis_angle(axis, angle) -> np.ndarray:
    """(3, 3) rotation of ``angle`` radians about unit ``axis``."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def world_to_local_rotation(rig, pose, b, R_world) -> np.ndarray:
    """Local rotation of bone ``b`` that makes its posed frame equal ``R_world @ rest frame`` ...

    More precisely: given a desired world-space rotation ``R_world`` (3, 3) applied to bone ``b``
    on top of its parent's current pose, return the (3, 3) local rotation to store in ``pose[b]``.
    """
    G = forward_kinematics(rig, pose)
    p = rig.bone_parents[b]
    rest = rig.bone_rest
    if p < 0:
        Pw = rest[b]
    else:
        Pw = G[p, :3, :3] @ rest[p].T @ rest[b]
    # posed frame F = Pw @ L ; desired F = R_world @ Pw  ->  L = Pw^T R_world Pw
    return Pw.T @ R_world @ Pw
