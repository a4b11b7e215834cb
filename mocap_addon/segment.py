"""Image silhouettes (thesis 5.3): segmentation and a sub-pixel, ordered, closed outline.

Three sources, in order of preference:

* a **mask** per view (white = subject; binary or anti-aliased alpha);
* the difference from a clean **background plate** of the same camera;
* **GrabCut** seeded by the projection of the intermediate model: probable foreground inside the
  projection, probable background in a band around it, background outside a dilation of it.

The segmentation gives the topology: ``cv2.findContours`` links the boundary pixels of the largest
outer region into an ordered closed chain (the edge-linking of 5.3). That chain runs through pixel
*centres* (up to half a pixel inside the true outline), so every point is then moved along the
outline's normal to where a local alpha profile crosses 0.5:

* mask: the Gaussian-smoothed mask itself (its 0.5 level is unbiased for coverage masks and averages
  the staircase of binary ones);
* image (GrabCut / plate): the colour profile across the edge is unmixed between the mean colour just
  inside and just outside (``alpha = (P - P_out).(P_in - P_out) / |P_in - P_out|^2``); for a plate the
  profile is the colour difference from the plate. Points without contrast keep the mask estimate.

The curve is finally resampled uniformly by arc length (default 0.5 px, at least twice as dense as a
model silhouette) and oriented counter-clockwise on the screen like :mod:`.silhouette`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MocapError
from .silhouette import signed_area


@dataclass
class ImageSilhouette:
    """An ordered closed image silhouette.

    Attributes
    ----------
    uv : (M, 2) float64 sub-pixel outline (ideal pinhole pixels), counter-clockwise on the screen.
    mask : (H, W) uint8 the segmentation it came from (255 = subject).
    source : str ``"mask"``, ``"background"`` or ``"grabcut"``.
    view : str
    confident : (M,) bool, optional: the sub-pixel step found the edge in the image itself here
        (automatic segmentation; False where the colours across the outline do not differ, so the
        outline is only the segmentation's guess). None = all confident (masks).
    """

    uv: np.ndarray
    mask: np.ndarray
    source: str = "mask"
    view: str = ""
    confident: np.ndarray | None = None

    @property
    def spacing(self) -> float:
        d = np.linalg.norm(np.diff(np.vstack([self.uv, self.uv[:1]]), axis=0), axis=1)
        return float(d.mean())


# ---------------------------------------------------------------------- curve helpers
def resample_closed(uv, spacing):
    """Resample a closed polyline ``(N, 2)`` uniformly by arc length -> ``(M, 2)``."""
    uv = np.asarray(uv, float)
    seg = np.linalg.norm(np.diff(np.vstack([uv, uv[:1]]), axis=0), axis=1)
    keep = seg > 1e-9
    uv, seg = uv[keep], seg[keep]
    s = np.r_[0.0, np.cumsum(seg)]
    L = s[-1]
    m = max(int(np.ceil(L / spacing)), 8)
    q = np.linspace(0.0, L, m, endpoint=False)
    closed = np.vstack([uv, uv[:1]])
    return np.c_[np.interp(q, s, closed[:, 0]), np.interp(q, s, closed[:, 1])]


def curve_normals(uv, window=2.0):
    """Outward unit normals ``(N, 2)`` of a closed curve counter-clockwise on screen (y down).

    Tangents are central differences over about ``window`` pixels of arc length.
    """
    uv = np.asarray(uv, float)
    n = len(uv)
    step = np.median(np.linalg.norm(np.diff(uv, axis=0), axis=1)) or 1.0
    k = max(1, int(round(window / step)))
    t = np.roll(uv, -k, axis=0) - np.roll(uv, k, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    # counter-clockwise on screen (negative shoelace in y-down coordinates): outward = (-t_y, t_x)
    nrm = np.c_[-t[:, 1], t[:, 0]]
    if signed_area(uv) > 0:
        nrm = -nrm
    return nrm


def _smooth_closed(uv, sigma_pts):
    from scipy.ndimage import gaussian_filter1d

    return gaussian_filter1d(np.asarray(uv, float), sigma_pts, axis=0, mode="wrap")


def _outer_chain(binary):
    """Ordered boundary pixel centres ``(N, 2)`` of the largest outer region (counter-clockwise)."""
    import cv2

    cs, _ = cv2.findContours(binary.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return None
    c = max(cs, key=cv2.contourArea)
    uv = c[:, 0, :].astype(np.float64)
    if len(uv) < 8:
        return None
    if signed_area(uv) > 0:
        uv = uv[::-1]
    return uv


def _sample(img, pts):
    """Bilinear samples of ``img (H, W[, C])`` at pixel positions ``pts (..., 2)``."""
    import cv2

    shp = pts.shape[:-1]
    p = pts.reshape(-1, 2).astype(np.float32)
    n = len(p)
    cols = 1024
    rows = -(-n // cols)
    q = np.zeros((rows * cols, 2), np.float32)
    q[:n] = p
    q = q.reshape(rows, cols, 2)
    out = cv2.remap(img.astype(np.float32), q[..., 0], q[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape((rows * cols,) + img.shape[2:])[:n].reshape(shp + img.shape[2:])


def _level_crossing(prof, offs, level=0.5):
    """Per row of ``prof (N, S)`` (decreasing from inside to outside) the offset where it crosses
    ``level`` nearest to offset 0, linearly interpolated. NaN where there is none."""
    above = prof >= level
    cross = above[:, :-1] & ~above[:, 1:]
    S = len(offs)
    centre = np.argmin(np.abs(offs))
    dist = np.abs(np.arange(S - 1) + 0.5 - centre)
    score = np.where(cross, dist[None, :], np.inf)
    j = np.argmin(score, axis=1)
    ok = np.isfinite(score[np.arange(len(j)), j])
    a = prof[np.arange(len(j)), j]
    b = prof[np.arange(len(j)), j + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.clip((a - level) / (a - b), 0, 1)
    off = offs[j] + f * (offs[j + 1] - offs[j])
    return np.where(ok, off, np.nan)


# ---------------------------------------------------------------------- outline from a mask
def outline_from_alpha(alpha, spacing=0.5, sigma=0.8, search=2.5):
    """Sub-pixel outline of the largest region of an alpha/mask image.

    Parameters
    ----------
    alpha : (H, W) float in [0, 1] (or uint8 0..255): subject coverage.
    spacing : float output point spacing in pixels.
    sigma : float Gaussian smoothing (pixels) before locating the 0.5 level.
    search : float half-length (pixels) of the search along each normal.

    Returns
    -------
    (M, 2) float64 closed outline, counter-clockwise on the screen.
    """
    import cv2

    a = np.asarray(alpha).astype(np.float32)
    if a.max() > 1.0:
        a = a / 255.0
    chain = _outer_chain(a >= 0.5)
    if chain is None:
        raise MocapError("the silhouette mask is empty")
    g = cv2.GaussianBlur(a, (0, 0), sigma) if sigma > 0 else a
    return _refine_chain(chain, lambda pts: _sample(g, pts), spacing, search)


def _refine_chain(chain, sample_alpha, spacing, search, prior=None, with_confidence=False):
    init = resample_closed(_smooth_closed(chain, 1.0), min(spacing, 1.0))
    nrm = curve_normals(init, window=3.0)
    offs = np.arange(-search, search + 1e-9, 0.125)
    pts = init[:, None, :] + offs[None, :, None] * nrm[:, None, :]
    prof = sample_alpha(pts)
    off = _level_crossing(prof, offs)
    located = ~np.isnan(off)                  # the profile itself located the edge here
    if prior is not None:
        off = np.where(np.isnan(off), prior(init, nrm), off)
    # points without a crossing: interpolate the offset from their neighbours
    bad = np.isnan(off)
    if bad.all():
        off = np.zeros(len(init))
    elif bad.any():
        idx = np.arange(len(off))
        off[bad] = np.interp(idx[bad], idx[~bad], off[~bad], period=len(off))
    out = init + off[:, None] * nrm
    uv = resample_closed(out, spacing)
    if not with_confidence:
        return uv
    from scipy.spatial import cKDTree

    # a point is confident when the profile located it and its whole neighbourhood (+-1.5 px) did
    from scipy.ndimage import minimum_filter1d

    step = float(np.median(np.linalg.norm(np.diff(out, axis=0), axis=1))) or 1.0
    ok = minimum_filter1d(located.astype(np.uint8), size=2 * int(np.ceil(1.5 / step)) + 1, mode="wrap") > 0
    return uv, ok[cKDTree(out).query(uv)[1]]


# ---------------------------------------------------------------------- image-based segmentation
def grabcut_segment(image, model_mask, band_px=None, iterations=4, seed=0):
    """GrabCut seeded by the projected intermediate model.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB.
    model_mask : (H, W) bool/uint8 the projection of the intermediate model.
    band_px : int width of the probable-background band (default 3 % of the model's height).

    Returns
    -------
    (H, W) uint8 mask, 255 = subject (largest region, holes kept).
    """
    import cv2

    cv2.setRNGSeed(int(seed))
    m = np.asarray(model_mask) > 0
    if not m.any():
        raise MocapError("the projected model is empty in this view; cannot seed GrabCut")
    ys = np.flatnonzero(m.any(axis=1))
    height = ys[-1] - ys[0] + 1
    band = int(round(band_px)) if band_px else int(max(4, round(0.03 * height)))
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1, 2 * band + 1))
    dil = cv2.dilate(m.astype(np.uint8), ker) > 0
    ero = cv2.erode(m.astype(np.uint8), ker) > 0
    gc = np.full(m.shape, cv2.GC_BGD, np.uint8)
    gc[dil] = cv2.GC_PR_BGD
    gc[m] = cv2.GC_PR_FGD
    gc[ero] = cv2.GC_FGD
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    bgr = np.ascontiguousarray(np.asarray(image)[..., ::-1])
    cv2.grabCut(bgr, gc, None, bgd, fgd, int(iterations), cv2.GC_INIT_WITH_MASK)
    fg = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    return _largest(fg)


def background_difference(image, background, threshold=None):
    """Foreground mask from the colour difference to a clean background plate.

    Returns ``(mask (H, W) uint8, diff (H, W) float32)``. The threshold defaults to a robust noise
    level: the median difference plus 8 MADs (the background is taken to cover most of the frame),
    at least 12 grey levels.
    """
    import cv2

    d = np.linalg.norm(np.asarray(image, np.float32) - np.asarray(background, np.float32), axis=2)
    d = cv2.GaussianBlur(d, (0, 0), 0.7)
    if threshold is None:
        sub = d[::4, ::4]
        med = float(np.median(sub))
        mad = float(np.median(np.abs(sub - med)))
        threshold = max(med + 8.0 * 1.4826 * mad, 12.0)
    fg = d > float(threshold)
    fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
    return _largest(fg), d


def _largest(fg):
    import cv2

    n, lab, stats, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), connectivity=8)
    if n <= 1:
        raise MocapError("segmentation found no subject")
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return (lab == k).astype(np.uint8) * 255


def _unmix_sampler(prof_img, inner=(1.25, 3.0)):
    """Alpha along normals by unmixing a colour profile between its inside and outside ends."""
    def sample(pts):
        P = _sample(prof_img, pts)                     # (N, S, C)
        S = P.shape[1]
        offs = np.linspace(-1, 1, S) * (S - 1) / 2 * 0.125
        ins = (offs <= -inner[0]) & (offs >= -inner[1])
        out = (offs >= inner[0]) & (offs <= inner[1])
        Pin = P[:, ins].mean(axis=1)
        Pout = P[:, out].mean(axis=1)
        dv = Pin - Pout
        den = np.sum(dv * dv, axis=1)
        a = np.einsum("nsc,nc->ns", P - Pout[:, None, :], dv) / np.maximum(den, 1e-9)[:, None]
        a[den < 25.0] = np.nan                          # no contrast (< 5 grey levels): no crossing
        return a
    return sample


def seed_band_px(camera, verts, margin_m=0.025, min_px=3.0):
    """GrabCut band width (pixels) for a model whose surface may be ``margin_m`` metres off: the
    margin projected at the model's median depth in ``camera`` (at least ``min_px``)."""
    z = camera.to_camera(np.asarray(verts, float))[:, 2]
    return max(float(min_px), float(camera.focal * margin_m / np.median(z[z > 0])))


def image_silhouette(view="", mask=None, image=None, background=None, model_mask=None, spacing=0.5,
                     camera=None, band_px=None) -> ImageSilhouette:
    """The image silhouette of one view from the best available source.

    Parameters
    ----------
    mask : (H, W) uint8/float, optional given mask (white = subject).
    image : (H, W, 3) uint8 RGB, optional photo (needed without a mask).
    background : (H, W, 3) uint8 RGB, optional clean plate of the same camera.
    model_mask : (H, W) projected intermediate model (seeds GrabCut when no mask/plate is given).
    spacing : float output spacing, pixels.
    camera : Camera, optional; if it has lens distortion the outline is undistorted to ideal pixels.
    band_px : float, optional GrabCut band around the projected model (see :func:`seed_band_px`;
        default 3 % of the projection's height).
    """
    confident = None
    if mask is not None:
        m = np.asarray(mask)
        if m.ndim == 3:
            m = m[..., 0]
        uv = outline_from_alpha(m, spacing)
        seg, source = ((m.astype(np.float32) / (255.0 if m.max() > 1 else 1.0)) >= 0.5).astype(np.uint8) * 255, "mask"
    else:
        if image is None:
            raise MocapError(f"view {view!r} has neither a mask nor an image for the silhouette")
        img = np.asarray(image, np.float32)
        if background is not None:
            seg, _ = background_difference(image, background)
            prof = img - np.asarray(background, np.float32)
            source = "background"
        else:
            if model_mask is None:
                raise MocapError(f"view {view!r}: automatic segmentation needs the projected model or a "
                                 "background plate")
            seg = grabcut_segment(image, model_mask, band_px=band_px)
            prof = img
            source = "grabcut"
        chain = _outer_chain(seg > 0)
        if chain is None:
            raise MocapError(f"view {view!r}: segmentation found no subject")
        import cv2

        prof = cv2.GaussianBlur(prof, (0, 0), 0.6)
        gm = cv2.GaussianBlur((seg > 0).astype(np.float32), (0, 0), 0.8)
        uv, confident = _refine_chain(chain, _unmix_sampler(prof), spacing, 2.0, with_confidence=True,
                           prior=lambda p, n: _level_crossing(
                               _sample(gm, p[:, None, :] + np.arange(-2, 2.01, 0.125)[None, :, None] * n[:, None, :]),
                               np.arange(-2, 2.01, 0.125)))
    if camera is not None and np.any(camera.dist):
        from .camera import undistort_pixels

        uv = undistort_pixels(uv, camera.K, camera.dist)
    return ImageSilhouette(uv=uv, mask=seg, source=source, view=view, confident=confident)
