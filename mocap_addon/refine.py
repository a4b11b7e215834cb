"""Refinement of the intermediate model against the image silhouettes (thesis 6.3).

Per round:

1. trace the model silhouette in every view (:func:`.silhouette.model_silhouette`) and match it to
   the image silhouette (:func:`.curves.match_silhouettes`); keep reliable matches on mesh vertices;
2. turn every 2D match into a **3D deformation vector by the ray geometry of 6.3.1**: with ``C`` the
   camera centre, ``W_m`` the model silhouette point and ``p_i`` the image point,
   ``cos(alpha) = p_m . p_i`` (unit rays), ``d_i = d_m cos(alpha)``, ``W_i = C + d_i p_i`` — the
   foot of the perpendicular from ``W_m`` on the image ray; the vector is ``W_i - W_m``. Vertices on
   the silhouette of several views (frontier points) get the average of their vectors;
3. **greedy selection** (6.3.2): the landmark vertices are RBF centres with zero vectors; then the
   correspondence with the largest current error is added as a centre, the RBF is updated and the
   silhouette points are re-deformed, until the mean error is below ``tol_px`` or stops changing
   (relative change below ``stall_rel`` over ``stall_window`` iterations), or ``max_iterations``.
   The RBF (phi(r) = r with an affine term, as in chapter 4) **grows incrementally**
   (:class:`IncrementalRBF`: bordered-inverse update, O(n^2) per new centre, and an O(Q n) update
   of the field at the Q silhouette points — nothing is re-solved from scratch);
4. the final field deforms the whole skin **and the skeleton** (6.3.3: heads and tails of all bones).

Beyond the thesis (each switchable in :class:`RefineParams`):

* rounds repeat with the refined mesh (its silhouette generators move over the surface as it
  changes); the thesis runs one round;
* a radial limb-girth prior (:func:`limb_radial_prior`) completes the fronts and backs of limbs
  that never reach the outer silhouette, with the landmarks pinned (:func:`pin_to_zero`);
* a visual-hull check drops correspondences whose 3D target leaves another view's silhouette
  (segmentation leaks), and image points the sub-pixel step could not locate are not matched;
* :func:`untangle` damps the displacement locally where it created self-intersections.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .curves import CurveMatch, curve_distance, match_silhouettes
from .errors import MocapError
from .silhouette import ModelSilhouette, model_silhouette, topology


# ---------------------------------------------------------------------- incremental RBF
class IncrementalRBF:
    """3D displacement field ``f(x) = a0 + A x + sum_j w_j |x - c_j|`` grown one centre at a time.

    The interpolation system is the saddle matrix ``M = [[0, P^T], [P, Phi]]`` (unknowns: the 4
    affine coefficients, then one weight per centre; ``P_j = [1, c_j]``, ``Phi_ij = |c_i - c_j|``).
    Its inverse is kept and grown by the bordered (Schur complement) update when a centre is
    appended, so adding the n-th centre costs O(n^2), and the field at ``Q`` fixed evaluation points
    is updated in O(Q n).

    Parameters
    ----------
    centres : (n0, 3) float64 initial centres (at least 4, not coplanar).
    values : (n0, 3) float64 displacements at them.
    eval_points : (Q, 3) float64, optional points where :meth:`field` is kept current.
    capacity : int, optional maximum number of centres (grows automatically).
    """

    def __init__(self, centres, values, eval_points=None, capacity=256):
        C = np.asarray(centres, float).reshape(-1, 3)
        Y = np.asarray(values, float).reshape(-1, 3)
        n0 = len(C)
        if n0 < 4:
            raise MocapError("the deformation needs at least 4 fixed centres (landmarks)")
        self._cap = max(int(capacity), n0 + 1)
        self.C = np.zeros((self._cap, 3))
        self.C[:n0] = C
        self.n = n0
        m = 4 + n0
        Mx = np.zeros((m, m))
        P = np.c_[np.ones(n0), C]
        Mx[:4, 4:] = P.T
        Mx[4:, :4] = P
        Mx[4:, 4:] = np.linalg.norm(C[:, None] - C[None], axis=2)
        self.Minv = np.zeros((self._cap + 4, self._cap + 4))
        self.Minv[:m, :m] = np.linalg.inv(Mx)
        self.sol = np.zeros((self._cap + 4, 3))
        self.sol[:m] = self.Minv[:m, :m] @ np.vstack([np.zeros((4, 3)), Y])
        self.X = None
        if eval_points is not None:
            self.X = np.asarray(eval_points, float).reshape(-1, 3)
            self.G = np.zeros((len(self.X), self._cap + 4))
            self.G[:, :m] = self._basis(self.X, C)
            self.F = self.G[:, :m] @ self.sol[:m]

    @staticmethod
    def _basis(X, C):
        return np.c_[np.ones(len(X)), X, np.linalg.norm(X[:, None] - C[None], axis=2)]

    def _grow(self):
        cap = 2 * self._cap
        for name, shape in (("C", (cap, 3)), ("sol", (cap + 4, 3))):
            a = np.zeros(shape)
            old = getattr(self, name)
            a[:len(old)] = old
            setattr(self, name, a)
        Mi = np.zeros((cap + 4, cap + 4))
        Mi[:self._cap + 4, :self._cap + 4] = self.Minv
        self.Minv = Mi
        if self.X is not None:
            G = np.zeros((len(self.X), cap + 4))
            G[:, :self._cap + 4] = self.G
            self.G = G
        self._cap = cap

    def add(self, centre, value):
        """Append a centre ``(3,)`` with displacement ``value (3,)``; updates weights and field."""
        if self.n >= self._cap:
            self._grow()
        c = np.asarray(centre, float)
        m = 4 + self.n
        b = np.r_[1.0, c, np.linalg.norm(self.C[:self.n] - c, axis=1)]
        Mi = self.Minv[:m, :m]
        u = Mi @ b
        s = -float(b @ u)
        if abs(s) < 1e-14:
            raise MocapError("deformation centre coincides with an existing one")
        z = (np.asarray(value, float) - b @ self.sol[:m]) / s
        Mi += np.outer(u, u) / s
        self.Minv[:m, m] = -u / s
        self.Minv[m, :m] = -u / s
        self.Minv[m, m] = 1.0 / s
        self.sol[:m] -= np.outer(u, z)
        self.sol[m] = z
        if self.X is not None:
            g = np.linalg.norm(self.X - c, axis=1)
            self.F += np.outer(g - self.G[:, :m] @ u, z)
            self.G[:, m] = g
        self.C[self.n] = c
        self.n += 1

    def field(self):
        """(Q, 3) displacement at the evaluation points (kept current by :meth:`add`)."""
        return self.F.copy()

    def __call__(self, points, chunk=4096):
        """(N, 3) displacement at arbitrary points."""
        P = np.asarray(points, float).reshape(-1, 3)
        m = 4 + self.n
        out = np.empty_like(P)
        for i in range(0, len(P), chunk):
            out[i:i + chunk] = self._basis(P[i:i + chunk], self.C[:self.n]) @ self.sol[:m]
        return out


# ---------------------------------------------------------------------- ray geometry (6.3.1)
def deformation_vectors(camera, W_m, uv_i):
    """3D deformation vectors from model silhouette points to image silhouette rays (6.3.1).

    Parameters
    ----------
    camera : Camera
    W_m : (K, 3) float64 model silhouette points (world).
    uv_i : (K, 2) float64 matched image silhouette points (ideal pixels).

    Returns
    -------
    (K, 3) float64 ``W_i - W_m`` with ``W_i = C + (d_m cos alpha) p_i``: the point of the image ray
    nearest to ``W_m``, so the vector is perpendicular to that ray.
    """
    C, p_i = camera.rays(uv_i)
    v = np.asarray(W_m, float) - C
    d_m = np.linalg.norm(v, axis=1)
    p_m = v / d_m[:, None]
    cos_a = np.einsum("ij,ij->i", p_m, p_i)
    W_i = C + (d_m * cos_a)[:, None] * p_i
    return W_i - W_m


# ---------------------------------------------------------------------- driver
@dataclass
class RefineParams:
    """Settings of :func:`refine` (pixels, degrees)."""

    max_angle_deg: float = 45.0
    near_px: float = 4.0
    min_segment_px: float | None = None
    max_dist_px: float | None = None
    tol_px: float = 0.15
    stall_window: int = 25
    stall_rel: float = 0.01
    max_iterations: int = 800
    rounds: int = 3
    untangle: bool = True
    """After the last round, damp the displacement locally (halving it over a 2-ring neighbourhood,
    repeatedly) wherever it created a self-intersection the input model did not have."""
    limb_prior: bool = True
    """Before the greedy refinement, complete the limbs' girth radially from their silhouette
    vectors (:func:`limb_radial_prior`; beyond the thesis)."""
    hull_tol_px: float | None = 3.0
    """Visual-hull check: a correspondence whose 3D target projects further than this outside the
    image silhouette of any other view is dropped (catches segmentation leaks); None disables."""
    edge_junctions: bool = True
    """Also treat crossings joining surface points further apart than their edges as junctions."""
    exclude_parts: tuple = ()
    """Parts never used as deformation centres (e.g. ``("hand_l", "hand_r")`` for a model whose
    fingers are not separated by junctions); by default every part is refined."""


@dataclass
class RefineResult:
    """Output of :func:`refine`.

    rig : the refined subject Rig (skin and skeleton).
    history : list of dicts ``{round, iteration, centres, mean_px, max_px}`` (one per greedy step).
    view_error_px : {view: mean distance (px) of the final model silhouette to the image silhouette}.
    displacement : (V, 3) total skin displacement from the input model (metres).
    seconds : wall time.
    """

    rig: object
    history: list = field(default_factory=list)
    view_error_px: dict = field(default_factory=dict)
    displacement: np.ndarray | None = None
    seconds: float = 0.0


def _curve_uv(c):
    return np.asarray(c.uv if hasattr(c, "uv") else c, float)


def correspondences(verts, faces, parts, cameras, image_curves, params: RefineParams):
    """Trace and match every view. Returns a list of ``(ModelSilhouette, CurveMatch)``.

    ``image_curves``: (M, 2) arrays or :class:`~mocap_addon.segment.ImageSilhouette` (whose
    ``confident`` flags then restrict the usable image points).
    """
    topo = topology(faces)
    out = []
    for cam, curve in zip(cameras, image_curves):
        ms = model_silhouette(verts, faces, cam, parts, topo)
        cm = match_silhouettes(ms, _curve_uv(curve), params.max_angle_deg, params.near_px, params.min_segment_px,
                               params.max_dist_px, verts=verts if params.edge_junctions else None,
                               image_ok=getattr(curve, "confident", None))
        out.append((ms, cm))
    return out


def hull_regions(cameras, image_curves, tol_px):
    """Per view (H, W) bool: inside the image silhouette or within ``tol_px`` of it."""
    import cv2

    out = []
    for cam, c in zip(cameras, image_curves):
        w, h = cam.size
        fill = np.zeros((h, w), np.uint8)
        pts = np.round(_curve_uv(c) * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(fill, [pts], 1, cv2.LINE_8, shift=4)    # +-0.5 px at the outline: within tol
        inside = fill > 0
        d = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, 5)
        out.append(d <= tol_px)
    return out


def inside_hull(points, cameras, regions, skip=None):
    """(N,) bool: ``points (N, 3)`` project inside every view's region (views in ``skip`` (N,) excepted)."""
    ok = np.ones(len(points), bool)
    for k, (cam, reg) in enumerate(zip(cameras, regions)):
        uv = cam.project(points)
        px = np.round(uv).astype(np.int64)
        h, w = reg.shape
        inimg = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h) & np.isfinite(uv).all(axis=1)
        hit = np.ones(len(points), bool)
        hit[inimg] = reg[px[inimg, 1], px[inimg, 0]]
        if skip is not None:
            hit |= skip == k
        ok &= hit
    return ok


