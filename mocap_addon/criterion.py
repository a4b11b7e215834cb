"""The image-matching criterion of thesis 7.5-7.6 and the renderer interface the tracker calls.

Criterion (eq. 7.6-7.7), pooled over views ``v`` and the searched part's visible pixels ``L_v``::

    E(u) = (1/N) sum_v sum_{r in L_v} |I_synt(r) - I_real(r)|,      N = sum_v N_v

``|.|`` is the mean over the R, G, B channels of the absolute difference, in 0..255 intensity
units (so E is directly comparable with the thesis's ~3 units per channel at the optimum).

Beyond the thesis, a hypothesis that hides the part behind the static body must not be a cheap
minimum, so the renderer also counts the part's *unoccluded* projection ``U_v`` (its pixels in view
``v`` with the static rest of the body removed) and the returned criterion is::

    E_total = E(u) + occlusion_penalty * (1 - V)         V = N / sum_v U_v

``V`` is the occlusion ratio of eq. 7.8 (non-occluded front-facing pixels / all front-facing
pixels). ``V < 0.3`` marks the hypothesis low-confidence. A hypothesis with no visible pixel gets
``E_total = 255 + occlusion_penalty``.

Everything here is engine code (numpy only). The GPU implementation is
``mocap_addon.blender.gpu_render.GPUPartRenderer``; :class:`NumpyPartRenderer` in
``mocap_addon.reference_render`` is a slow, exact CPU reference with the same interface for
engine tests.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Protocol, Sequence

import numpy as np

LOW_CONFIDENCE_V = 0.3
"""Occlusion ratio below which a frame/part is flagged low-confidence (thesis 7.6 / issue 7)."""

DEFAULT_OCCLUSION_PENALTY = 40.0
"""Default penalty (intensity units) for a fully hidden part, scaled by ``1 - V``."""


@dataclass
class EvalResult:
    """Criterion values for a batch of ``K`` hypotheses over ``n_views`` views.

    Attributes
    ----------
    E : (K,) float64
        Criterion to minimise: pooled mean error plus the occlusion penalty (see module doc).
    error : (K,) float64
        Pooled mean absolute error per visible pixel, eq. 7.6 (0..255 units, mean over RGB);
        NaN where no pixel of the part is visible.
    visible : (K, n_views) int64
        ``N_v``: pixels of the searched part visible (not hidden by the static body) per view.
    unoccluded : (K, n_views) int64
        ``U_v``: pixels of the searched part's projection with the static body removed (inside the
        image / region of interest), per view.
    error_sum : (K, n_views) float64
        ``sum_{r in L_v} |I_synt - I_real|`` per view (0..255 units, mean over RGB).
    occlusion_ratio : (K,) float64
        ``V = sum_v N_v / sum_v U_v`` (eq. 7.8); 0 where the part projects nowhere.
    low_confidence : (K,) bool
        ``occlusion_ratio < LOW_CONFIDENCE_V``.
    """

    E: np.ndarray
    error: np.ndarray
    visible: np.ndarray
    unoccluded: np.ndarray
    error_sum: np.ndarray
    occlusion_ratio: np.ndarray
    low_confidence: np.ndarray

    def __len__(self):
        return len(self.E)


def combine(error_sum, visible, unoccluded, occlusion_penalty=DEFAULT_OCCLUSION_PENALTY) -> EvalResult:
    """Turn per-view sums into the pooled criterion (eq. 7.6-7.8 plus the occlusion penalty).

    Parameters
    ----------
    error_sum : (K, n_views) float
        Sum over visible part pixels of the per-pixel mean-RGB absolute difference (0..255).
    visible : (K, n_views) int
        Visible part pixels ``N_v``.
    unoccluded : (K, n_views) int
        Part pixels without the static body ``U_v`` (>= ``visible``).
    occlusion_penalty : float
        Intensity units added for a fully hidden part (times ``1 - V``).

    Returns
    -------
    EvalResult
    """
    error_sum = np.atleast_2d(np.asarray(error_sum, dtype=np.float64))
    visible = np.atleast_2d(np.rint(np.asarray(visible, dtype=np.float64))).astype(np.int64)
    unoccluded = np.atleast_2d(np.rint(np.asarray(unoccluded, dtype=np.float64))).astype(np.int64)
    unoccluded = np.maximum(unoccluded, visible)
    N = visible.sum(axis=1)
    U = unoccluded.sum(axis=1)
    # no division by zero (the denominators are at least 1); err is finite wherever N > 0, the only
    # place E uses it
    err = np.where(N > 0, error_sum.sum(axis=1) / np.maximum(N, 1), np.nan)
    V = np.where(U > 0, N / np.maximum(U, 1), 0.0)
    E = np.where(N > 0, err + occlusion_penalty * (1.0 - V), 255.0 + occlusion_penalty)
    return EvalResult(E=E, error=err, visible=visible, unoccluded=unoccluded, error_sum=error_sum,
                      occlusion_ratio=V, low_confidence=V < LOW_CONFIDENCE_V)


class PartRenderer(Protocol):
    """What the tracker needs from a renderer (thesis 7.4-7.7). Implemented on the GPU by
    ``mocap_addon.blender.gpu_render.GPUPartRenderer`` and on the CPU (slow, exact reference) by
    ``mocap_addon.reference_render.NumpyPartRenderer``.

    A renderer is built for one subject rig and a fixed list of calibrated cameras::

        r = GPUPartRenderer(rig, cameras, rigid=True)    # cameras: list[Camera], one per view
        r.learn_textures(images, prepose, frame=f0)       # 7.4: back-project the pre-positioned model
        # (or r.set_textures(texture.learn_textures(cameras, imgs, verts, r.faces, ...)))
        for frame in frames:
            r.set_frame({cam.name: image})                # (H, W, 3) uint8 RGB, row 0 = top
            r.begin_part(search_bones, pose)              # static body rendered ONCE here
            res = r.evaluate(poses)                       # (K, B, 3, 3) -> EvalResult, one pass
            ...
            r.end_part()

    Poses are ``(B, 3, 3)`` local bone rotations in the bones' rest frames
    (``mocap_addon.skeleton`` semantics); ``root_offset`` an optional (4, 4) world transform of the
    root bones (as in ``skeleton.forward_kinematics``).
    """

    cameras: Sequence  # list[Camera], the views in order; view names are Camera.name

    faces: np.ndarray  # (F, 3) int triangles the renderer draws (learn textures on these)

    def learn_textures(self, images: Mapping[str, np.ndarray], pose: np.ndarray, frame: int = 0,
                       root_offset=None, tol: float = 0.01):
        """Learn textures (7.4) from ``images`` (view name -> (H, W, 3) uint8) with the model at ``pose``
        (B, 3, 3), install them, and return the ``texture.TextureSet``. Call again every N frames to
        refresh (``texture.TextureLearner`` keeps the schedule)."""

    def set_textures(self, textures) -> None:
        """Install learned textures (``texture.TextureSet``: per-camera frame images, per-vertex
        texture coordinates and visibility). Call again whenever the textures are refreshed."""

    def set_frame(self, images: Mapping[str, np.ndarray]) -> None:
        """Set the real images of the current frame: view name -> (H, W, 3) uint8 RGB (engine
        convention, row 0 = top of the image). Every camera's view must be present; the size
        must equal ``camera.size``."""

    def begin_part(self, search_bones: Sequence[int], pose: np.ndarray, mask_parts: Sequence[int] | None = None,
                   root_offset: np.ndarray | None = None, roi: Mapping[str, tuple] | None = None) -> None:
        """Start the search of one part.

        Parameters
        ----------
        search_bones : list[int]
            Bone indices whose local rotations the hypotheses vary. Every vertex whose dominant bone
            is one of these bones or a descendant of them *moves*; everything else is static and is
            rendered here, once, into depth / label / colour buffers.
        pose : (B, 3, 3) float
            The current full pose; fixes the static body and the moving bones' parents.
        mask_parts : list[int], optional
            Part ids (index into ``rig.PARTS``) whose pixels form ``L_v``. Default: the parts of
            ``search_bones`` themselves (children riding along occlude but are not scored).
        root_offset : (4, 4) float, optional
        roi : dict view -> (x0, y0, x1, y1), optional
            Pixel region (OpenCV pixel indices, x1/y1 exclusive) to render and read back per view.
            Default: the image box of the sphere the moving vertices can reach around the first
            search bone's head.
        """

    def evaluate(self, poses: np.ndarray) -> EvalResult:
        """Criterion for ``K`` hypotheses in one pass.

        Parameters
        ----------
        poses : (K, B, 3, 3) or (B, 3, 3) float
            Full poses; only the rotations of the search bones and their descendants are used,
            the rest must equal the ``begin_part`` pose (they are not re-rendered).

        Returns
        -------
        EvalResult with ``K`` entries.
        """

    def end_part(self) -> None:
        """Release per-part buffers (optional to call; ``begin_part`` replaces them)."""

    def occlusion_ratios(self, pose: np.ndarray, parts: Sequence[int], root_offset=None) -> np.ndarray:
        """(len(parts),) float occlusion ratio ``V_j`` (eq. 7.8) of each part at ``pose``, pooled over
        the views, from the label image with the whole body rendered; the tracker processes the least
        occluded part first and flags ``V_j < LOW_CONFIDENCE_V``."""

    def render(self, pose: np.ndarray, view: int, root_offset=None) -> tuple:
        """Full-frame render of the textured puppet in view ``view`` (index into ``cameras``).

        Returns
        -------
        image : (H, W, 3) uint8 RGB, row 0 = top.
        labels : (H, W) int16, part id + 1 (0 = background).
        depth : (H, W) float32 camera-frame z in metres (inf = background).
        """


def subtree(bone_parents, bones) -> np.ndarray:
    """(B,) bool: bones that are in ``bones`` or descend from one of them."""
    parents = np.asarray(bone_parents)
    B = len(parents)
    inside = np.zeros(B, dtype=bool)
    inside[list(bones)] = True
    for b in range(B):  # parents come before children
        if parents[b] >= 0 and inside[parents[b]]:
            inside[b] = True
    return inside


def batched_skinning(rig, pose, poses, moving, root_offset=None, G0=None, inv_rest=None, rest=None) -> np.ndarray:
    """Skinning matrices of the moving bones for ``K`` hypotheses, vectorised over ``K``.

    Parameters
    ----------
    rig : Rig
    pose : (B, 3, 3) reference pose (fixes the static bones).
    poses : (K, B, 3, 3) hypotheses.
    moving : (B,) bool from :func:`subtree`.
    root_offset : (4, 4) optional.
    G0, inv_rest, rest : (B, 4, 4) optional caches of ``forward_kinematics(rig, pose, root_offset)``,
        ``inv(rest_matrices(rig))`` and ``rest_matrices(rig)`` (saves their cost when called per
        evaluation).

    Returns
    -------
    S : (K, B, 4, 4) float64 rest -> posed matrices (static bones equal those of ``pose``).

    A renderer that evaluates many hypotheses against one reference pose builds a
    :class:`SkinningPlan` once instead (the same matrices, the per-pose constants computed once).
    """
    return SkinningPlan(rig, pose, moving, root_offset, G0=G0, inv_rest=inv_rest, rest=rest)(poses)


class SkinningPlan:
    """:func:`batched_skinning` for one reference pose and set of moving bones, its constants computed
    once: the static bones' skinning matrices and, per moving bone, the parent-to-bone rest offset.
    ``plan(poses)`` with ``poses`` (K, B, 3, 3) returns the (K, B, 4, 4) skinning matrices."""

    def __init__(self, rig, pose, moving, root_offset=None, G0=None, inv_rest=None, rest=None):
        from .skeleton import forward_kinematics, rest_matrices

        rest = rest_matrices(rig) if rest is None else rest
        self.inv_rest = np.linalg.inv(rest) if inv_rest is None else inv_rest
        self.G0 = forward_kinematics(rig, pose, root_offset) if G0 is None else G0
        self.S0 = self.G0 @ self.inv_rest
        self.moving = np.flatnonzero(moving)
        # per moving bone (parents before children): its parent (-1 = root) and ``base``, the bone's posed
        # transform being ``G[parent] @ base @ L`` (a root's: ``base @ L``, ``base`` its rest transform,
        # root offset applied), ``L`` its local rotation
        self.chain = []
        for b in self.moving:
            p = int(rig.bone_parents[b])
            if p < 0:
                base = rest[b] if root_offset is None else root_offset @ rest[b]
            else:
                base = self.inv_rest[p] @ rest[b]
            self.chain.append((int(b), p, base))
        self._inv_mov = self.inv_rest[self.moving]

    def __call__(self, poses) -> np.ndarray:
        poses = np.asarray(poses, dtype=np.float64)
        K, B = poses.shape[:2]
        G = np.broadcast_to(self.G0, (K, B, 4, 4)).copy()
        L = np.zeros((K, 4, 4))
        L[:, 3, 3] = 1.0
        for b, p, base in self.chain:  # only the moving bones (a handful), vectorised over K
            L[:, :3, :3] = poses[:, b]
            G[:, b] = base @ L if p < 0 else (G[:, p] @ base) @ L
        S = np.broadcast_to(self.S0, (K, B, 4, 4)).copy()
        S[:, self.moving] = G[:, self.moving] @ self._inv_mov
        return S
