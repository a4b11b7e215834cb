"""Batched linear algebra for tiny matrices (3x3, 7x7) in plain numpy.

``np.linalg.solve``/``inv``/``eigvalsh`` on a batch of tiny matrices go through LAPACK, whose
OpenBLAS threads made a calibration loop 2-3x slower on a loaded 2-core machine. These closed forms
and the unpivoted elimination (for symmetric positive definite systems) avoid that.
"""
from __future__ import annotations

import numpy as np

__all__ = ["inv3", "solve3", "eigmin_sym3", "solve_spd"]


def inv3(A):
    """Inverse of ``(..., 3, 3)`` matrices by the adjugate (callers ensure they are regular)."""
    a, b, c = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    d, e, f = A[..., 1, 0], A[..., 1, 1], A[..., 1, 2]
    g, h, i = A[..., 2, 0], A[..., 2, 1], A[..., 2, 2]
    co = np.stack([np.stack([e * i - f * h, c * h - b * i, b * f - c * e], -1),
                   np.stack([f * g - d * i, a * i - c * g, c * d - a * f], -1),
                   np.stack([d * h - e * g, b * g - a * h, a * e - b * d], -1)], -2)
    det = a * co[..., 0, 0] + b * co[..., 1, 0] + c * co[..., 2, 0]
    return co / det[..., None, None]


def solve3(A, b):
    """Solve ``A x = b`` for ``A (..., 3, 3)``, ``b (..., 3)``."""
    return np.einsum("...ij,...j->...i", inv3(A), b)


def eigmin_sym3(A):
    """Smallest eigenvalue of symmetric ``(..., 3, 3)`` matrices (trigonometric closed form)."""
    q = np.trace(A, axis1=-2, axis2=-1) / 3.0
    off = A[..., 0, 1] ** 2 + A[..., 0, 2] ** 2 + A[..., 1, 2] ** 2
    p2 = ((A[..., 0, 0] - q) ** 2 + (A[..., 1, 1] - q) ** 2 + (A[..., 2, 2] - q) ** 2 + 2 * off)
    p = np.sqrt(np.maximum(p2 / 6.0, 0.0))
    ps = np.where(p < 1e-300, 1.0, p)
    Bm = (A - q[..., None, None] * np.eye(3)) / ps[..., None, None]
    r = np.clip(_det3(Bm) / 2.0, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    lam = q + 2 * p * np.cos(phi + 2 * np.pi / 3)
    return np.where(p < 1e-300, q, lam)


def _det3(A):
    return (A[..., 0, 0] * (A[..., 1, 1] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 1])
            - A[..., 0, 1] * (A[..., 1, 0] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 0])
            + A[..., 0, 2] * (A[..., 1, 0] * A[..., 2, 1] - A[..., 1, 1] * A[..., 2, 0]))


def solve_spd(A, b):
    """Solve ``A x = b`` for symmetric positive definite ``A (V, n, n)``, ``b (V, n)``
    by unpivoted Gaussian elimination vectorised over the batch (n small)."""
    M = np.array(A, float, copy=True)
    x = np.array(b, float, copy=True)
    n = M.shape[-1]
    for k in range(n):
        piv = M[:, k, k]
        f = M[:, k + 1:, k] / piv[:, None]
        M[:, k + 1:, k:] -= f[:, :, None] * M[:, None, k, k:]
        x[:, k + 1:] -= f * x[:, k:k + 1]
    for k in range(n - 1, -1, -1):
        x[:, k] = (x[:, k] - np.einsum("vj,vj->v", M[:, k, k + 1:], x[:, k + 1:])) / M[:, k, k]
    return x
