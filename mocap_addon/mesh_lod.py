"""A coarser triangle set of the puppet for tracking renders (vertex clustering, no new vertices).

At video resolution the MakeHuman hand has thousands of sub-pixel triangles (3,190 of the 4,323
triangles of the sample rig's left arm chain) that cost rasterisation setup but change no pixel
meaningfully. :func:`cluster_faces` merges vertices that share a grid cell *and* a dominant bone onto
one existing vertex of the cell (so its weights, texture coordinates and part stay exact) and keeps
the triangles that remain non-degenerate. Parts listed in ``keep_parts`` are left at full detail.
"""
from __future__ import annotations

import numpy as np


def cluster_faces(verts, faces, dominant, cell, vertex_parts=None, keep_parts=()):
    """Decimated triangle list over the original vertex array.

    Parameters
    ----------
    verts : (V, 3) float rest positions (metres).
    faces : (F, 3) int triangles.
    dominant : (V,) int dominant bone per vertex (clusters never mix bones).
    cell : float or (V,) float grid cell size (metres), per vertex when an array (e.g. coarser on the
        hands); a vertex with cell <= 0 stays at full detail; a scalar <= 0 returns ``faces`` unchanged.
    vertex_parts : (V,) int part per vertex, with ``keep_parts`` (part ids) kept at full detail.

    Returns
    -------
    faces_lod : (F', 3) int64 triangles indexing ``verts`` (each cluster is represented by the vertex
        nearest its centroid).
    """
    faces = np.asarray(faces, dtype=np.int64)
    verts = np.asarray(verts, float)
    V = len(verts)
    cell = np.broadcast_to(np.asarray(cell, float), (V,))
    if not np.any(cell > 0):
        return faces
    safe = np.where(cell > 0, cell, 1.0)
    key = np.floor(verts / safe[:, None]).astype(np.int64)
    keep = np.zeros(V, bool) if vertex_parts is None else np.isin(vertex_parts, list(keep_parts))
    keep |= cell <= 0
    # clusters never mix cell sizes (a hand cell and an arm cell with the same index are different)
    _, cell_id = np.unique(cell, return_inverse=True)
    key = np.c_[key, cell_id.ravel()]
    # kept vertices get a unique key of their own
    ids = np.c_[key, np.asarray(dominant, np.int64), np.where(keep, np.arange(V), -1)]
    _, inv = np.unique(ids, axis=0, return_inverse=True)
    inv = inv.ravel()
    n = inv.max() + 1
    cnt = np.bincount(inv, minlength=n)
    centroid = np.stack([np.bincount(inv, verts[:, i], minlength=n) for i in range(3)], axis=1) / cnt[:, None]
    d = np.linalg.norm(verts - centroid[inv], axis=1)
    order = np.lexsort((d, inv))
    first = np.ones(V, bool)
    first[1:] = inv[order][1:] != inv[order][:-1]
    rep = np.empty(n, np.int64)
    rep[inv[order][first]] = order[first]
    f = rep[inv[faces]]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[ok]
    # drop duplicated triangles (same vertex set)
    _, u = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return f[np.sort(u)]
