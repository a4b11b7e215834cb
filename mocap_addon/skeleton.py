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
    rest = rest_matrices(rig)
    G = np.empty_like(rest)
    inv_rest = np.linalg.inv(rest)
    for b in range(rig.n_bones):  # B ~ 40: the loop is over bones, not vertices
        L = np.eye(4)
        L[:3, :3] = pose[b]
        p = rig.bone_parents[b]
        if p < 0:
            base = rest[b] if root_offset is None else root_offset @ rest[b]
        else:
            base = G[p] @ inv_rest[p] @ rest[b]
        G[b] = base @ L
    return G


def skinning_matrices(rig, pose, root_offset=None) -> np.ndarray:
    """(B, 4, 4) matrices taking rest-pose points to posed points for each bone."""
    G = forward_kinematics(rig, pose, root_offset)
    return G @ np.linalg.inv(rest_matrices(rig))


def skin(rig, pose, verts=None, rigid=False, root_offset=None) -> np.ndarray:
    """Posed vertex positions.

    Parameters
    ----------
    rig : Rig
    pose : (B, 3, 3) local rotations.
    verts : (V, 3) rest positions (default ``rig.verts``).
    rigid : bool — each vertex follows its dominant bone only (the thesis's rigid skinning);
        otherwise linear-blend skinning with ``rig.weights``.

    Returns
    -------
    (V, 3) float64 posed positions.
    """
    S = skinning_matrices(rig, pose, root_offset)
    v = rig.verts if verts is None else verts
    if rigid:
        d = rig.dominant_bone()
        return np.einsum("vij,vj->vi", S[d, :3, :3], v) + S[d, :3, 3]
    W = rig.weights
    # (V,B) x (B,3,4) -> (V,3,4) blended matrices, then apply
    A = np.einsum("vb,bij->vij", W, S[:, :3, :])
    return np.einsum("vij,vj->vi", A[:, :, :3], v) + A[:, :, 3]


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
