"""A coarser triangle set of the puppet for tracking renders (no new vertices).

At video resolution the MakeHuman hand has thousands of sub-pixel triangles (3,194 of the 4,260
triangles of the sample rig's left arm chain) that cost rasterisation setup but change no pixel
meaningfully; on a CPU rasteriser (llvmpipe) the criterion's cost is nearly proportional to the
moving part's triangle count. Both functions return triangles over the *original* vertex array, so
weights, texture coordinates and parts stay exact:

* :func:`cluster_faces` (the renderer's default, ``lod_cell``): vertex clustering on a grid (one
  vertex kept per cell and dominant bone); a cell of 1 cm thins the hand and moves its surface by up
  to 5.3 mm;
* :func:`simplify_faces` (``GPUPartRenderer(lod_px=...)``, optional): quadric-error half-edge
  collapses (Garland & Heckbert 1997) in vectorised rounds, bounded by an RMS surface deviation in
  metres, never across rigid groups (bones that move apart while tracking) and never moving a
  group's border: fewer triangles for a closer surface (README, bench/TRACKING.md for why it is not
  the default).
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


def rigid_groups(dominant, bone_parents, moved_bones, vertex_parts=None) -> np.ndarray:
    """(V,) int group per vertex for :func:`simplify_faces`: the vertex's dominant bone, or for a bone
    that tracking never moves on its own (not in ``moved_bones``: fingers, toes, face bones) its
    nearest moved ancestor, so the hand's many bones simplify as one; split by part when
    ``vertex_parts`` is given.

    ``dominant`` (V,) int; ``bone_parents`` (B,) int, -1 for roots; ``moved_bones``: indices."""
    parents = np.asarray(bone_parents, np.int64)
    moved = np.zeros(len(parents), bool)
    moved[list(moved_bones)] = True
    grp = np.arange(len(parents))
    for b in range(len(parents)):
        a = b
        while a >= 0 and not moved[a]:
            a = parents[a]
        grp[b] = a if a >= 0 else b
    g = grp[np.asarray(dominant, np.int64)]
    if vertex_parts is not None:
        g = g * (int(np.max(vertex_parts)) + 1) + np.asarray(vertex_parts, np.int64)
    return g


def _edges(F, V, counts=False):
    """Unique undirected edges (E, 2) (a < b) of triangles F, with their face counts if asked."""
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    k = e[:, 0] * V + e[:, 1]
    if counts:
        k, c = np.unique(k, return_counts=True)
        return np.c_[k // V, k % V], c
    k = np.unique(k)
    return np.c_[k // V, k % V]


def _normals(P):
    """(n, 3) unnormalised normals of triangles P (n, 3, 3)."""
    a, b = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    return np.c_[a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                 a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]]


def simplify_faces(verts, faces, groups, tol, max_ratio=6.0, max_rounds=200, min_cos=0.2) -> np.ndarray:
    """Triangles of a simplified surface over the original vertices (half-edge collapses).

    Each vertex carries the area-weighted quadric of its triangles' planes; collapsing ``u`` onto a
    neighbour ``v`` costs ``v^T (Q_u + Q_v) v / (A_u + A_v)``, the mean squared distance (m^2) of ``v``
    from the merged vertices' original planes, and is allowed while it is below ``tol^2`` and the sum
    of the squared distances to those planes (unweighted: each plane's own bound) is below
    ``(max_ratio tol)^2``, so a small feature or a crease cannot hide in the mean. Every round
    takes, for each vertex, its cheapest allowed collapse and applies at once those whose source has
    no cheaper-ranked neighbouring source (their triangle fans are disjoint) and a target of its own.
    A collapse may not turn any triangle of the fan by more than ``acos(min_cos)`` or make it
    degenerate; one that would is not tried again until no other collapse is left.

    Parameters
    ----------
    verts : (V, 3) float rest positions (metres).
    faces : (F, 3) int triangles.
    groups : (V,) int: collapses stay inside a group; a vertex with a neighbour of another group, or
        on an open edge, is never moved (so groups keep their exact borders).
    tol : float RMS deviation bound (metres); <= 0 returns ``faces`` unchanged.
    max_ratio : float bound of any one plane's distance, in units of ``tol``.

    Returns
    -------
    (F', 3) int64 triangles indexing ``verts``, in the order of the faces they descend from.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if tol <= 0 or len(faces) == 0:
        return faces
    verts = np.asarray(verts, float)
    groups = np.asarray(groups)
    V = len(verts)
    P = verts[faces]
    n = _normals(P)
    area2 = np.linalg.norm(n, axis=1)
    nz = area2 > 0
    n = np.where(nz[:, None], n / np.where(nz, area2, 1.0)[:, None], 0.0)
    plane = np.c_[n, -np.einsum("ij,ij->i", n, P[:, 0])]
    Qf = np.einsum("fi,fj->fij", plane, plane)
    Q = np.zeros((V, 4, 4))      # area-weighted: the RMS bound
    Qn = np.zeros((V, 4, 4))     # unweighted: no single plane farther than ``max_ratio * tol``
    A = np.zeros(V)
    for j in range(3):
        np.add.at(Q, faces[:, j], Qf * (0.5 * area2)[:, None, None])
        np.add.at(Qn, faces[:, j], Qf)
        np.add.at(A, faces[:, j], 0.5 * area2)
    ue, cnt = _edges(faces, V, counts=True)
    fixed = np.zeros(V, bool)
    fixed[ue[cnt == 1].ravel()] = True
    fixed[ue[groups[ue[:, 0]] != groups[ue[:, 1]]].ravel()] = True
    vh = np.c_[verts, np.ones(V)]
    tol2 = float(tol) ** 2
    blocked = np.zeros(0, np.int64)          # directed edges u * V + v whose collapse flipped a triangle
    F = faces.copy()
    fid = np.arange(len(F))                  # original face of each remaining triangle
    big = np.iinfo(np.int64).max
    retried = False
    for _ in range(max_rounds):
        ue = _edges(F, V)
        d = np.concatenate([ue, ue[:, ::-1]])  # directed candidates u -> v
        d = d[~fixed[d[:, 0]] & (groups[d[:, 0]] == groups[d[:, 1]])]
        if len(blocked):
            d = d[~np.isin(d[:, 0] * V + d[:, 1], blocked)]
        u, v = d[:, 0], d[:, 1]
        cost = np.einsum("ci,cij,cj->c", vh[v], Q[u] + Q[v], vh[v]) / np.maximum(A[u] + A[v], 1e-30)
        worst = np.einsum("ci,cij,cj->c", vh[v], Qn[u] + Qn[v], vh[v])
        ok = (cost <= tol2) & (worst <= tol2 * max_ratio ** 2)
        u, v, cost = u[ok], v[ok], cost[ok]
        if len(u) == 0:
            if len(blocked) and not retried:     # the fans have changed since: try those once more
                blocked, retried = blocked[:0], True
                continue
            break
        o = np.lexsort((cost, u))                       # cheapest collapse per source
        o = o[np.r_[True, u[o][1:] != u[o][:-1]]]
        u, v, cost = u[o], v[o], cost[o]
        # the fan of each source: its triangles, with u replaced by v (those holding v vanish)
        fv = F.ravel()
        order = np.argsort(fv, kind="stable")
        start = np.searchsorted(fv[order], np.arange(V))
        deg = np.bincount(fv, minlength=V)[u]
        cid = np.repeat(np.arange(len(u)), deg)
        off = np.arange(deg.sum()) - np.repeat(np.cumsum(deg) - deg, deg)
        tri = F[order[np.repeat(start[u], deg) + off] // 3]
        keep = ~np.any(tri == v[cid, None], axis=1)
        new = np.where(tri == u[cid, None], v[cid, None], tri)
        n0, n1 = _normals(verts[tri[keep]]), _normals(verts[new[keep]])
        l0, l1 = np.linalg.norm(n0, axis=1), np.linalg.norm(n1, axis=1)
        bad_t = (np.einsum("ij,ij->i", n0, n1) < min_cos * l0 * l1) | (l1 <= 1e-6 * np.maximum(l0, 1e-30))
        bad = np.bincount(cid[keep][bad_t], minlength=len(u)) > 0
        blocked = np.union1d(blocked, u[bad] * V + v[bad])
        u, v, cost = u[~bad], v[~bad], cost[~bad]
        if len(u) == 0:
            continue
        retried = False
        rank = np.empty(len(u), np.int64)
        # ties (flat regions cost 0) broken by a fixed scramble of the vertex index, not the index
        # itself, so that many sources are local minima at once
        rank[np.lexsort(((u * 2654435761) % 4294967296, cost))] = np.arange(len(u))
        rk = np.full(V, big)
        rk[u] = rank
        nmin = np.full(V, big)
        np.minimum.at(nmin, ue[:, 0], rk[ue[:, 1]])
        np.minimum.at(nmin, ue[:, 1], rk[ue[:, 0]])
        idx = np.flatnonzero(rank < nmin[u])            # no adjacent source ranks lower
        idx = idx[np.lexsort((rank[idx], v[idx]))]
        idx = idx[np.r_[True, v[idx][1:] != v[idx][:-1]]]  # one source per target
        us, vs = u[idx], v[idx]
        remap = np.arange(V)
        remap[us] = vs
        Q[vs] += Q[us]
        Qn[vs] += Qn[us]
        A[vs] += A[us]
        fixed[us] = True                                 # gone
        F = remap[F]
        live = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
        F, fid = F[live], fid[live]
    _, first = np.unique(np.sort(F, axis=1), axis=0, return_index=True)
    first = np.sort(first)
    return F[first][np.argsort(fid[first], kind="stable")]
