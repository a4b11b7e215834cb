"""Mesh quality checks used to judge a refined model: surface distance, self-intersections, inside test.

All vectorised numpy/scipy; no Blender.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def closest_point_on_triangles(p, a, b, c):
    """Closest points on triangles ``(a, b, c)`` to points ``p`` (all (N, 3)) -> (N, 3).

    Vectorised form of Ericson's region test (Real-Time Collision Detection, 5.1.5).
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v = vb / den
        w = vc / den
        out = a + ab * v[:, None] + ac * w[:, None]
        # edge regions
        t_ab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out[m] = a[m] + t_ab[m, None] * ab[m]
        t_ac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out[m] = a[m] + t_ac[m, None] * ac[m]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out[m] = b[m] + t_bc[m, None] * (c[m] - b[m])
    # vertex regions
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    return out


def point_surface_distance(points, verts, faces, k=12):
    """Distance from ``points (N, 3)`` to the surface of the mesh ``(verts, faces)`` -> (N,) metres.

    Exact point-triangle distances to the ``k`` triangles with the nearest centroids (exact for
    meshes whose triangles are small compared with the distances involved).
    """
    points = np.asarray(points, float)
    tri = np.asarray(verts, float)[np.asarray(faces)]
    tree = cKDTree(tri.mean(axis=1))
    _, idx = tree.query(points, k=k)
    P = np.repeat(points, k, axis=0)
    T = tri[idx.ravel()]
    q = closest_point_on_triangles(P, T[:, 0], T[:, 1], T[:, 2])
    d = np.linalg.norm(q - P, axis=1).reshape(len(points), k)
    return d.min(axis=1)


def winding_number(points, verts, faces):
    """Generalised winding number of ``points (N, 3)`` w.r.t. a closed mesh (1 inside, 0 outside)."""
    tri = np.asarray(verts, float)[np.asarray(faces)]
    out = np.zeros(len(points))
    for i, p in enumerate(np.asarray(points, float)):
        a, b, c = tri[:, 0] - p, tri[:, 1] - p, tri[:, 2] - p
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la \
            + np.einsum("ij,ij->i", c, a) * lb
        out[i] = np.sum(np.arctan2(num, den)) / (2 * np.pi)
    return out


def self_intersections(verts, faces, max_pairs=50_000_000):
    """Pairs of non-adjacent triangles that intersect: (K, 2) int face indices.

    Broad phase: triangles' bounding boxes hashed into a uniform 3D grid (cell = twice the median
    box size), pairs sharing a cell with overlapping boxes; narrow phase: an edge of one triangle
    pierces the other (segment-triangle test, both ways). Triangles sharing a vertex are skipped.
    """
    V = np.asarray(verts, float)
    F = np.asarray(faces)
    tri = V[F]
    lo = tri.min(axis=1)
    hi = tri.max(axis=1)
    cell = 2.0 * float(np.median(np.max(hi - lo, axis=1)))
    c_lo = np.floor(lo / cell).astype(np.int64)
    c_hi = np.floor(hi / cell).astype(np.int64)
    span = c_hi - c_lo + 1
    cnt = span.prod(axis=1)
    t = np.repeat(np.arange(len(F)), cnt)
    k = np.arange(len(t)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    sx, sy = span[t, 0], span[t, 1]
    cx = c_lo[t, 0] + k % sx
    cy = c_lo[t, 1] + (k // sx) % sy
    cz = c_lo[t, 2] + k // (sx * sy)
    cx, cy, cz = cx - cx.min(), cy - cy.min(), cz - cz.min()
    code = (cz * (cy.max() + 1) + cy) * (cx.max() + 1) + cx
    o = np.argsort(code, kind="stable")
    code, t = code[o], t[o]
    start = np.flatnonzero(np.r_[True, code[1:] != code[:-1]])
    gend = np.r_[start[1:], len(code)]
    grp = np.repeat(np.arange(len(start)), np.diff(np.r_[start, len(code)]))
    m = gend[grp] - np.arange(len(code)) - 1
    if m.sum() > max_pairs:
        raise MemoryError("too many candidate pairs")
    a = np.repeat(np.arange(len(code)), m)
    b = a + 1 + (np.arange(len(a)) - np.repeat(np.cumsum(m) - m, m))
    i, j = np.minimum(t[a], t[b]), np.maximum(t[a], t[b])
    n = len(F)
    pair = np.unique(i * n + j)
    i, j = pair // n, pair % n
    ok = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    i, j = i[ok], j[ok]
    share = np.zeros(len(i), bool)
    for a_ in range(3):
        for b_ in range(3):
            share |= F[i, a_] == F[j, b_]
    i, j = i[~share], j[~share]
    hit = np.zeros(len(i), bool)
    for (s_, t_) in ((i, j), (j, i)):
        for e0, e1 in ((0, 1), (1, 2), (2, 0)):
            hit |= _segment_hits_triangle(tri[s_, e0], tri[s_, e1], tri[t_])
    return np.c_[i[hit], j[hit]]


def _segment_hits_triangle(p, q, T, eps=1e-12):
    """(N,) bool: segment p->q crosses triangle T (N, 3, 3) (Moller-Trumbore, strict interior)."""
    d = q - p
    e1 = T[:, 1] - T[:, 0]
    e2 = T[:, 2] - T[:, 0]
    h = np.cross(d, e2)
    a = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(a) > eps
    f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
    s = p - T[:, 0]
    u = f * np.einsum("ij,ij->i", s, h)
    qv = np.cross(s, e1)
    v = f * np.einsum("ij,ij->i", d, qv)
    t = f * np.einsum("ij,ij->i", e2, qv)
    return ok & (u > 0) & (v > 0) & (u + v < 1) & (t > 0) & (t < 1)
