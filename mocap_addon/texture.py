"""Texture learning (thesis 7.4): back-project the pre-positioned puppet into each camera's frame.

For every camera the vertices of the posed mesh are projected into that camera's image (the
*texture image*); a vertex is *visible* when it lies in front of the camera, inside the image and not
behind other surface (depth test against a z-buffer of the whole mesh). A triangle can take its
texture from a camera when its three vertices are visible there and it faces that camera. The
renderer paints each view with its own camera's texture first and uses the other cameras only for
surfaces the own camera never saw (illumination consistency, 7.4); surfaces no camera saw get the mean
colour of their body part. :class:`TextureLearner` refreshes the texture images every ``every``
frames.

Also here: :func:`rasterize`, a vectorised numpy z-buffer (depth + face id per pixel, OpenCV pixel
centres) used for the visibility test and by the CPU reference renderer.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .errors import MocapError


# ---------------------------------------------------------------------------------- z-buffer
def rasterize(uv, z, faces, size, face_subset=None):
    """Z-buffer of a triangle mesh in image space.

    Parameters
    ----------
    uv : (V, 2) float vertex pixels (OpenCV: pixel (i, j) has its centre at x=i, y=j).
    z : (V,) float camera-frame depths (metres); triangles with a vertex at z <= 0 are skipped.
    faces : (F, 3) int triangles.
    size : (w, h) image size.
    face_subset : (F,) bool, optional — rasterise only these faces.

    Returns
    -------
    depth : (h, w) float64, perspective-correct camera depth of the nearest surface (inf = none).
    face : (h, w) int64, index of that triangle (-1 = none).
    bary : (h, w, 3) float64 perspective-correct barycentric coordinates of the pixel centre.

    A pixel belongs to a triangle when its centre lies inside it (top-left ties not resolved: edges
    shared by two triangles may be claimed by either — harmless for depth tests).
    """
    w, h = size
    uv = np.asarray(uv, float)
    z = np.asarray(z, float)
    faces = np.asarray(faces)
    fid = np.arange(len(faces))
    ok = np.all(z[faces] > 0, axis=1) & np.all(np.isfinite(uv[faces]).reshape(len(faces), -1), axis=1)
    if face_subset is not None:
        ok &= face_subset
    fid = fid[ok]
    P = uv[faces[fid]]  # (F, 3, 2)
    lo = np.ceil(P.min(axis=1) - 1e-9).astype(np.int64)
    hi = np.floor(P.max(axis=1) + 1e-9).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [w - 1, h - 1])
    keep = np.all(hi >= lo, axis=1)
    fid, P, lo, hi = fid[keep], P[keep], lo[keep], hi[keep]
    ext = np.max(hi - lo + 1, axis=1)
    d0 = P[:, 1] - P[:, 0]
    d1 = P[:, 2] - P[:, 0]
    area = d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0]
    good = np.abs(area) > 1e-12
    fid, P, lo, ext, area = fid[good], P[good], lo[good], ext[good], area[good]
    pix_all, z_all, f_all, b_all = [], [], [], []
    invz = 1.0 / z[faces[fid]]  # (F, 3)
    # bucket triangles by bounding-box extent (powers of two) and test a dense grid per bucket
    sizes = 1 << np.ceil(np.log2(np.maximum(ext, 1))).astype(np.int64)
    for s in np.unique(sizes):
        sel = np.flatnonzero(sizes == s)
        for chunk in np.array_split(sel, max(1, int(len(sel) * s * s // 2_000_000) + 1)):
            if len(chunk) == 0:
                continue
            g = np.arange(s)
            gx = lo[chunk, 0][:, None, None] + g[None, None, :]
            gy = lo[chunk, 1][:, None, None] + g[None, :, None]
            gx, gy = np.broadcast_arrays(gx, gy)
            Pc = P[chunk]
            px = gx - Pc[:, 0, 0][:, None, None]
            py = gy - Pc[:, 0, 1][:, None, None]
            a = area[chunk][:, None, None]
            e0 = Pc[:, 1] - Pc[:, 0]
            e1 = Pc[:, 2] - Pc[:, 0]
            l1 = (px * e1[:, 1][:, None, None] - py * e1[:, 0][:, None, None]) / a
            l2 = (e0[:, 0][:, None, None] * py - e0[:, 1][:, None, None] * px) / a
            l0 = 1.0 - l1 - l2
            eps = -1e-9
            inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps) & (gx < w) & (gy < h)
            k, yy, xx = np.nonzero(inside)
            L = np.stack([l0[k, yy, xx], l1[k, yy, xx], l2[k, yy, xx]], axis=1)
            iz = invz[chunk][k]
            wz = L * iz
            zz = 1.0 / wz.sum(axis=1)
            pix_all.append(gy[k, yy, xx] * w + gx[k, yy, xx])
            z_all.append(zz)
            f_all.append(fid[chunk][k])
            b_all.append(wz * zz[:, None])
    depth = np.full(h * w, np.inf)
    face = np.full(h * w, -1, dtype=np.int64)
    bary = np.zeros((h * w, 3))
    if pix_all:
        pix = np.concatenate(pix_all)
        zz = np.concatenate(z_all)
        ff = np.concatenate(f_all)
        bb = np.concatenate(b_all)
        order = np.lexsort((zz, pix))
        pix, zz, ff, bb = pix[order], zz[order], ff[order], bb[order]
        first = np.ones(len(pix), dtype=bool)
        first[1:] = pix[1:] != pix[:-1]
        depth[pix[first]] = zz[first]
        face[pix[first]] = ff[first]
        bary[pix[first]] = bb[first]
    return depth.reshape(h, w), face.reshape(h, w), bary.reshape(h, w, 3)


def vertex_visibility(camera, verts, faces, tol=0.01, depth=None):
    """Which vertices a camera sees.

    Parameters
    ----------
    camera : Camera
    verts : (V, 3) posed world vertices (metres); faces : (F, 3) triangles.
    tol : float, depth tolerance in metres: a vertex up to ``tol + 2 z / f`` (two pixel footprints) behind
        the z-buffer at its pixel is visible.
    depth : (h, w) float, optional precomputed z-buffer (e.g. from the GPU renderer).

    Returns
    -------
    uv : (V, 2) float64 pixels; visible : (V,) bool.
    """
    uv, z = camera.project(verts, with_depth=True)
    if depth is None:
        depth = rasterize(uv, z, faces, camera.size)[0]
    w, h = camera.size
    inside = (z > 0) & camera.in_image(np.nan_to_num(uv, nan=-10.0))
    vis = np.zeros(len(verts), dtype=bool)
    idx = np.flatnonzero(inside)
    u = np.clip(np.rint(uv[idx]).astype(np.int64), 0, [w - 1, h - 1])
    # depth of the surface at the vertex's pixel; the tolerance grows with the pixel footprint
    # (a sloped surface changes depth by about a footprint per pixel)
    zbuf = depth[u[:, 1], u[:, 0]]
    tol_eff = tol + 2.0 * z[idx] / camera.focal
    vis[idx] = z[idx] <= zbuf + tol_eff
    return uv, vis


@dataclass
class TextureSet:
    """Per-camera texture images and texture coordinates learned at one frame.

    Attributes
    ----------
    images : list of (h_c, w_c, 3) uint8 RGB frames (row 0 = top), one per camera.
    uv : (C, V, 2) float32 texture coordinates = OpenCV pixels of each vertex in camera c's frame.
    face_visible : (C, F) bool, triangle fully visible and front-facing in camera c.
    face_area : (C, F) float32 projected area in pixels (0 where not visible): the source ranking.
    part_color : (P, 3) float32 mean RGB (0..1) of each body part's visible texture (fallback).
    frame : int frame the textures were learned at.
    owner : None (image ``c`` is camera ``c``'s, the usual case) or (N,) int camera of each image, for
        sets holding several images per camera (:class:`AnchorBank`); ``images``, ``uv``,
        ``face_visible`` and ``face_area`` then have N rows. -1 = an image of no tracking camera (a
        capture still, :func:`still_textures`).
    rank : None (all equal) or (N,) int priority tier of each image (lower first): a triangle takes
        its texture from the lowest tier that saw it (:meth:`sources`).
    px_per_m : None or (N,) float, pixels per metre at the subject in each image (NaN = unknown: the
        renderer takes it from the image's camera); set for images of no tracking camera (stills).
    """

    images: list
    uv: np.ndarray
    face_visible: np.ndarray
    face_area: np.ndarray
    part_color: np.ndarray
    frame: int = 0
    owner: np.ndarray | None = None
    rank: np.ndarray | None = None
    px_per_m: np.ndarray | None = None

    def sources(self, view: int) -> np.ndarray:
        """(F,) int texture source image of each triangle when rendering camera ``view``: within the
        lowest :attr:`rank` tier that saw the triangle, the view's own image (with :attr:`owner`, the
        first of its images that did), else the image that saw it largest; -1 where no image saw it
        (fallback colour)."""
        area = self.face_area
        N, F = area.shape
        owner = np.arange(N) if self.owner is None else np.asarray(self.owner)
        rank = np.zeros(N, np.int64) if self.rank is None else np.asarray(self.rank)
        src = np.full(F, -1, np.int64)
        for r in np.unique(rank):
            idx = np.flatnonzero(rank == r)
            own = idx[owner[idx] == view]
            best = _largest(area[idx])
            choice = np.where(best >= 0, idx[np.maximum(best, 0)], -1)
            if len(own):
                vis = self.face_visible[own]
                choice = np.where(vis.any(axis=0), own[np.argmax(vis, axis=0)], choice)
            src = np.where(src < 0, choice, src)
        return src

    def cross_sources(self, view: int) -> np.ndarray:
        """(F,) int texture source of each triangle *from another camera* when rendering camera
        ``view``: the image of a camera other than ``view`` that saw the triangle whole and largest;
        -1 where no other camera did. Rendered into ``view``, such a texture was painted from another
        viewpoint, so it matches ``view``'s image only at the right pose (the cross-view term,
        ``GPUPartRenderer.set_cross``)."""
        owner = np.arange(len(self.face_area)) if self.owner is None else np.asarray(self.owner)
        return _largest(np.where(self.face_visible & (owner != view)[:, None], self.face_area, 0.0))


def _largest(area):
    """(F,) int row of each column's largest entry of ``area`` (n, F), -1 where none is positive."""
    best = np.argmax(area, axis=0)
    return np.where(area[best, np.arange(area.shape[1])] > 0, best, -1)