def silhouette_errors(verts, faces, cameras, image_curves):
    """{view: mean distance (px) from the model silhouette's points to the image silhouette}."""
    topo = topology(faces)
    res = {}
    for cam, curve in zip(cameras, image_curves):
        ms = model_silhouette(verts, faces, cam, None, topo)
        res[cam.name] = float(curve_distance(ms.uv, _curve_uv(curve)).mean())
    return res


def _rows(verts, faces, parts, cameras, image_curves, params, fixed, excluded, regions):
    """Reliable correspondences of all views as rows: vertex, view, target pixel, 3D vector."""
    pairs = correspondences(verts, faces, parts, cameras, image_curves, params)
    rows_v, rows_view, rows_uv, rows_dv = [], [], [], []
    for k, (cam, (ms, cm)) in enumerate(zip(cameras, pairs)):
        ok = cm.reliable & (ms.vertex >= 0)
        ok &= ~np.isin(ms.vertex, fixed)
        ok &= ~np.isin(ms.part, excluded)
        idx = np.flatnonzero(ok)
        rows_v.append(ms.vertex[idx])
        rows_view.append(np.full(len(idx), k))
        rows_uv.append(cm.target_uv[idx])
        rows_dv.append(deformation_vectors(cam, ms.X[idx], cm.target_uv[idx]))
    rv = np.concatenate(rows_v)
    rview = np.concatenate(rows_view)
    ruv = np.concatenate(rows_uv)
    rdv = np.concatenate(rows_dv)
    if regions is not None and len(rv):
        keep = inside_hull(verts[rv] + rdv, cameras, regions, skip=rview)
        rv, rview, ruv, rdv = rv[keep], rview[keep], ruv[keep], rdv[keep]
    return rv, rview, ruv, rdv


