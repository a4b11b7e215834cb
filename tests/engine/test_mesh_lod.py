"""mesh_lod: cluster_faces (per-vertex cells) and simplify_faces (quadric half-edge collapses: deviation
bounds against exact point-triangle distances, flat regions, rigid-group borders, the sample rig)."""
import numpy as np

from mocap_addon.mesh_lod import cluster_faces


def _grid(n=20, step=0.01):
    """A flat (n x n)-vertex grid of 2 (n-1)^2 triangles, 1 cm spacing, x in [0, 0.19] m."""
    x, y = np.meshgrid(np.arange(n) * step, np.arange(n) * step, indexing="ij")
    V = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    F = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return V, F


def test_per_vertex_cells_decimate_only_where_asked():
    V, F = _grid()
    dom = np.zeros(len(V), int)
    left = V[:, 0] < 0.095
    cell = np.where(left, 0.04, 0.0)  # coarse on the left half, full detail on the right half
    out = cluster_faces(V, F, dom, cell)
    uniform = cluster_faces(V, F, dom, 0.04)
    assert len(uniform) < len(out) < len(F)
    # every original right-half triangle (all corners right of the coarse band) survives unchanged
    right = np.all(V[F, 0] > 0.105, axis=1)
    kept = {tuple(sorted(f)) for f in out}
    assert all(tuple(sorted(f)) in kept for f in F[right])
    # the left half lost most of its triangles
    n_left_in = np.count_nonzero(np.all(V[F, 0] < 0.095, axis=1))
    n_left_out = np.count_nonzero(np.all(V[out, 0] < 0.095, axis=1))
    assert n_left_out < 0.5 * n_left_in


def test_scalar_zero_cell_is_identity():
    V, F = _grid(5)
    assert np.array_equal(cluster_faces(V, F, np.zeros(len(V), int), 0.0), F)
    assert np.array_equal(cluster_faces(V, F, np.zeros(len(V), int), np.zeros(len(V))), F)


# ---------------------------------------------------------------- simplify_faces (quadric half-edge collapses)
from mocap_addon.mesh_lod import rigid_groups, simplify_faces  # noqa: E402


def _area_normal(V, F):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return 0.5 * np.linalg.norm(n, axis=1).sum(), n


def _tube(n_around=32, n_along=30, r=0.04, length=0.3):
    """A closed tube (radius r, capped by two fans) along z; outward winding."""
    a = np.arange(n_around) * 2 * np.pi / n_around
    z = np.linspace(0, length, n_along)
    V = np.c_[np.tile(r * np.cos(a), n_along), np.tile(r * np.sin(a), n_along), np.repeat(z, n_around)]
    i = np.arange(n_along * n_around).reshape(n_along, n_around)
    j = np.roll(i, -1, axis=1)
    F = np.r_[np.c_[i[:-1].ravel(), j[:-1].ravel(), j[1:].ravel()], np.c_[i[:-1].ravel(), j[1:].ravel(), i[1:].ravel()]]
    c0, c1 = len(V), len(V) + 1
    V = np.r_[V, [[0, 0, 0], [0, 0, length]]]
    F = np.r_[F, np.c_[np.full(n_around, c0), j[0], i[0]], np.c_[np.full(n_around, c1), i[-1], j[-1]]]
    return V, F


def _point_tri_dist(P, T):
    """(n,) exact distances of points P (n, 3) to triangles T (m, 3, 3) (closest point by the triangle's
    regions, Ericson 2005), minimum over the triangles; brute force in chunks."""
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    out = np.full(len(P), np.inf)
    for i in range(0, len(P), 256):
        p = P[i:i + 256, None, :]
        ab, ac, ap = b - a, c - a, p - a
        d1, d2 = np.einsum("mk,nmk->nm", ab, ap), np.einsum("mk,nmk->nm", ac, ap)
        bp, cp = p - b, p - c
        d3, d4 = np.einsum("mk,nmk->nm", ab, bp), np.einsum("mk,nmk->nm", ac, bp)
        d5, d6 = np.einsum("mk,nmk->nm", ab, cp), np.einsum("mk,nmk->nm", ac, cp)
        va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
        den = np.where(np.abs(va + vb + vc) > 0, va + vb + vc, 1.0)
        v, w = vb / den, vc / den                                   # interior
        # edges and vertices: clamp to the closest feature where the interior solution leaves the face
        eab = np.clip(d1 / np.maximum(d1 - d3, 1e-30), 0, 1)
        eac = np.clip(d2 / np.maximum(d2 - d6, 1e-30), 0, 1)
        ebc = np.clip((d4 - d3) / np.maximum((d4 - d3) + (d5 - d6), 1e-30), 0, 1)
        cands = [a + v[..., None] * ab + w[..., None] * ac, a + eab[..., None] * ab, a + eac[..., None] * ac,
                 b + ebc[..., None] * (c - b)]
        inside = (va >= 0) & (vb >= 0) & (vc >= 0)
        dist = [np.where(inside, np.linalg.norm(cands[0] - p, axis=2), np.inf)]
        dist += [np.linalg.norm(q - p, axis=2) for q in cands[1:]]
        out[i:i + 256] = np.min(np.min(dist, axis=0), axis=1)
    return out


