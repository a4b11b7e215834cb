"""Viewport region coordinates <-> photo pixels for a camera view (pure functions, no bpy).

In a 3D View looking through a camera, the camera frame (the photo's outer border) is drawn as a
rectangle in *region* coordinates: origin at the region's bottom-left corner, +x right, +y UP, in
screen pixels.  The photo's pixels follow OpenCV (ARCHITECTURE.md section 3): pixel (0, 0) is the
CENTRE of the top-left pixel, +y down, so the frame's top-left corner is photo point (-0.5, -0.5)
and its bottom-right corner (w - 0.5, h - 0.5).

``frame`` below is ``(x_left, y_bottom, x_right, y_top)`` in region coordinates (what
:func:`frame_from_corners` returns from the four projected frame corners).
"""
from __future__ import annotations

import numpy as np


def frame_from_corners(corners):
    """Axis-aligned frame rectangle from the camera frame's 4 projected corners.

    Parameters
    ----------
    corners : (4, 2) float, region coordinates of the frame corners, any order.

    Returns
    -------
    (x_left, y_bottom, x_right, y_top) floats.
    """
    c = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    return float(c[:, 0].min()), float(c[:, 1].min()), float(c[:, 0].max()), float(c[:, 1].max())


def region_to_pixel(region_xy, frame, size):
    """Region coordinates -> photo pixels.

    Parameters
    ----------
    region_xy : (N, 2) or (2,) float, region coordinates (+y up).
    frame : (x_left, y_bottom, x_right, y_top) of the camera frame in the region.
    size : (w, h) photo size in pixels.

    Returns
    -------
    (N, 2) or (2,) float64 OpenCV pixels.
    """
    p = np.asarray(region_xy, dtype=np.float64)
    x0, y0, x1, y1 = frame
    w, h = size
    u = (p[..., 0] - x0) / (x1 - x0) * w - 0.5
    v = (y1 - p[..., 1]) / (y1 - y0) * h - 0.5
    return np.stack([u, v], axis=-1)


def pixel_to_region(pixel, frame, size):
    """Photo pixels -> region coordinates (inverse of :func:`region_to_pixel`), same shapes."""
    p = np.asarray(pixel, dtype=np.float64)
    x0, y0, x1, y1 = frame
    w, h = size
    x = x0 + (p[..., 0] + 0.5) / w * (x1 - x0)
    y = y1 - (p[..., 1] + 0.5) / h * (y1 - y0)
    return np.stack([x, y], axis=-1)


def inside_image(pixel, size):
    """(N,) bool (or bool): pixel inside the photo, ``[-0.5, w-0.5] x [-0.5, h-0.5]``."""
    p = np.asarray(pixel, dtype=np.float64)
    w, h = size
    return (p[..., 0] >= -0.5) & (p[..., 0] <= w - 0.5) & (p[..., 1] >= -0.5) & (p[..., 1] <= h - 0.5)


def clip_marker_to_pixel(co, clip_size, photo_size=None):
    """Movie Clip marker position -> photo pixels.

    Parameters
    ----------
    co : (N, 2) or (2,) float, ``MovieTrackingMarker.co``: normalised frame coordinates, (0, 0) the
        bottom-left corner of the frame, (1, 1) the top-right.
    clip_size : (w, h) of the clip in pixels.
    photo_size : (w, h) of the view's photo; the clip is a uniform scale of it (default: same size).

    Returns
    -------
    OpenCV pixels of the photo, same shape as ``co``.
    """
    co = np.asarray(co, dtype=np.float64)
    cw, ch = clip_size
    pw, ph = photo_size or clip_size
    u = co[..., 0] * pw - 0.5
    v = (1.0 - co[..., 1]) * ph - 0.5
    return np.stack([u, v], axis=-1)


def nearest(points, query, radius):
    """Index of the point of ``points (N, 2)`` nearest to ``query (2,)`` within ``radius``, or -1."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return -1
    d = np.linalg.norm(pts - np.asarray(query, dtype=np.float64), axis=1)
    d[~np.isfinite(d)] = np.inf
    i = int(np.argmin(d))
    return i if d[i] <= radius else -1


def error_color(err_px, good=1.0, bad=5.0):
    """RGBA colours for reprojection errors: green at ``<= good`` px, through yellow, red at ``>= bad``.

    Parameters
    ----------
    err_px : (N,) float errors in pixels.

    Returns
    -------
    (N, 4) float32 RGBA in [0, 1].
    """
    e = np.asarray(err_px, dtype=np.float64).reshape(-1)
    s = np.clip((e - good) / max(bad - good, 1e-9), 0.0, 1.0)
    r = np.clip(2.0 * s, 0.0, 1.0)
    g = np.clip(2.0 * (1.0 - s), 0.0, 1.0)
    return np.stack([r, g, np.zeros_like(s), np.ones_like(s)], axis=1).astype(np.float32)