def learn_textures(cameras, images, verts, faces, vertex_parts=None, n_parts=15, frame=0, depth=None,
                   tol=0.01) -> TextureSet:
    """Back-project the posed puppet into each camera's frame (thesis 7.4).

    Parameters
    ----------
    cameras : list[Camera]; images : list of (h, w, 3) uint8 RGB, same order.
    verts : (V, 3) posed world vertices of the pre-positioned (or tracked) puppet.
    faces : (F, 3) int triangles.
    vertex_parts : (V,) int part id per vertex (``Rig.vertex_parts()``) for the fallback colours.
    depth : list of (h, w) z-buffers per camera, optional (default: numpy :func:`rasterize`).
    tol : depth tolerance (metres).

    Returns
    -------
    TextureSet
    """
    if len(cameras) != len(images):
        raise MocapError(f"texture learning got {len(cameras)} cameras but {len(images)} images")
    faces = np.asarray(faces)
    C, V, F = len(cameras), len(verts), len(faces)
    uvs = np.zeros((C, V, 2), np.float32)
    fvis = np.zeros((C, F), bool)
    farea = np.zeros((C, F), np.float32)
    col_sum = np.zeros((n_parts, 3))
    col_n = np.zeros(n_parts)
    for c, (cam, img) in enumerate(zip(cameras, images)):
        img = np.asarray(img)
        if img.shape[:2] != (cam.size[1], cam.size[0]):
            raise MocapError(f"view {cam.name}: frame is {img.shape[1]}x{img.shape[0]} but the camera "
                             f"is {cam.size[0]}x{cam.size[1]}")
        uv, vis = vertex_visibility(cam, verts, faces, tol, None if depth is None else depth[c])
        uvs[c] = np.nan_to_num(uv, nan=-1.0)
        P = uv[faces]
        a = 0.5 * ((P[:, 1, 0] - P[:, 0, 0]) * (P[:, 2, 1] - P[:, 0, 1])
                   - (P[:, 1, 1] - P[:, 0, 1]) * (P[:, 2, 0] - P[:, 0, 0]))
        # front-facing: outward normal towards the camera
        X = verts[faces]
        n = np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0])
        front = np.einsum("fi,fi->f", n, cam.center - X.mean(axis=1)) > 0
        ok = np.all(vis[faces], axis=1) & front & np.isfinite(a)
        fvis[c] = ok
        farea[c] = np.where(ok, np.abs(np.nan_to_num(a)), 0.0)
        if vertex_parts is not None and np.any(vis):
            iv = np.flatnonzero(vis)
            px = np.clip(np.rint(uv[iv]).astype(int), 0, [cam.size[0] - 1, cam.size[1] - 1])
            rgb = img[px[:, 1], px[:, 0], :3] / 255.0
            np.add.at(col_sum, vertex_parts[iv], rgb)
            np.add.at(col_n, vertex_parts[iv], 1)
    mean_all = col_sum.sum(0) / max(col_n.sum(), 1)
    part_color = np.where(col_n[:, None] > 0, col_sum / np.maximum(col_n, 1)[:, None], mean_all)
    return TextureSet(images=[np.asarray(i)[..., :3].astype(np.uint8) for i in images], uv=uvs,
                      face_visible=fvis, face_area=farea, part_color=part_color.astype(np.float32),
                      frame=int(frame))