def _max_dev(V, pts, F):
    """Largest distance (m) of the points ``pts`` from the triangles F over V."""
    return _point_tri_dist(pts, V[F]).max()


def test_plane_collapses_to_its_border_with_area_and_orientation_kept():
    V, F = _grid()
    out = simplify_faces(V, F, np.zeros(len(V), int), 1e-4)
    assert len(out) < 0.15 * len(F)
    a0, n0 = _area_normal(V, F)
    a1, n1 = _area_normal(V, out)
    assert np.isclose(a1, a0, rtol=1e-9)                    # no overlap, no hole
    assert np.all(n1[:, 2] * np.sign(n0[0, 2]) > 0)         # winding (culling) unchanged
    border = np.any((V[:, :2] < 1e-9) | (V[:, :2] > 0.19 - 1e-9), axis=1)
    assert set(np.flatnonzero(border)) <= set(out.ravel())  # open edges never move


def test_tube_deviation_bounded_and_count_falls_with_tolerance():
    V, F = _tube()
    g = np.zeros(len(V), int)
    counts = []
    for tol in (0.0005, 0.001, 0.002):
        out = simplify_faces(V, F, g, tol)
        counts.append(len(out))
        # an RMS bound (any one plane within max_ratio = 6 tolerances): at the caps' 90-degree crease
        # the worst original vertex is 3.1 tolerances off at 0.5 mm
        assert _max_dev(V, V, out) < 4 * tol
        _, n = _area_normal(V, out)
        cen = V[out].mean(axis=1)
        radial = np.c_[cen[:, :2], np.zeros(len(cen))]
        side = np.abs(cen[:, 2] - 0.15) < 0.149
        assert np.all(np.einsum("ij,ij->i", n[side], radial[side]) > 0)   # still facing outwards
    assert counts[0] > counts[1] > counts[2]
    assert counts[2] < 0.25 * len(F)
    assert np.array_equal(simplify_faces(V, F, g, 0.0), F)


def test_groups_keep_their_borders():
    V, F = _tube()
    g = (V[:, 2] > 0.15).astype(int)       # two rigid groups meeting at mid-length
    out = simplify_faces(V, F, g, 0.002)
    e = np.sort(np.r_[F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=1)
    border = np.unique(e[g[e[:, 0]] != g[e[:, 1]]])
    assert set(border) <= set(out.ravel())
    assert len(out) < 0.5 * len(F)


def test_rigid_groups_merge_unmoved_bones_into_their_moved_ancestor():
    parents = np.array([-1, 0, 1, 2, 2])   # 0 root, 1 upper arm, 2 hand, 3 and 4 fingers
    dominant = np.array([0, 1, 2, 3, 4, 4])
    g = rigid_groups(dominant, parents, moved_bones=[0, 1, 2])
    assert list(g) == [0, 1, 2, 2, 2, 2]
    parts = np.array([0, 0, 1, 1, 1, 2])
    gp = rigid_groups(dominant, parents, [0, 1, 2], parts)
    assert gp[2] == gp[3] == gp[4] and gp[5] != gp[4]


def test_sample_rig_arm_chain_within_its_tolerance():
    from mocap_addon.rig import PARTS, load_sample_rig

    rig = load_sample_rig()
    vp = rig.vertex_parts()
    g = rigid_groups(rig.dominant_bone(), rig.bone_parents, [b for r in rig.roles for b in rig.role_bones(r)], vp)
    tol = 0.0015
    out = simplify_faces(rig.verts, rig.faces, g, tol)
    arm = [PARTS.index(p) for p in ("upper_arm_l", "forearm_l", "hand_l")]
    n0 = np.count_nonzero(np.isin(vp[rig.faces[:, 0]], arm))
    n1 = np.count_nonzero(np.isin(vp[out[:, 0]], arm))
    assert n1 < 0.3 * n0                   # 4,260 -> 966 triangles
    for p in arm:
        sel = np.flatnonzero(vp == p)
        assert _max_dev(rig.verts, rig.verts[sel], out[vp[out[:, 0]] == p]) < 2 * tol   # 1.82 - 2.46 mm