LIMB_PARTS = ("upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r", "thigh_l", "thigh_r", "shin_l", "shin_r")


def limb_radial_prior(rig, verts, rows_vertex, rows_dv, bins=4, min_rows=12):
    """Radial (girth) completion of the limbs from their silhouette correspondences (beyond the thesis).

    A limb's front and back are often never on the outer silhouette (in side views the arm lies over
    the torso), so a pure interpolation of the silhouette vectors leaves them where the generic
    model had them. Limbs are close to cylinders: for each limb part, the radial components of its
    silhouette deformation vectors, divided by their distance from the part's bone axis, give a
    relative girth change, fitted (median per axial bin, linear in between) along the axis; every
    vertex then moves radially by that change, blended by its skin weights to the part's bones and
    tapered to zero where the torso's bones carry half of the weight. Joints are on the axes and do
    not move.

    Returns
    -------
    (V, 3) float64 displacement (zeros where no limb has enough correspondences).
    """
    from .rig import PARTS

    P = np.zeros_like(verts)
    W = rig.weights
    parts_v = rig.vertex_parts()
    core = [i for i, b in enumerate(rig.bone_names) if rig.bone_parts.get(b, "torso") in ("torso", "neck", "head")]
    taper = np.clip(1.0 - 2.0 * W[:, core].sum(axis=1), 0.0, 1.0)   # nothing where the torso dominates
    for part in LIMB_PARTS:
        bones = [i for i, b in enumerate(rig.bone_names) if rig.bone_parts.get(b) == part]
        if not bones:
            continue
        inset = set(bones)
        first = [b for b in bones if rig.bone_parents[b] not in inset]
        last = [b for b in bones if not any(rig.bone_parents[c] == b for c in bones)]
        a0, a1 = rig.bone_heads[first[0]], rig.bone_tails[last[0]]
        L = float(np.linalg.norm(a1 - a0))
        if L < 1e-6:
            continue
        u = (a1 - a0) / L
        sel = parts_v[rows_vertex] == PARTS.index(part)
        if sel.sum() < min_rows:
            continue
        X = verts[rows_vertex[sel]] - a0
        sx = X @ u
        r = X - np.outer(sx, u)
        rho = np.linalg.norm(r, axis=1)
        ok = rho > 1e-3
        k = np.einsum("ij,ij->i", rows_dv[sel][ok], r[ok]) / rho[ok] ** 2
        s_ = np.clip(sx[ok] / L, 0, 1)
        edges = np.linspace(0, 1, bins + 1)
        centre, val = [], []
        for b0, b1 in zip(edges[:-1], edges[1:]):
            m = (s_ >= b0) & (s_ <= b1)
            if m.sum() >= 4:
                centre.append(0.5 * (b0 + b1))
                val.append(float(np.median(k[m])))
        if not val:
            continue
        w = W[:, bones].sum(axis=1) * taper
        vi = np.flatnonzero(w > 1e-4)
        Y = verts[vi] - a0
        sy = Y @ u
        ry = Y - np.outer(sy, u)
        kv = np.interp(np.clip(sy / L, 0, 1), centre, val)
        P[vi] += (w[vi] * kv)[:, None] * ry
    return P


