"""mesh_lod.cluster_faces: per-vertex cells (coarser where asked, untouched where the cell is 0)."""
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
