"""Curve matching between model and image silhouettes (thesis 6.2) and reliable regions (6.3.2).

:func:`match_silhouettes` registers every point of a model silhouette (:mod:`.silhouette`) with a
point of the image silhouette (:mod:`.segment`), keeping the topological order:

1. The model silhouette is parsed into **body-part segments** (consecutive points of one part; a
   projected-edge crossing also ends a segment).
2. The start of each segment is matched, in order around the curve, to the **nearest image point
   whose travelling direction differs by less than** ``max_angle_deg`` (35-50 deg in the thesis),
   searched **forward** from the previous match only. No rigid alignment is applied (the curves
   are already registered by calibration).
3. Inside each segment the model curve is **subdivided recursively** at half its arc length; the
   midpoint is matched to its nearest (direction-compatible) image point between the matches of
   the two ends, which splits the image curve too. This runs level by level, vectorised over all
   intervals of a level, until every model point is matched.
4. **Unreliable** matches are flagged (6.3.2): crossing points and points within a few pixels of a
   crossing or of a change of body part, points of segments that are too short in the image
   (foreshortened), direction mismatches and implausibly long matches.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .errors import MocapError
from .silhouette import ModelSilhouette, signed_area


@dataclass
class CurveMatch:
    """Correspondences of one view.

    Attributes
    ----------
    image_index : (N,) int64 for every model silhouette point, the index of its image point.
    image_uv : (N, 2) float64 the matched image points (pixels).
    target_uv : (N, 2) float64 the match moved onto the image curve's normal through the model
        point (the foot of the perpendicular on the image curve's tangent line), which removes the
        tangential slack of arc-length matching.
    segment : (N,) int64 segment id of every model point (runs of one body part).
    reliable : (N,) bool usable as a deformation centre (6.3.2).
    angle_deg : (N,) float64 direction difference at the match.
    distance : (N,) float64 model-to-image distance of the match (pixels).
    """

    image_index: np.ndarray
    image_uv: np.ndarray
    target_uv: np.ndarray
    segment: np.ndarray
    reliable: np.ndarray
    angle_deg: np.ndarray
    distance: np.ndarray


def tangents(uv, window_px=2.0):
    """Unit travelling directions ``(N, 2)`` of a closed curve (central differences over ~window)."""
    uv = np.asarray(uv, float)
    seg = np.linalg.norm(np.diff(np.vstack([uv, uv[:1]]), axis=0), axis=1)
    step = np.median(seg[seg > 0]) if np.any(seg > 0) else 1.0
    k = max(1, int(round(window_px / step)))
    t = np.roll(uv, -k, axis=0) - np.roll(uv, k, axis=0)
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def _ragged(starts, stops):
    """Concatenated ``arange(starts[i], stops[i])`` and the group id of each element."""
    n = np.maximum(stops - starts, 0)
    grp = np.repeat(np.arange(len(n)), n)
    off = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    return starts[grp] + off, grp


def _best_in_ranges(q_uv, q_dir, starts, stops, img, img_dir, cos_max):
    """For query points and image index ranges [start, stop] (unwrapped, inclusive), the index of
    the nearest image point, preferring direction-compatible ones. Returns unwrapped indices."""
    M = len(img)
    idx, grp = _ragged(starts, stops + 1)
    w = idx % M
    d2 = np.sum((img[w] - q_uv[grp]) ** 2, axis=1)
    ok = np.einsum("ij,ij->i", img_dir[w], q_dir[grp]) >= cos_max
    score = d2 + np.where(ok, 0.0, 1e12)
    o = np.lexsort((score, grp))
    first = np.r_[True, grp[o][1:] != grp[o][:-1]]
    best = np.full(len(starts), -1, np.int64)
    best[grp[o][first]] = idx[o][first]
    return best


def significant_crossings(ms: ModelSilhouette, gap_m=None, edge_factor=1.0, verts=None):
    """(N,) bool: crossing points that are occlusion junctions, not the zig-zag of a discrete contour.

    A crossing gives two surface points (end of the incoming edge, start of the outgoing one). It is
    significant when they lie on different body parts, or further apart than ``gap_m`` (if given) or
    than ``edge_factor`` times the longer of the two mesh edges (needs ``verts``; a zig-zag crossing
    joins neighbouring edges, a junction joins distant surface points such as two fingers).
    """
    c = np.flatnonzero(ms.crossing)
    out = np.zeros(len(ms.uv), bool)
    if len(c) == 0:
        return out
    first = c[::2]    # the tracer never splits a pair across the start of the curve
    second = (first + 1) % len(ms.uv)
    gap = np.linalg.norm(ms.X[first] - ms.X[second], axis=1)
    sig = ms.part[first] != ms.part[second]
    if gap_m is not None:
        sig |= gap > gap_m
    if verts is not None:
        le = lambda i: np.linalg.norm(verts[ms.edge[i, 0]] - verts[ms.edge[i, 1]], axis=1)  # noqa: E731
        sig |= gap > edge_factor * np.maximum(le(first), le(second))
    out[first[sig]] = True
    out[second[sig]] = True
    return out


def match_silhouettes(ms: ModelSilhouette, image_uv, max_angle_deg=45.0, near_px=4.0, min_segment_px=None,
                      max_dist_px=None, slack_px=1.5, crossing_gap_m=0.02, verts=None,
                      image_ok=None) -> CurveMatch:
    """Register a model silhouette with an image silhouette (thesis 6.2, 6.3.2).

    Parameters
    ----------
    ms : ModelSilhouette (counter-clockwise on screen).
    image_uv : (M, 2) float64 image silhouette, counter-clockwise on screen, at least twice as dense.
    max_angle_deg : float direction constraint (thesis: 35-50 deg).
    near_px : float points within this distance of a crossing or a part change are unreliable.
    min_segment_px : float segments shorter than this (image arc length) are unreliable
        (default 4 % of the silhouette's height).
    max_dist_px : float matches longer than this are unreliable (default 6 % of the height).
    slack_px : float matches longer than the distance to the nearest image point plus this are
        unreliable.
    crossing_gap_m : float a crossing whose two surface points are further apart than this (or on
        different parts) is an occlusion junction; its neighbourhood is unreliable.
    image_ok : (M,) bool, optional per image point: usable (e.g. ``ImageSilhouette.confident``);
        model points matched to other image points are unreliable.
    verts : (V, 3) mesh vertices, optional: also treat crossings whose surface points are further
        apart than the longer of their edges as junctions (scale-free; catches fingers).

    Returns
    -------
    CurveMatch
    """
    m_uv = np.asarray(ms.uv, float)
    img = np.asarray(image_uv, float)
    N, M = len(m_uv), len(img)
    if N < 8 or M < 8:
        raise MocapError(f"view {ms.view!r}: silhouette too small to match ({N} model, {M} image points)")
    if signed_area(img) * signed_area(m_uv) < 0:
        raise MocapError("model and image silhouettes have opposite orientations")
    height = float(np.ptp(img[:, 1]))
    min_seg = 0.04 * height if min_segment_px is None else float(min_segment_px)
    max_dist = 0.06 * height if max_dist_px is None else float(max_dist_px)
    cos_max = np.cos(np.radians(max_angle_deg))
    m_dir = tangents(m_uv, 2.0)
    i_dir = tangents(img, 2.0)
    # ---- body-part segments (a crossing also breaks a segment)
    sig0 = significant_crossings(ms, gap_m=crossing_gap_m, verts=verts)
    brk = (ms.part != np.roll(ms.part, 1)) | (sig0 & ~np.roll(sig0, 1))
    if not brk.any():
        brk[0] = True
    starts = np.flatnonzero(brk)
    seg_id = np.cumsum(brk) - 1
    seg_id[seg_id < 0] = len(starts) - 1
    seg_id[:starts[0]] = len(starts) - 1       # the run before the first break wraps around
    # ---- anchors: segment starts matched in order, forward only, with the direction constraint
    step_m = np.linalg.norm(np.diff(np.vstack([m_uv, m_uv[:1]]), axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(np.r_[step_m, step_m])]     # unwrapped over two turns
    img_step = float(np.mean(np.linalg.norm(np.diff(img, axis=0), axis=1)))
    anchors = np.empty(len(starts) + 1, np.int64)
    a0 = _best_in_ranges(m_uv[starts[:1]], m_dir[starts[:1]], np.array([0]), np.array([M - 1]), img, i_dir,
                         cos_max)[0]
    anchors[0] = a0
    for k in range(1, len(starts)):
        seg_len = arc[starts[k]] - arc[starts[k - 1]]
        win = int(np.ceil((3.0 * seg_len + 4.0 * max_dist) / img_step))
        lo = anchors[k - 1]
        hi = min(lo + win, a0 + M - 1)
        anchors[k] = _best_in_ranges(m_uv[starts[k:k + 1]], m_dir[starts[k:k + 1]], np.array([lo]),
                                     np.array([hi]), img, i_dir, cos_max)[0]
    anchors[-1] = a0 + M
    # ---- recursive subdivision, level by level: intervals of model (unwrapped) and image indices
    m_lo = starts.copy()
    m_hi = np.r_[starts[1:], starts[0] + N]
    i_lo, i_hi = anchors[:-1].copy(), anchors[1:].copy()
    match = np.full(N, -1, np.int64)
    match[starts % N] = anchors[:-1] % M
    while len(m_lo):
        open_ = m_hi - m_lo >= 2
        m_lo, m_hi, i_lo, i_hi = m_lo[open_], m_hi[open_], i_lo[open_], i_hi[open_]
        if not len(m_lo):
            break
        half = 0.5 * (arc[m_lo] + arc[m_hi])
        mid = np.searchsorted(arc, half)
        mid = np.clip(mid, m_lo + 1, m_hi - 1)
        best = _best_in_ranges(m_uv[mid % N], m_dir[mid % N], i_lo, i_hi, img, i_dir, cos_max)
        match[mid % N] = best % M
        m_lo, m_hi = np.r_[m_lo, mid], np.r_[mid, m_hi]
        i_lo, i_hi = np.r_[i_lo, best], np.r_[best, i_hi]
    image_uv = img[match]
    tn = i_dir[match]
    target = image_uv - np.einsum("ij,ij->i", image_uv - m_uv, tn)[:, None] * tn
    dist = np.linalg.norm(target - m_uv, axis=1)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", m_dir, i_dir[match]), -1, 1)))
    # ---- reliable regions (6.3.2)
    reliable = ~ms.crossing.copy()
    reliable &= ang < max_angle_deg
    reliable &= dist <= max_dist
    # a match must agree with the nearest image point (else the arc-length order went astray)
    nearest = cKDTree(img).query(m_uv, k=1)[0]
    reliable &= dist <= nearest + slack_px
    # crossings that signal an occlusion (a depth jump / another body part), and part changes
    sig = significant_crossings(ms, gap_m=crossing_gap_m, verts=verts)
    change = np.flatnonzero((ms.part != np.roll(ms.part, 1)) | sig)
    if len(change):
        near = cKDTree(m_uv[change]).query(m_uv, k=1)[0] <= near_px
        reliable &= ~near
    seg_img_len = np.zeros(len(starts))
    # image arc length of each segment (foreshortened segments are short in the image)
    seg_img_len[:] = (anchors[1:] - anchors[:-1]) * img_step
    reliable &= seg_img_len[seg_id] >= min_seg
    if image_ok is not None:
        reliable &= np.asarray(image_ok, bool)[match]
    return CurveMatch(image_index=match, image_uv=image_uv, target_uv=target, segment=seg_id, reliable=reliable, angle_deg=ang,
                      distance=dist)


def curve_distance(points, curve_uv, densify_px=0.1):
    """Distance from ``points (N, 2)`` to a closed polyline ``curve_uv (M, 2)`` -> (N,) pixels."""
    from .segment import resample_closed

    dense = resample_closed(curve_uv, densify_px)
    return cKDTree(dense).query(np.asarray(points, float), k=1)[0]