class TextureLearner:
    """Refresh the textures every ``every`` frames (thesis 7.4: "updated once every few frames").

    >>> learner = TextureLearner(cameras, faces, vertex_parts, every=10)
    >>> if learner.update(frame, posed_verts, images):   # True when re-learned
    ...     renderer.set_textures(learner.textures)
    """

    def __init__(self, cameras, faces, vertex_parts=None, every=10, tol=0.01):
        if every < 1:
            raise MocapError(f"texture refresh interval must be at least 1 frame, got {every}")
        self.cameras, self.faces, self.vertex_parts = list(cameras), np.asarray(faces), vertex_parts
        self.every, self.tol = int(every), tol
        self.textures: TextureSet | None = None

    def due(self, frame: int) -> bool:
        return self.textures is None or frame - self.textures.frame >= self.every

    def update(self, frame, verts, images, force=False, depth=None) -> bool:
        """Re-learn when due (or ``force``). ``images``: list in camera order or dict name -> image."""
        if not (force or self.due(frame)):
            return False
        if isinstance(images, dict):
            images = [images[c.name] for c in self.cameras]
        self.textures = learn_textures(self.cameras, images, verts, self.faces, self.vertex_parts,
                                       frame=frame, depth=depth, tol=self.tol)
        return True


def px_per_m(camera, centre) -> float:
    """Pixels per metre in ``camera``'s image at a point ``centre`` (3,): focal over its depth."""
    return camera.focal / max(float(camera.R[2] @ np.asarray(centre, float) + camera.t[2]), 1e-3)


