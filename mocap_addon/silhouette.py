"""Model silhouettes by object-space tracing (thesis 5.2).

For one calibrated camera, :func:`model_silhouette` returns the ordered outer silhouette of a closed
triangle mesh as a 2D polyline in which every point knows where it lies on the surface:

1. **Contour edges** (5.2.1 step 1): every edge between a front- and a back-facing triangle with
   respect to the camera centre (the XOR of the two faces' facing bits), plus boundary edges of an
   open mesh. Vectorised over all edges.
2. **Projected-edge intersections** (5.2.2): all crossings between projected contour edges are found
   at once with a uniform 2D bucket grid (the thesis's "2D bucket array"); each crossing gives two 3D
   points, one on each edge, by eq. (5.4) (:func:`edge_point_at_pixel`). Edges are split there.
3. **Tracing** (5.2.1 steps 2-5): the split edges form a planar graph. Starting at the contour vertex
   with the extreme image y, the tracer walks the outer face: at each node it leaves along the edge
   making the smallest angle with the reference vector (the edge it arrived on), i.e. the angular
   "next" of a half-edge structure. The half-edge "next" table is built vectorised (sort by origin
   and angle); the walk itself is a loop over the silhouette's own points only.

Orientation: the returned curve runs counter-clockwise *as seen on the screen* (x right, y down),
i.e. :func:`signed_area` of it is negative. Image curves (:mod:`.segment`) use the same rule.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MocapError


# ---------------------------------------------------------------------- topology
@dataclass
class MeshTopology:
    """Edge structure of a triangle mesh (computed once per face array).

    Attributes
    ----------
    faces : (F, 3) int triangles.
    edges : (E, 2) int64 vertex pairs, ``edges[:, 0] < edges[:, 1]``.
    edge_faces : (E, 2) int64 the two faces of each edge; ``edge_faces[:, 1] == -1`` on a boundary.
    """

    faces: np.ndarray
    edges: np.ndarray
    edge_faces: np.ndarray

    @classmethod
    def from_faces(cls, faces) -> "MeshTopology":
        faces = np.asarray(faces, dtype=np.int64)
        F = len(faces)
        he = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        fid = np.tile(np.arange(F), 3)
        key = np.sort(he, axis=1)
        nv = int(faces.max()) + 1
        code = key[:, 0] * nv + key[:, 1]
        order = np.argsort(code, kind="stable")
        code_s = code[order]
        start = np.flatnonzero(np.r_[True, code_s[1:] != code_s[:-1]])
        counts = np.diff(np.r_[start, len(code_s)])
        if np.any(counts > 2):
            raise MocapError(f"mesh is not manifold: {int(np.sum(counts > 2))} edges have more than two faces; "
                             "silhouette tracing needs a manifold triangle mesh")
        edges = key[order[start]]
        ef = np.full((len(start), 2), -1, dtype=np.int64)
        ef[:, 0] = fid[order[start]]
        two = counts == 2
        ef[two, 1] = fid[order[start[two] + 1]]
        return cls(faces=faces, edges=edges, edge_faces=ef)


_TOPO_CACHE: dict = {}


def topology(faces) -> MeshTopology:
    """Cached :class:`MeshTopology` for a face array (keyed by identity and shape)."""
    key = (id(faces), np.shape(faces))
    topo = _TOPO_CACHE.get(key)
    if topo is None or topo.faces.shape != np.shape(faces) or not np.array_equal(topo.faces[:4], np.asarray(faces)[:4]):
        topo = MeshTopology.from_faces(faces)
        if len(_TOPO_CACHE) > 8:
            _TOPO_CACHE.clear()
        _TOPO_CACHE[key] = topo
    return topo


def front_facing(verts, faces, center) -> np.ndarray:
    """(F,) bool: triangle faces the camera centre (outward normal by the right-hand rule)."""
    v0 = verts[faces[:, 0]]
    n = np.cross(verts[faces[:, 1]] - v0, verts[faces[:, 2]] - v0)
    return np.einsum("ij,ij->i", n, np.asarray(center, float)[None, :] - v0) > 0


def contour_edges(verts, topo: MeshTopology, center) -> np.ndarray:
    """Indices into ``topo.edges`` of the contour edges seen from ``center`` (5.2.1 step 1).

    An edge is a contour edge when exactly one of its two faces is front-facing (XOR of the facing
    bits), or when it is a boundary edge.
    """
    ff = front_facing(verts, topo.faces, center)
    ef = topo.edge_faces
    boundary = ef[:, 1] < 0
    xor = ff[ef[:, 0]] != ff[np.where(boundary, ef[:, 0], ef[:, 1])]
    return np.flatnonzero(xor | boundary)


def edge_point_at_pixel(W1, W2, uv, camera):
    """3D points on edges ``W1 -> W2`` that project onto pixels ``uv`` (eq. 5.2-5.4).

    Parameters
    ----------
    W1, W2 : (N, 3) float64 edge end points (world, metres).
    uv : (N, 2) float64 pixels on the projections of the edges.
    camera : Camera

    Returns
    -------
    lam : (N,) float64 the edge parameter, ``W = W1 + lam (W2 - W1)``.
    W : (N, 3) float64 the 3D points.
    """
    W1 = np.asarray(W1, float)
    W2 = np.asarray(W2, float)
    x = np.linalg.solve(camera.K, np.c_[uv, np.ones(len(uv))].T).T  # normalised image coordinates
    r1, r2, r3 = camera.R
    a = W1 - camera.center
    d = W2 - W1
    # eq. (5.4) from the u row and from the v row; use the better-conditioned one per point
    nu = (r1[None] - x[:, :1] * r3[None])
    nv = (r2[None] - x[:, 1:2] * r3[None])
    den_u = np.einsum("ij,ij->i", nu, d)
    den_v = np.einsum("ij,ij->i", nv, d)
    use_u = np.abs(den_u) >= np.abs(den_v)
    num = np.where(use_u, np.einsum("ij,ij->i", nu, a), np.einsum("ij,ij->i", nv, a))
    den = np.where(use_u, den_u, den_v)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(np.abs(den) > 1e-300, -num / den, 0.0)
    lam = np.clip(lam, 0.0, 1.0)
    return lam, W1 + lam[:, None] * d


def signed_area(uv) -> float:
    """Shoelace area of a closed polyline in pixel coordinates (negative = counter-clockwise on screen)."""
    uv = np.asarray(uv, float)
    x, y = uv[:, 0], uv[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


# ---------------------------------------------------------------------- result
@dataclass
class ModelSilhouette:
    """The outer silhouette of a mesh in one view, ordered counter-clockwise on the screen.

    Attributes
    ----------
    uv : (N, 2) float64 pixels.
    X : (N, 3) float64 the 3D point on the surface behind each pixel (world, metres).
    vertex : (N,) int64 mesh vertex of the point, -1 for points created at edge crossings.
    edge : (N, 2) int64 the mesh edge (vertex ids) the point lies on.
    lam : (N,) float64 position along ``edge`` (``X = V[e0] + lam (V[e1] - V[e0])``).
    part : (N,) int64 body part id (index into :data:`mocap_addon.rig.PARTS`), -1 if no parts given.
    crossing : (N,) bool point created at a projected-edge intersection (5.2.2); such points come in
        pairs with the same ``uv``: the end of the incoming edge and the start of the outgoing one.
    depth : (N,) float64 camera-frame depth of ``X``.
    view : str camera name.
    n_contour_edges, n_crossings : int statistics of the tracing.
    """

    uv: np.ndarray
    X: np.ndarray
    vertex: np.ndarray
    edge: np.ndarray
    lam: np.ndarray
    part: np.ndarray
    crossing: np.ndarray
    depth: np.ndarray
    view: str = ""
    n_contour_edges: int = 0
    n_crossings: int = 0

    def __len__(self):
        return len(self.uv)

    @property
    def mean_spacing(self) -> float:
        """Mean distance between consecutive points (pixels)."""
        d = np.linalg.norm(np.diff(np.vstack([self.uv, self.uv[:1]]), axis=0), axis=1)
        return float(d[d > 0].mean()) if np.any(d > 0) else 0.0


# ---------------------------------------------------------------------- crossings
def _segment_crossings(p0, p1, share_tol=0):
    """All proper crossings between 2D segments ``p0[i] -> p1[i]`` via a bucket grid.

    Returns
    -------
    i, j : (K,) int segment indices (i < j); t, s : (K,) params along segment i and j.
    """
    n = len(p0)
    if n < 2:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros(0), np.zeros(0)
    lo = np.minimum(p0, p1)
    hi = np.maximum(p0, p1)
    ext = hi - lo
    cell = max(float(np.median(np.max(ext, axis=1))) * 2.0, 1e-6)
    c_lo = np.floor(lo / cell).astype(np.int64)
    c_hi = np.floor(hi / cell).astype(np.int64)
    span = c_hi - c_lo + 1
    cnt = span[:, 0] * span[:, 1]
    seg = np.repeat(np.arange(n), cnt)
    k = np.arange(len(seg)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    sx = span[seg, 0]
    cx = c_lo[seg, 0] + k % sx
    cy = c_lo[seg, 1] + k // sx
    ncx = int(cx.max() - cx.min() + 1)
    code = (cy - cy.min()) * ncx + (cx - cx.min())
    order = np.argsort(code, kind="stable")
    code = code[order]
    seg = seg[order]
    start = np.flatnonzero(np.r_[True, code[1:] != code[:-1]])
    gend = np.r_[start[1:], len(code)]
    grp = np.repeat(np.arange(len(start)), np.diff(np.r_[start, len(code)]))
    # pair each entry with every later entry of its cell
    m = gend[grp] - np.arange(len(code)) - 1
    a = np.repeat(np.arange(len(code)), m)
    b = a + 1 + (np.arange(len(a)) - np.repeat(np.cumsum(m) - m, m))
    i = seg[a]
    j = seg[b]
    lo_ij, hi_ij = np.minimum(i, j), np.maximum(i, j)
    pair = np.unique(lo_ij * n + hi_ij)
    i, j = pair // n, pair % n
    # bounding-box reject, then orientation test for a proper crossing
    ok = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    i, j = i[ok], j[ok]
    r = p1[i] - p0[i]
    s_ = p1[j] - p0[j]
    qp = p0[j] - p0[i]
    den = r[:, 0] * s_[:, 1] - r[:, 1] * s_[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[:, 0] * s_[:, 1] - qp[:, 1] * s_[:, 0]) / den
        u = (qp[:, 0] * r[:, 1] - qp[:, 1] * r[:, 0]) / den
    eps = 1e-9
    ok = (np.abs(den) > 1e-12) & (t > eps) & (t < 1 - eps) & (u > eps) & (u < 1 - eps)
    return i[ok], j[ok], t[ok], u[ok]


# ---------------------------------------------------------------------- tracing
def model_silhouette(verts, faces, camera, parts=None, topo: MeshTopology | None = None) -> ModelSilhouette:
    """Trace the outer silhouette of a closed mesh in one camera (thesis 5.2).

    Parameters
    ----------
    verts : (V, 3) float64 world vertex positions (metres).
    faces : (F, 3) int triangles, consistently oriented.
    camera : Camera (OpenCV convention; the whole mesh in front of it).
    parts : (V,) int, optional body part per vertex (``Rig.vertex_parts()``).
    topo : MeshTopology, optional (cached from ``faces`` otherwise).

    Returns
    -------
    ModelSilhouette, counter-clockwise on the screen.
    """
    verts = np.asarray(verts, dtype=np.float64)
    topo = topo or topology(faces)
    C = camera.center
    ce = contour_edges(verts, topo, C)
    if len(ce) < 3:
        raise MocapError(f"view {camera.name!r}: the model has no silhouette in this camera")
    E = topo.edges[ce]                                  # (n, 2) vertex ids
    cv, inv = np.unique(E.ravel(), return_inverse=True)  # contour vertices
    ends = inv.reshape(-1, 2)
    uv_v, z_v = camera.project(verts[cv], with_depth=True)
    if np.any(z_v <= 0):
        raise MocapError(f"view {camera.name!r}: part of the model is behind the camera")
    nv, n = len(cv), len(E)
    p0, p1 = uv_v[ends[:, 0]], uv_v[ends[:, 1]]
    ci, cj, ct, cs = _segment_crossings(p0, p1)
    share = (ends[ci, 0] == ends[cj, 0]) | (ends[ci, 0] == ends[cj, 1]) | \
            (ends[ci, 1] == ends[cj, 0]) | (ends[ci, 1] == ends[cj, 1])
    ci, cj, ct, cs = ci[~share], cj[~share], ct[~share], cs[~share]
    nc = len(ci)
    uv_c = p0[ci] + ct[:, None] * (p1[ci] - p0[ci])
    # nodes: contour vertices 0..nv-1, crossings nv..nv+nc-1; points along each edge sorted by param
    node_uv = np.vstack([uv_v, uv_c])
    pe = np.concatenate([np.arange(n), np.arange(n), ci, cj])
    pt = np.concatenate([np.zeros(n), np.ones(n), ct, cs])
    pn = np.concatenate([ends[:, 0], ends[:, 1], nv + np.arange(nc), nv + np.arange(nc)])
    o = np.lexsort((pt, pe))
    pe, pt, pn = pe[o], pt[o], pn[o]
    same = pe[1:] == pe[:-1]
    sa, sb = pn[:-1][same], pn[1:][same]                # sub-edges node -> node
    s_edge, s_ta, s_tb = pe[:-1][same], pt[:-1][same], pt[1:][same]
    ns = len(sa)
    # half-edges 2k: sa->sb, 2k+1: sb->sa
    h_org = np.empty(2 * ns, np.int64)
    h_dst = np.empty(2 * ns, np.int64)
    h_org[0::2], h_org[1::2] = sa, sb
    h_dst[0::2], h_dst[1::2] = sb, sa
    dvec = node_uv[h_dst] - node_uv[h_org]
    ang = np.arctan2(dvec[:, 1], dvec[:, 0])
    order = np.lexsort((ang, h_org))
    pos = np.empty_like(order)
    pos[order] = np.arange(len(order))
    org_sorted = h_org[order]
    gstart = np.searchsorted(org_sorted, np.arange(nv + nc), side="left")
    gcount = np.searchsorted(org_sorted, np.arange(nv + nc), side="right") - gstart
    # next(h): at the head v of h, the half-edge after twin(h) in angular order around v
    tw = np.arange(2 * ns) ^ 1
    v = h_dst
    k = pos[tw] - gstart[v]
    nxt = order[gstart[v] + (k + 1) % np.maximum(gcount[v], 1)]
    start_node = int(np.argmax(uv_v[:, 1]))
    outs = order[gstart[start_node]:gstart[start_node] + gcount[start_node]]
    best, best_area = None, -1.0
    tl = nxt.tolist()
    for h0 in outs.tolist():   # one of the faces at the extreme node is the outer face: the largest
        cyc = [h0]
        h = tl[h0]
        while h != h0 and len(cyc) <= 2 * ns:
            cyc.append(h)
            h = tl[h]
        if h != h0:
            continue
        a = abs(signed_area(node_uv[h_org[cyc]]))
        if a > best_area:
            best, best_area = np.asarray(cyc), a
    if best is None:
        raise MocapError(f"view {camera.name!r}: silhouette tracing did not close")
    cyc = best
    if signed_area(node_uv[h_org[cyc]]) > 0:  # make it counter-clockwise on screen
        cyc = np.roll((cyc ^ 1)[::-1], 1)
    # emit points: origin of each half-edge; crossings give two points (incoming edge, outgoing edge)
    sub = cyc >> 1
    fwd = (cyc & 1) == 0
    out_edge = s_edge[sub]
    out_t = np.where(fwd, s_ta[sub], s_tb[sub])
    in_edge = np.roll(out_edge, 1)
    prev_sub = np.roll(sub, 1)
    prev_fwd = np.roll(fwd, 1)
    in_t = np.where(prev_fwd, s_tb[prev_sub], s_ta[prev_sub])
    org = h_org[cyc]
    is_c = org >= nv
    m = len(cyc)
    rep = np.where(is_c, 2, 1)
    idx = np.repeat(np.arange(m), rep)
    second = np.r_[False, idx[1:] == idx[:-1]]
    edge_id = np.where(is_c[idx] & ~second, in_edge[idx], out_edge[idx])
    t2d = np.where(is_c[idx] & ~second, in_t[idx], out_t[idx])
    uv = node_uv[org[idx]]
    crossing = is_c[idx]
    evid = E[edge_id]
    W1, W2 = verts[evid[:, 0]], verts[evid[:, 1]]
    lam = np.where(t2d >= 1.0, 1.0, 0.0)
    X = np.where((t2d >= 1.0)[:, None], W2, W1)
    if np.any(crossing):
        lc, Xc = edge_point_at_pixel(W1[crossing], W2[crossing], uv[crossing], camera)
        lam[crossing] = lc
        X[crossing] = Xc
    vertex = np.where(crossing, -1, np.where(lam >= 1.0, evid[:, 1], evid[:, 0]))
    if parts is not None:
        parts = np.asarray(parts)
        part = np.where(lam < 0.5, parts[evid[:, 0]], parts[evid[:, 1]])
    else:
        part = np.full(len(uv), -1, np.int64)
    depth = camera.to_camera(X)[:, 2]
    return ModelSilhouette(uv=uv, X=X, vertex=vertex.astype(np.int64), edge=evid.astype(np.int64), lam=lam,
                           part=part.astype(np.int64), crossing=crossing, depth=depth, view=camera.name,
                           n_contour_edges=n, n_crossings=nc)


def rasterize(verts, faces, camera, supersample=1, only_front=True) -> np.ndarray:
    """Coverage mask of a mesh in a camera: (H, W) uint8, 255 inside (area-averaged when supersampled).

    A (sub-)pixel is inside when its centre is inside a projected triangle (edge functions, vectorised
    over triangles and the pixels of their bounding boxes), so the mask is unbiased: the 0.5 level of
    the coverage lies on the projected outline. With ``supersample = s > 1`` the test runs on an
    ``s``-times finer grid and is box-filtered down (an anti-aliased coverage mask).
    """
    w, h = camera.size
    s = int(supersample)
    verts = np.asarray(verts, float)
    faces = np.asarray(faces)
    if only_front:
        faces = faces[front_facing(verts, faces, camera.center)]
    uv = camera.project(verts)
    q = s * (uv + 0.5) - 0.5            # pixel-centre coordinates on the fine grid
    W_, H_ = w * s, h * s
    img = np.zeros(H_ * W_, bool)
    tri = q[faces]                       # (T, 3, 2)
    lo = np.clip(np.ceil(tri.min(axis=1)), 0, [W_ - 1, H_ - 1]).astype(np.int64)
    hi = np.clip(np.floor(tri.max(axis=1)), -1, [W_ - 1, H_ - 1]).astype(np.int64)
    span = np.maximum(hi - lo + 1, 0)
    cnt = span[:, 0] * span[:, 1]
    chunk = 2_000_000
    bounds = np.searchsorted(np.cumsum(cnt), np.arange(chunk, cnt.sum() + chunk, chunk))
    first = 0
    for last in np.unique(np.r_[bounds, len(cnt)]):
        sl = slice(first, min(int(last) + 1, len(cnt)))
        first = sl.stop
        c = cnt[sl]
        if c.sum() == 0:
            continue
        ti = np.repeat(np.arange(sl.start, sl.stop), c)
        k = np.arange(len(ti)) - np.repeat(np.cumsum(c) - c, c)
        px = lo[ti, 0] + k % span[ti, 0]
        py = lo[ti, 1] + k // span[ti, 0]
        a, b, cc = tri[ti, 0], tri[ti, 1], tri[ti, 2]

        def ef(p0, p1):
            return (p1[:, 0] - p0[:, 0]) * (py - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (px - p0[:, 0])

        e0, e1, e2 = ef(a, b), ef(b, cc), ef(cc, a)
        inside = ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))
        img[py[inside] * W_ + px[inside]] = True
    img = img.reshape(H_, W_)
    if s == 1:
        return img.astype(np.uint8) * 255
    return np.round(img.reshape(h, s, w, s).mean(axis=(1, 3)) * 255).astype(np.uint8)


def polygon_mask(uv, size) -> np.ndarray:
    """(H, W) bool: pixel centres inside the closed polygon ``uv (N, 2)`` (even-odd rule)."""
    from matplotlib.path import Path

    w, h = size
    lo = np.clip(np.floor(uv.min(axis=0)).astype(int), 0, [w - 1, h - 1])
    hi = np.clip(np.ceil(uv.max(axis=0)).astype(int), 0, [w - 1, h - 1])
    xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    inside = Path(uv).contains_points(np.c_[xs.ravel(), ys.ravel()])
    out = np.zeros((h, w), bool)
    out[ys.ravel()[inside], xs.ravel()[inside]] = True
    return out
