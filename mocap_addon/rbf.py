"""Deformation by radial basis functions (thesis 4.4 and 6.3.3).

The landmark deformation vectors ``G_i -> P_i`` are interpolated by ``F(o) = sum_i W_i phi(|o - G_i|)``
with ``phi(r) = r`` (eq. 4.26) plus an affine term (``degree=1``: the polyharmonic spline of
Duchon that the thesis cites needs it to be well posed and to reproduce a global similarity
exactly), via ``scipy.interpolate.RBFInterpolator(kernel='linear', degree=1)``. The same field
moves every mesh vertex and the skeleton (bone heads and tails, thesis 6.3.3), in one evaluation
on the stacked points.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import RBFInterpolator

from .errors import MocapError

__all__ = ["RBFWarp", "warp_points", "warp_rig"]


class RBFWarp:
    """The interpolated displacement field of a set of deformation vectors.

    Parameters
    ----------
    centers : (N, 3) float64 deformation centres G_i (metres).
    targets : (N, 3) float64 their destinations P_i.
    smoothing : float, 0 = exact interpolation (the thesis); > 0 relaxes it (noisy centres).
    names : list[str], optional centre names (for error messages).
    """

    def __init__(self, centers, targets, smoothing=0.0, names=None):
        G = np.asarray(centers, float)
        P = np.asarray(targets, float)
        if G.shape != P.shape or G.ndim != 2 or G.shape[1] != 3:
            raise MocapError(f"RBF centres {G.shape} and targets {P.shape} must both be (N, 3)")
        bad = ~np.all(np.isfinite(P), 1) | ~np.all(np.isfinite(G), 1)
        if bad.any():
            who = names[int(np.flatnonzero(bad)[0])] if names else int(np.flatnonzero(bad)[0])
            raise MocapError(f"deformation centre {who} is not finite")
        if len(G) < 4:
            raise MocapError(f"the RBF deformation needs at least 4 landmarks (got {len(G)})")
        self.centers, self.targets = G, P
        self._f = RBFInterpolator(G, P - G, kernel="linear", degree=1, smoothing=smoothing)

    def displacement(self, X):
        """(M, 3) displacement at points ``X (M, 3)``."""
        return self._f(np.asarray(X, float))

    def __call__(self, X):
        """(M, 3) warped points ``X + F(X)``."""
        X = np.asarray(X, float)
        return X + self._f(X)


def warp_points(centers, targets, *arrays, smoothing=0.0):
    """Warp several point arrays with one field, evaluated once on the stacked points.

    Returns a tuple of warped arrays with the input shapes (each ``(M_k, 3)``).
    """
    w = RBFWarp(centers, targets, smoothing)
    sizes = [len(a) for a in arrays]
    out = w(np.concatenate([np.asarray(a, float).reshape(-1, 3) for a in arrays]))
    return tuple(np.split(out, np.cumsum(sizes)[:-1]))


def warp_rig(rig, centers, targets, verts=None, heads=None, tails=None, frames=None, name=None, smoothing=0.0):
    """A new :class:`~mocap_addon.rig.Rig` whose skin and skeleton follow the RBF field.

    Parameters
    ----------
    rig : Rig — topology, weights, landmarks, roles are kept.
    centers, targets : (N, 3) deformation vectors G_i -> P_i.
    verts, heads, tails : optional (V,3), (B,3), (B,3) geometry to warp instead of the rig's rest
        (e.g. the generic rig posed in the subject's stance).
    frames : (B, 3, 3) optional bone frames matching ``heads/tails`` (their x axes seed the new
        rest frames, so the hinge axes follow the pose).
    name : str name of the new rig.

    Returns
    -------
    Rig with ``verts``, ``bone_heads``, ``bone_tails`` warped and rest frames recomputed.
    """
    from dataclasses import replace

    v = rig.verts if verts is None else verts
    h = rig.bone_heads if heads is None else heads
    t = rig.bone_tails if tails is None else tails
    v2, h2, t2 = warp_points(centers, targets, v, h, t, smoothing=smoothing)
    base = rig if frames is None else replace(rig, bone_rest=np.asarray(frames, float))
    return base.copy(name=name or rig.name, verts=v2, bone_heads=h2, bone_tails=t2)