def _crop(img, uv, faces, keep, area, pad):
    """Crop ``img`` to the pixels of the triangles ``keep`` (+ ``pad``).

    Returns (cropped image, (V, 2) float32 uv in the crop, keep, (F,) float32 area where kept)."""
    h, w = img.shape[:2]
    used = uv[np.unique(faces[keep])]
    lo = np.clip(np.floor(used.min(axis=0)) - pad, 0, [w - 1, h - 1]).astype(int)
    hi = np.clip(np.ceil(used.max(axis=0)) + pad + 1, lo + 1, [w, h]).astype(int)
    return (np.array(img[lo[1]:hi[1], lo[0]:hi[0]]), (uv - lo.astype(np.float32)).astype(np.float32), keep,
            np.where(keep, area, 0.0).astype(np.float32))


def still_textures(cameras, images, verts, faces, vertex_parts=None, n_parts=15, owners=None, interest=None,
                   scales=None, crop_pad=4, tol=0.01) -> TextureSet:
    """Beyond the thesis: texture from the capture stills, for the tracker's anchor.

    The stills are the photos the subject model was built from: the model at its stance pose fits
    them to sub-pixel silhouette error, and 4-6 wide-baseline views see nearly all of the body, so
    this texture sits where it belongs on the surface and does not drift as tracking goes on.

    Parameters
    ----------
    cameras : list[Camera] of the stills (calibrated, in the model frame); images : (h, w, 3) uint8
        RGB stills in the same order.
    verts : (V, 3) the subject model at the stills' pose (the subject rig's rest pose after
        build-model); faces : (F, 3) the renderer's triangles.
    owners : (C,) int, the tracking camera each still was taken by (its video), -1 for none.
    interest : (F,) bool, the triangles kept (e.g. the tracked arms'); None = all.
    scales : (C,) float <= 1, optional downscale of each still (the uv follow), so large photos cost no
        more atlas than the video.

    Returns
    -------
    TextureSet with :attr:`~TextureSet.owner` = ``owners``, images cropped to the kept triangles;
    stills that see none of them are dropped.
    """
    import cv2

    images = [np.asarray(i)[..., :3] for i in images]
    if scales is not None:
        cams, imgs = [], []
        for c, im, s in zip(cameras, images, scales):
            if s < 1.0:
                c = c.scaled(float(s))
                im = cv2.resize(im, tuple(c.size), interpolation=cv2.INTER_AREA)
            cams.append(c)
            imgs.append(im)
        cameras, images = cams, imgs
    faces = np.asarray(faces)
    ts = learn_textures(cameras, images, verts, faces, vertex_parts, n_parts, frame=-1, tol=tol)
    owners = np.full(len(cameras), -1, np.int64) if owners is None else np.asarray(owners, np.int64)
    keep = ts.face_visible if interest is None else ts.face_visible & np.asarray(interest, bool)[None]
    used = [c for c in range(len(cameras)) if keep[c].any()]
    if not used:
        raise MocapError("none of the stills sees the tracked parts: no still texture for the anchor", where="stills")
    E = [(int(owners[c]), *_crop(ts.images[c], ts.uv[c], faces, keep[c], ts.face_area[c], crop_pad)) for c in used]
    centre = np.asarray(verts, float).mean(axis=0)
    scale = [px_per_m(cameras[c], centre) for c in used]
    return TextureSet(images=[e[1] for e in E], uv=np.array([e[2] for e in E], np.float32),
                      face_visible=np.array([e[3] for e in E]), face_area=np.array([e[4] for e in E], np.float32),
                      part_color=ts.part_color, frame=-1, owner=np.array([e[0] for e in E], np.int64),
                      px_per_m=np.array(scale, np.float64))