def untangle(verts0, verts1, faces, rings=2, max_iter=16):
    """Damp ``verts1 - verts0`` locally until ``verts1`` has no self-intersections ``verts0`` lacks.

    Returns ``(verts (V, 3), n_new_pairs_left)``.
    """
    import scipy.sparse as sp

    from .meshcheck import self_intersections

    base = {tuple(p) for p in self_intersections(verts0, faces).tolist()}
    E = topology(faces).edges
    n = len(verts0)
    A = sp.coo_matrix((np.ones(2 * len(E)), (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n)).tocsr()
    D = verts1 - verts0
    new = []
    for it in range(max_iter):
        new = [p for p in self_intersections(verts0 + D, faces).tolist() if tuple(p) not in base]
        if not new:
            break
        hit = np.zeros(n, bool)
        hit[np.asarray(faces)[np.asarray(new).ravel()].ravel()] = True
        for _ in range(rings + it // 2):      # widen the damped patch when it does not suffice
            hit |= (A @ hit.astype(np.float64)) > 0
        D[hit] *= 0.5
    return verts0 + D, len(new)


def pin_to_zero(P, verts, fixed, radius=0.06):
    """``P (V, 3)`` minus a compactly supported correction (Wendland C2, ``radius`` metres) that
    makes it zero at the ``fixed`` vertices, so a prior never moves the landmarks."""
    if len(fixed) == 0:
        return P
    C = verts[fixed]

    def phi(r):
        q = np.clip(r / radius, 0.0, 1.0)
        return (1 - q) ** 4 * (4 * q + 1)

    A = phi(np.linalg.norm(C[:, None] - C[None], axis=2))
    coef = np.linalg.solve(A + 1e-9 * np.eye(len(C)), P[fixed])
    from scipy.spatial import cKDTree

    out = P.copy()
    tree = cKDTree(C)
    near = tree.query_ball_point(verts, radius)
    idx = np.repeat(np.arange(len(verts)), [len(n) for n in near])
    if len(idx):
        j = np.concatenate([np.asarray(n, np.int64) for n in near])
        wgt = phi(np.linalg.norm(verts[idx] - C[j], axis=1))
        np.add.at(out, idx, -wgt[:, None] * coef[j])
    return out


def refine_steps(rig, cameras, image_curves, params: RefineParams | None = None, fixed_vertices=None):
    """Generator form of :func:`refine`: yields progress dicts, returns a :class:`RefineResult`.

    Parameters
    ----------
    rig : Rig the intermediate model (skin + skeleton, world coordinates of the cameras).
    cameras : list[Camera]
    image_curves : list of (M, 2) float64 image silhouettes (counter-clockwise on screen), or of
        :class:`~mocap_addon.segment.ImageSilhouette` (their ``confident`` flags are used).
    fixed_vertices : (L,) int vertices whose displacement is fixed at zero (default: the landmarks).
    """
    params = params or RefineParams()
    t0 = time.perf_counter()
    faces = rig.faces
    parts = rig.vertex_parts()
    from .rig import PARTS

    excluded = np.array([PARTS.index(p) for p in params.exclude_parts if p in PARTS], np.int64)
    fixed = np.asarray(list(rig.landmarks.values()) if fixed_vertices is None else fixed_vertices, np.int64)
    verts0 = rig.verts.copy()
    verts = verts0.copy()
    heads, tails = rig.bone_heads.copy(), rig.bone_tails.copy()
    history = []
    it_total = 0
    regions = hull_regions(cameras, image_curves, params.hull_tol_px) if params.hull_tol_px is not None else None
    for rnd in range(params.rounds):
        fixed_values = np.zeros((len(fixed), 3))
        rv, rview, ruv, rdv = _rows(verts, faces, parts, cameras, image_curves, params, fixed, excluded, regions)
        if rnd == 0 and params.limb_prior:
            P = limb_radial_prior(rig, verts, rv, rdv)
            if np.any(P):
                verts = verts + pin_to_zero(P, verts, fixed)   # the landmarks stay where chapter 4 put them
                rv, rview, ruv, rdv = _rows(verts, faces, parts, cameras, image_curves, params, fixed, excluded,
                                            regions)
        if len(rv) == 0:
            break
        uverts, inv = np.unique(rv, return_inverse=True)
        avg = np.zeros((len(uverts), 3))
        np.add.at(avg, inv, rdv)
        avg /= np.bincount(inv, minlength=len(uverts))[:, None]   # frontier vertices: mean vector
        rbf = IncrementalRBF(verts[fixed], fixed_values, eval_points=verts[uverts],
                             capacity=min(params.max_iterations + len(fixed) + 8, 1024))
        used = np.zeros(len(uverts), bool)
        Wm = verts[uverts]
        means = []
        for it in range(params.max_iterations + 1):
            D = Wm + rbf.F
            err = np.empty(len(rv))
            for k, cam in enumerate(cameras):
                sel = rview == k
                if sel.any():
                    err[sel] = np.linalg.norm(cam.project(D[inv[sel]]) - ruv[sel], axis=1)
            mean, mx = float(err.mean()), float(err.max())
            means.append(mean)
            history.append({"round": rnd, "iteration": it_total, "centres": int(used.sum()), "mean_px": mean,
                            "max_px": mx})
            yield {"stage": "refine", "round": rnd, "iteration": it_total, "mean_px": mean, "max_px": mx}
            it_total += 1
            if mean < params.tol_px:
                break
            w = params.stall_window
            if len(means) > w and (means[-w - 1] - mean) < params.stall_rel * means[-w - 1]:
                break
            if it == params.max_iterations:
                break
            cand = np.where(used[inv], -1.0, err)
            j = int(np.argmax(cand))
            if cand[j] < 0:
                break
            u = inv[j]
            used[u] = True
            rbf.add(Wm[u], avg[u])
        pts = np.vstack([verts, heads, tails])
        disp = rbf(pts)
        V, B = len(verts), len(heads)
        verts = verts + disp[:V]
        heads = heads + disp[V:V + B]
        tails = tails + disp[V + B:]
    if params.untangle:
        verts, _ = untangle(verts0, verts, faces)
    out = rig.copy(name=rig.name.replace("_intermediate", "") + "_subject" if rig.name else "subject",
                   verts=verts, bone_heads=heads, bone_tails=tails)
    res = RefineResult(rig=out, history=history, displacement=verts - verts0)
    res.view_error_px = silhouette_errors(verts, faces, cameras, image_curves)
    res.seconds = time.perf_counter() - t0
    return res


def refine(rig, cameras, image_curves, params: RefineParams | None = None, fixed_vertices=None) -> RefineResult:
    """Refine ``rig`` against the image silhouettes (thesis 6.3); see :func:`refine_steps`."""
    gen = refine_steps(rig, cameras, image_curves, params, fixed_vertices)
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value