def match_colours(stills: TextureSet, ref: TextureSet, max_gain=2.0) -> TextureSet:
    """The stills' texture with its colours scaled to a reference set's (the first video frame's).

    One gain per RGB channel, least squares through the origin between the two sets' body-part mean
    colours (:attr:`TextureSet.part_color`), clipped to ``1/max_gain .. max_gain``: photos and video
    taken with other exposure or white balance then compare in the same units.

    Returns a new TextureSet (images scaled and rounded to uint8, part colours scaled)."""
    a = np.asarray(stills.part_color, np.float64)
    b = np.asarray(ref.part_color, np.float64)
    gain = np.clip((a * b).sum(axis=0) / np.maximum((a * a).sum(axis=0), 1e-9), 1.0 / max_gain, max_gain)
    images = [np.clip(np.rint(np.asarray(im, np.float64) * gain), 0, 255).astype(np.uint8) for im in stills.images]
    return replace(stills, images=images, part_color=(a * gain).astype(np.float32))


class AnchorBank:
    """Beyond the thesis: an anchor texture that grows over the take.

    The tracker's anchor (``TrackOptions.anchor``) is a texture that never drifts. Learned on the
    first frame alone it covers only the surface the cameras saw then: an arm that turns later shows
    triangles the anchor never saw, which fall back to a flat part colour. The bank keeps the first
    frame's texture set and adds a later set (a *keyframe*) when it shows enough triangles of
    interest that no keyframe showed that camera yet; each triangle keeps the texture of the first
    keyframe in which the camera saw it, so it is anchored once, where it appeared, and not re-learned.

    Parameters
    ----------
    faces : (F, 3) int, the triangles the texture sets are learned on (to crop the images).
    max_keyframes : int >= 1, keyframes kept (1 = the first frame's texture only).
    min_new : float, fraction of the triangles of interest a camera sees that must be new to it for
        a frame to become a keyframe.
    interest : (F,) bool, the triangles that count (e.g. the tracked arms'); None = all.
    crop_pad : int, pixels kept around each keyframe image's used region (the images are cropped to
        it, so many keyframes fit one texture atlas).
    max_rows : int, no keyframe is added once the cropped images would stack higher than this (the
        renderer's atlas; GPUs and llvmpipe allow 16384).
    base : TextureSet or None, beyond the thesis: texture from the capture stills
        (:func:`still_textures`), held for good beside the keyframes.
    base_first : bool, the stills' texture comes before the keyframes' (and a camera's keyframe
        counts only triangles no still saw); False = after them, for the triangles no keyframe saw,
        instead of the flat part colour.
    """

    def __init__(self, faces, max_keyframes=8, min_new=0.05, interest=None, crop_pad=4, max_rows=16000,
                 base=None, base_first=False):
        self.faces = np.asarray(faces)
        self.base, self.base_first = base, bool(base_first)
        self.max_rows = int(max_rows)
        self.rows = 0 if base is None else sum(im.shape[0] + 4 for im in base.images)
        if int(max_keyframes) < 1:
            raise MocapError(f"the anchor needs at least 1 keyframe, got {max_keyframes}")
        self.max_keyframes, self.min_new, self.crop_pad = int(max_keyframes), float(min_new), int(crop_pad)
        self.interest = None if interest is None else np.asarray(interest, bool)
        self.keyframes = []          # per keyframe (frame, [entries]); an entry is
        #                              (camera, cropped image, uv (V, 2) in the crop, new (F,), area (F,))
        self.part_color = None       # (P, 3) the first keyframe's part colours (the fallback)
        self.covered = None          # (C, F) bool: some keyframe shows the triangle to that camera
        self._merged = None

    @property
    def frames(self) -> list:
        """Frame number of each keyframe."""
        return [k[0] for k in self.keyframes]

    def update(self, ts: TextureSet) -> bool:
        """Offer the set just learned (at the tracked pose); True when it became a keyframe. Only the
        cropped images are kept."""
        vis = ts.face_visible
        if self.covered is None:
            new = vis.copy()
            if self.base is not None and self.base_first:
                new &= ~self.base.face_visible.any(axis=0)[None]
        else:
            if len(self.keyframes) >= self.max_keyframes:
                return False
            new = vis & ~self.covered
            counts = np.ones(vis.shape[1], bool) if self.interest is None else self.interest
            seen = np.maximum((vis & counts).sum(axis=1), 1)
            if not np.any((new & counts).sum(axis=1) >= self.min_new * seen):
                return False
        entries = [(c, *_crop(img, ts.uv[c], self.faces, new[c], ts.face_area[c], self.crop_pad))
                   for c, img in enumerate(ts.images) if new[c].any()]
        rows = sum(e[1].shape[0] + 4 for e in entries)   # + the atlas's 2-pixel padding above and below
        if self.keyframes and self.rows + rows > self.max_rows:
            return False
        self.rows += rows
        if not self.keyframes:
            self.part_color = ts.part_color
        self.keyframes.append((ts.frame, entries))
        self.covered = new if self.covered is None else self.covered | new
        self._merged = None
        return True

    def texture_set(self) -> TextureSet:
        """The keyframes as one :class:`TextureSet` with :attr:`TextureSet.owner` (images cropped)."""
        if self._merged is None:
            if not self.keyframes:
                raise MocapError("the anchor bank is empty: update() it with the first frame's textures")
            E = [e for k in self.keyframes for e in k[1]]
            rank = [0] * len(E)
            scale = [np.nan] * len(E)
            if self.base is not None:
                b = self.base
                E += [(int(b.owner[i]), b.images[i], b.uv[i], b.face_visible[i], b.face_area[i])
                      for i in range(len(b.images))]
                rank = [int(self.base_first)] * len(rank) + [int(not self.base_first)] * len(b.images)
                scale += list(b.px_per_m) if b.px_per_m is not None else [np.nan] * len(b.images)
            frame, part_color = self.keyframes[0][0], self.part_color
            self._merged = TextureSet(images=[e[1] for e in E], uv=np.array([e[2] for e in E], np.float32),
                                      face_visible=np.array([e[3] for e in E]),
                                      face_area=np.array([e[4] for e in E], np.float32), part_color=part_color,
                                      frame=frame, owner=np.array([e[0] for e in E], np.int64),
                                      rank=np.array(rank, np.int64) if self.base is not None else None,
                                      px_per_m=np.array(scale) if self.base is not None else None)
        return self._merged
