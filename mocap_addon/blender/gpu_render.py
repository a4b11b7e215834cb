"""The tracker's eyes: the textured puppet rendered with Blender's ``gpu`` module (thesis 7.4-7.7).

:class:`GPUPartRenderer` implements :class:`mocap_addon.criterion.PartRenderer`.

How one part search runs (``begin_part`` then many ``evaluate`` calls):

* Geometry lives on the GPU once: a triangle-soup vertex buffer (rest positions, the 4 strongest
  bones and weights of every corner, the triangle's body-part label) shared by all views, plus one
  small per-view buffer of texture coordinates (re-uploaded only when the textures are refreshed).
* Skinning runs in the vertex shader: bone matrices of ``K`` hypotheses are one float texture
  (row = hypothesis) and the part is drawn instanced, ``gl_InstanceID`` = hypothesis. Rigid
  skinning by the dominant bone (the thesis) or linear blend (``rigid=False``).
* ``begin_part`` renders the static rest of the body (every triangle not touched by a moving bone)
  once per view into a depth/label texture over the part's region of interest (the image box of the
  sphere the part can reach), with a shader that writes nothing else (``gpu_shaders`` mode 'zl').
  Which triangles move, score and occlude depends on the searched bones and scored parts alone and
  is kept per pair (``_selection``).
* ``evaluate`` renders only the moving triangles, each hypothesis and view into its own tile of one
  framebuffer, tight around that hypothesis' projected bone boxes. The fragment shader compares its
  depth with the static depth texture (exact occlusion by the rest of the body; the part's own
  self-occlusion by the depth buffer), samples the texture atlas bilinearly, fetches the real pixel
  and writes ``(|synt - real| * visible, visible, in_mask)``. Moving triangles that are not scored
  (the forearm and hand while the upper arm is searched) are drawn first with a shader that only
  writes depth and zeros, so they occlude exactly but cost no texture work (a scored fragment at
  exactly their depth loses). These two shaders do not discard (the clip distances cut each
  hypothesis' triangles to its tile), so llvmpipe can test depth before shading. A second pass sums
  blocks of 16x16 pixels on the GPU, so the read-back is a few hundred bytes per hypothesis. One
  call = one pass.
* With the edge term on (``set_edges``, beyond the thesis) the pass is read back whole instead and
  each tile's outline pixels (visible part pixels beside a pixel the part's projection misses) are
  scored on the CPU against the frame's gradient across the outline.

Projection: ``gpu_util.view_projection`` reproduces ``Camera.project`` (OpenCV pixel centres).
"""
from __future__ import annotations

import numpy as np

from ..criterion import DEFAULT_OCCLUSION_PENALTY, EvalResult, SkinningPlan, combine, subtree
from ..errors import MocapError
from ..rig import PARTS
from ..mesh_lod import cluster_faces, rigid_groups, simplify_faces
from ..skeleton import forward_kinematics, rest_matrices, skin, skinning_matrices
from ..texture import learn_textures, px_per_m
from . import gpu_shaders
from .gpu_util import float_texture, init_gpu, matrix_to_gpu, view_projection

EMPTY_Z = 1e30
ALIGN = 8
BLOCK = 16
PAD = 2
EDGE_SIGMA_PX = 0.8
"""Gaussian smoothing (pixels) of the grey frame before its gradient is taken for the edge term."""
EDGE_MARGIN_PX = 8
"""Rows of margin read (and cleared) around the drawn tiles' rows for the edge term (``_edge_sums``: its
outline smoothing and erosion reach 6 px), so those rows see what a pass drawing every tile sees."""
DIRECT_READ_PX = 256 * 256
"""Passes up to this many framebuffer pixels are read back whole and summed on the CPU (no GPU
reduction pass): on llvmpipe one pass's extra flush costs more than reading ~1 MB back."""
BACKGROUND_MATCH = (6.0, 20.0)
"""(lo, hi) colour distance to a background plate (0..255, mean over RGB) for a full / no match."""
_BG_OFF = (0.0, 0.0, 1.0)  # the shader's bgparams.xyz with the background term off


LOD_MAX_M = 0.01
"""Upper bound of the simplification tolerance in metres, whatever the views' resolution."""
_LOD_CACHE = {}


def _simplified(rig, groups, tol):
    """``simplify_faces`` of the rig's mesh, cached per (mesh, groups, tolerance) for the process."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    for a in (rig.verts, rig.faces, groups):
        h.update(np.ascontiguousarray(a).tobytes())
    key = (h.hexdigest(), round(float(tol), 7))
    f = _LOD_CACHE.get(key)
    if f is None:
        if len(_LOD_CACHE) > 8:
            _LOD_CACHE.clear()
        f = _LOD_CACHE[key] = simplify_faces(rig.verts, rig.faces, groups, tol)
    return f


DETAIL_SIGMA_M = 0.0135
"""Gaussian sigma of the anchor's detail term, in metres on the subject (1.35 cm: about 3 pixels on
bench/tracker.py's 640x480 views): the high-pass keeps structure finer than this (the clothing's
pattern, the hand) and drops smooth shading. Each image's sigma in pixels is this times its pixels
per metre at the subject, so the term means the same at any resolution or lens."""


def highpass(img, sigma):
    """(h, w) float32: the mean-RGB grey of ``img`` (uint8) minus its Gaussian blur, 0..1 units."""
    import cv2
    g = np.asarray(img, np.float32)[..., :3].mean(axis=2) / 255.0
    return g - cv2.GaussianBlur(g, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)


def _stack_images(images, hp=None):
    """Texture atlas of a texture set's images: (H, W, 4) float32 (GL order, row 0 = bottom) and the
    first atlas row of each camera's image (camera c at rows ``[row0_c, row0_c + h + 2 PAD)``).
    ``hp``: None, or per image the sigma (pixels) of the :func:`highpass` the alpha channel then holds
    (else 1)."""
    imgs = [np.pad(np.asarray(i)[::-1, :, :3], ((PAD, PAD), (PAD, PAD), (0, 0)), mode="edge") for i in images]
    W = max(i.shape[1] for i in imgs)
    H = sum(i.shape[0] for i in imgs)
    atlas = np.zeros((H, W, 4), np.float32)
    atlas[..., 3] = 1.0
    row0, r = [], 0
    for j, i in enumerate(imgs):
        row0.append(r)
        atlas[r:r + i.shape[0], :i.shape[1], :3] = i / 255.0
        if hp is not None:
            atlas[r:r + i.shape[0], :i.shape[1], 3] = highpass(i, hp[j])
        r += i.shape[0]
    return atlas, row0


def _face_labels(vertex_parts, faces):
    """(F,) part id per triangle: the part of the majority of its corners (first corner on ties)."""
    p = vertex_parts[faces]
    lab = p[:, 0].copy()
    lab[p[:, 1] == p[:, 2]] = p[p[:, 1] == p[:, 2], 1]
    return lab


_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
"""4-neighbourhood structuring element (the edge term's outline test)."""


def _tile_sums(img, nrows, th, ncols, tw):
    """(nrows * ncols, 3) float64 sums of channels 0-2 (the criterion's: error, visible, in mask) of the
    ``th x tw`` tiles of ``img`` ((nrows th, ncols tw, 4)), tile order row-major. Summing one axis at a
    time, the rows first (in float64 straight from the float32 pixels, all four channels: no strided
    copy), is ~15x faster than numpy's two-axis reduction; both sums run row by row, column by column."""
    t = np.add.reduce(img.reshape(nrows, th, ncols * tw * 4), axis=1, dtype=np.float64)
    return t.reshape(nrows, ncols, tw, 4).sum(axis=2)[..., :3].reshape(-1, 3)


def _top4(weights):
    """Indices and normalised weights of the 4 strongest bones: ((V, 4) float32, (V, 4) float32)."""
    W = np.asarray(weights, dtype=np.float64)
    n = min(4, W.shape[1])
    idx = np.argsort(-W, axis=1)[:, :n]
    w = np.take_along_axis(W, idx, axis=1)
    w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    if n < 4:
        idx = np.hstack([idx, np.zeros((len(W), 4 - n), int)])
        w = np.hstack([w, np.zeros((len(W), 4 - n))])
    return idx.astype(np.float32), w.astype(np.float32)


def _local_order(tri):
    """Cache-friendly order of triangles ``tri`` ((F, 3) vertex indices): the triangles sorted by their
    lowest vertex index, the vertices renumbered in order of first use. Returns (vertex ids (n,) in the
    new order, (F, 3) int32 indices into them). llvmpipe shades the vertices of a draw through a small
    cache keyed by index, so nearby triangles sharing nearby indices are shaded once (about 13 % of a
    batched pass's time, README)."""
    tri = tri[np.argsort(tri.min(axis=1), kind="stable")]
    flat = tri.ravel()
    u, first = np.unique(flat, return_index=True)
    vid = u[np.argsort(first)]
    new = np.empty(int(flat.max()) + 1 if len(flat) else 0, np.int64)
    new[vid] = np.arange(len(vid))
    return vid, new[flat].reshape(-1, 3).astype(np.int32)


def _vertex_buffer(fmt, data):
    """GPUVertBuf of format ``fmt`` filled from ``data`` {attribute: (n, k) array}."""
    import gpu

    vbo = gpu.types.GPUVertBuf(fmt, len(next(iter(data.values()))))
    for k, a in data.items():
        vbo.attr_fill(k, a)
    return vbo


def _ordered_batch(fmt, data, tri):
    """GPUBatch of triangles ``tri`` ((F, 3) indices into the rows of ``data`` {attribute: array}) in a
    vertex buffer of its own holding only the vertices they use, in :func:`_local_order`."""
    vid, idx = _local_order(tri)
    return _indexed_batch(_vertex_buffer(fmt, {k: np.ascontiguousarray(a[vid]) for k, a in data.items()}), idx)


def _indexed_batch(vbo, idx):
    import gpu

    return gpu.types.GPUBatch(type="TRIS", buf=vbo, elem=gpu.types.GPUIndexBuf(type="TRIS", seq=idx))


class _Target:
    """An offscreen framebuffer with float colour attachments and a depth buffer."""

    def __init__(self, w, h, n_color=1):
        import gpu

        self.w, self.h = int(w), int(h)
        self.color = [gpu.types.GPUTexture((self.w, self.h), format="RGBA32F") for _ in range(n_color)]
        self.depth = gpu.types.GPUTexture((self.w, self.h), format="DEPTH_COMPONENT32F")
        self.fb = gpu.types.GPUFrameBuffer(depth_slot=self.depth, color_slots=tuple(self.color))
        self.buf = gpu.types.Buffer("FLOAT", self.w * self.h * 4)
        self._bufs = {}

    def read(self, slot=0, w=None, h=None, y=0) -> np.ndarray:
        """(h, w, 4) float32 of colour slot ``slot``'s ``w x h`` pixels from the left edge, GL row ``y`` up
        (GL rows: 0 = bottom)."""
        import gpu

        w = self.w if w is None else int(w)
        h = self.h if h is None else int(h)
        buf = self.buf
        if w * h != self.w * self.h:
            buf = self._bufs.get((w, h))
            if buf is None:
                if len(self._bufs) > 8:
                    self._bufs.clear()
                buf = self._bufs[(w, h)] = gpu.types.Buffer("FLOAT", w * h * 4)
        with self.fb.bind():
            self.fb.read_color(0, int(y), w, h, 4, slot, "FLOAT", data=buf)
        return np.array(buf).reshape(h, w, 4)


class GPUPartRenderer:
    """Textured puppet renderer and criterion on Blender's GPU (see module docstring).

    Parameters
    ----------
    rig : Rig
        The subject model (rest mesh, skeleton, weights, parts).
    cameras : list[Camera]
        The tracking views (``Camera.name`` = view name, ``Camera.size`` = video size).
    rigid : bool
        Rigid skinning by the dominant bone (thesis) or linear-blend skinning (up to 4 bones per
        vertex; what the tracker uses by default, ``TrackOptions.skinning``).
    occlusion_penalty : float
        See :func:`mocap_addon.criterion.combine`.
    max_batch : int
        Hypotheses per GPU pass (larger batches are split).
    lod_cell : float or (V,) float
        Vertex-clustering cell (metres) of the rendered triangles (``mesh_lod.cluster_faces``), per
        vertex when an array (e.g. coarser on the hands); 0 renders ``rig.faces`` unchanged. 0.01
        leaves arms and torso almost intact and thins the sub-pixel finger triangles that dominate
        the arm's cost (3,190 -> 739 hand triangles on the sample rig), but moves the hand's surface
        by up to 5.3 mm.
    lod_px : float or None
        If given, the mesh is simplified instead (``mesh_lod.simplify_faces``: half-edge collapses
        over the original vertices, within rigid groups) to an RMS surface deviation of ``lod_px``
        pixels of the sharpest view at the subject (at most ``LOD_MAX_M``); 0 renders ``rig.faces``
        unchanged. Not the default: at 0.3 px (1.5 mm on bench/renderer.py's views, the upper-arm
        search's moving triangles 1,746 -> 1,027, the arm chain within 2.5 mm of the mesh) the bench
        evaluates ~30 % more hypotheses per second, but bench/tracker.py tracked worse with it (README).
    occluder_cell : float
        Optional coarser cell for the moving triangles that occlude but are not scored during a part
        search (the forearm and hand while the upper arm is searched). Default 0: they are rendered at
        image detail and the moving occlusion is exact (1,746 moving triangles for the sample rig's
        upper-arm search). 0.03 -> 834 triangles, ~40 % less CPU per evaluation on llvmpipe, but up to
        ~10 % of the scored pixels differ where the coarse hand covers the arm (0.015: 2.6 %, no
        measurable saving). See ``bench/renderer.py --occluder-cell``.
    occluder_px : float or None
        If given (> 0), the moving occluders are the mesh simplified to this RMS deviation in pixels of
        the sharpest view (``mesh_lod.simplify_faces``, as ``lod_px``) instead: silhouettes stay within
        a fraction of a pixel, so occlusion stays nearly exact with far fewer triangles. Overrides
        ``occluder_cell``. See ``bench/renderer.py --occluder-px``.
    mipmaps : bool
        Trilinear filtering with mipmaps (thesis 7.4) through a hidden Blender image; otherwise
        hardware bilinear. Off by default: the textures come from the same cameras at about the same
        scale (mip level ~0) and on llvmpipe trilinear costs ~45 % more CPU per evaluation.
    cull_back : bool
        Skip back-facing triangles (the mesh's outward winding; turn off for meshes with flipped
        normals).
    near, far : float
        Clip distances (metres).
    """

    def __init__(self, rig, cameras, rigid=True, occlusion_penalty=DEFAULT_OCCLUSION_PENALTY, max_batch=64,
                 near=0.05, far=50.0, lod_cell=0.01, lod_px=None, occluder_cell=0.0, occluder_px=None,
                 cull_back=True, mipmaps=False):
        import gpu

        self.renderer_name = init_gpu()
        self.rig, self.cameras = rig, list(cameras)
        if not self.cameras:
            raise MocapError("the renderer needs at least one camera")
        self.rigid, self.penalty, self.max_batch = rigid, float(occlusion_penalty), int(max_batch)
        self.near, self.far = near, far
        self.cull = "BACK" if cull_back else "NONE"
        self.mipmaps = bool(mipmaps)
        self._atlas_image = None
        vparts = rig.vertex_parts()
        self.lod_tol = 0.0
        """RMS deviation (metres) of the simplified triangles (``lod_px``; 0 otherwise)."""
        groups = self._rigid_groups(vparts) if (lod_px is not None or occluder_px) else None
        if lod_px is None:
            fine = cluster_faces(rig.verts, rig.faces, rig.dominant_bone(), lod_cell, vparts)
            finest = max(np.max(lod_cell), 0.0)
        else:
            self.lod_tol = self._px_tolerance(lod_px)
            fine = _simplified(rig, groups, self.lod_tol)
            finest = 0.0
        self.occluder_tol = 0.0
        """RMS deviation (metres) of the simplified moving occluders (``occluder_px``; 0 otherwise)."""
        if occluder_px:
            self.occluder_tol = self._px_tolerance(occluder_px)
            coarse = _simplified(rig, groups, self.occluder_tol)
        elif occluder_cell > finest:
            coarse = cluster_faces(rig.verts, rig.faces, rig.dominant_bone(), occluder_cell, vparts)
        else:
            coarse = np.zeros((0, 3), np.int64)
        self.faces = np.concatenate([fine, coarse])
        """(F, 3) int64 triangles the renderer knows: ``rig.faces`` decimated at ``lod_cell`` or
        ``lod_px`` (the image), then at ``occluder_cell`` or ``occluder_px`` (moving occluders during a
        part search);
        learn textures on these."""
        self.face_lod = np.r_[np.zeros(len(fine), np.int8), np.ones(len(coarse), np.int8)]
        self._fine = np.flatnonzero(self.face_lod == 0)
        self.n_faces = len(self.faces)
        self.face_label = _face_labels(vparts, self.faces)
        if rigid:
            bidx = np.zeros((len(rig.verts), 4), np.float32)
            bidx[:, 0] = rig.dominant_bone()
            bw = np.zeros((len(rig.verts), 4), np.float32)
            bw[:, 0] = 1.0
        else:
            bidx, bw = _top4(rig.weights)
        self._bidx, self._bw = bidx, bw
        self._variant = "_rigid" if rigid else ""
        self._fmt = gpu.types.GPUVertFormat()
        for name, n in (("pos", 3), ("bidx", 4), ("bw", 4), ("label", 1), ("uvt", 2), ("fcol", 3), ("uvt2", 2),
                        ("fcol2", 3), ("uvt3", 2)):
            self._fmt.attr_add(id=name, comp_type="F32", len=n, fetch_mode="FLOAT")
        self._geo_fmt = gpu.types.GPUVertFormat()   # the moving occluders': geometry only
        for name, n in (("pos", 3), ("bidx", 4), ("bw", 4)):
            self._geo_fmt.attr_add(id=name, comp_type="F32", len=n, fetch_mode="FLOAT")
        self._ibo_cache = {}
        self._sel_cache = {}   # a part search's triangles and bone boxes by (bones, scored parts): _selection
        self._occ_cache = {}   # the moving occluders' batches (geometry only, see _occluder_batch)
        self._geo_data = {"pos": np.ascontiguousarray(rig.verts, np.float32), "bidx": bidx, "bw": bw}
        self._targets = {}
        self.textures = None
        self.anchor, self.anchor_weight, self._anchor_atlas = None, 0.0, None
        self.anchor_detail = 0.0
        self.region_weight = 0.0
        self.cross_weight = 0.0
        self.edge_weight = 0.0
        self._frame_grad = None   # the edge term's gradients (_grads), made when it needs them
        self._img_size = np.array([c.size for c in self.cameras], np.int64)   # (nV, 2) W, H
        self._atlas_row0 = [[], []]   # first atlas row per camera: textures, anchor
        self._vbo, self._corner, self._vdata = zip(*[self._view_vbo(v) for v in range(len(self.cameras))])
        self._atlas = float_texture(np.full((2, 2, 4), 0.5, np.float32))
        self._frame = None
        self._frame_hp = None
        self._background, self._bg_params = None, _BG_OFF
        self._no_bg = float_texture(np.zeros((1, 1, 4), np.float32))
        self._part = None
        self._rest = rest_matrices(rig)
        self._inv_rest = np.linalg.inv(self._rest)
        quad = gpu.types.GPUVertFormat()
        quad.attr_add(id="pos", comp_type="F32", len=2, fetch_mode="FLOAT")
        qv = gpu.types.GPUVertBuf(quad, 4)
        qv.attr_fill("pos", np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]], np.float32))
        self._quad = gpu.types.GPUBatch(type="TRI_STRIP", buf=qv)

    def _rigid_groups(self, vparts):
        """(V,) simplification groups of the rig (``mesh_lod.rigid_groups`` over the bones tracking moves)."""
        rig = self.rig
        moved = [b for role, names in rig.roles.items() if names for b in rig.role_bones(role)]
        return rigid_groups(rig.dominant_bone(), rig.bone_parents, moved or range(rig.n_bones), vparts)

    def _px_tolerance(self, px):
        """``px`` pixels of the sharpest view at the subject, in metres (at most ``LOD_MAX_M``)."""
        m_per_px = 1.0 / max(self._px_per_m(c) for c in self.cameras)
        return min(max(float(px), 0.0) * m_per_px, LOD_MAX_M)

    # ------------------------------------------------------------------ textures and frames
    def _view_vbo(self, view):
        """Indexed geometry of one view: a vertex per distinct (mesh vertex, texture source, anchor
        texture source, label), from :attr:`textures` and :attr:`anchor` (either may be None).

        Returns (GPUVertBuf, (F, 3) int32 corner -> buffer index, {attribute: array} of the buffer, on the
        CPU for the compact part batches)."""
        F = self.n_faces
        sets = (self.textures, self.anchor)
        src = [np.full(F, -1) if ts is None else ts.sources(view) for ts in sets]
        # the cross-view term's source (another camera's image of the fresh set), when it is on
        cross = (self.textures.cross_sources(view) if self.textures is not None and self.cross_weight > 0
                 else np.full(F, -1))
        # one int64 key per corner (mesh vertex, texture sources, label); 1-D unique is ~10x faster
        n_src = max([len(self.cameras)] + [len(ts.images) for ts in sets if ts is not None]) + 1
        n_lab = int(self.face_label.max()) + 1
        key = (((self.faces.ravel().astype(np.int64) * n_src + np.repeat(src[0] + 1, 3)) * n_src
                + np.repeat(src[1] + 1, 3)) * n_src + np.repeat(cross + 1, 3)) * n_lab + np.repeat(self.face_label, 3)
        uniq, inv = np.unique(key, return_inverse=True)
        vlab = uniq % n_lab
        vsrc = [(uniq // (n_lab * n_src * n_src)) % n_src - 1, (uniq // (n_lab * n_src)) % n_src - 1,
                (uniq // n_lab) % n_src - 1]
        vid = uniq // (n_lab * n_src ** 3)
        n = len(uniq)
        uvts, fcols = [], []
        for j, ts in enumerate(sets):
            fcol = np.full((n, 3), 0.5, np.float32)   # fallback colour: the part's mean
            if ts is not None:
                fcol[:] = ts.part_color[vlab]
            uvts.append(self._atlas_uv(ts, j, vsrc[j], vid))
            fcols.append(fcol)
        uvt3 = self._atlas_uv(self.textures, 0, vsrc[2], vid)   # -1: no other camera saw it (own texture)
        data = {"pos": np.ascontiguousarray(self.rig.verts[vid], np.float32),
                "bidx": np.ascontiguousarray(self._bidx[vid]), "bw": np.ascontiguousarray(self._bw[vid]),
                "label": (vlab + 1).astype(np.float32), "uvt": uvts[0], "fcol": fcols[0],
                "uvt2": uvts[1], "fcol2": fcols[1],   # uvt2 / fcol2: read by the anchor variant only
                "uvt3": uvt3}   # read by the cross-view variant only
        return _vertex_buffer(self._fmt, data), inv.reshape(F, 3).astype(np.int32), data

    def _atlas_uv(self, ts, j, src, vid):
        """(n, 2) float32 atlas texel coordinates of buffer vertices ``vid`` (mesh vertex ids) in the
        images ``src`` (n,) of texture set ``ts`` (atlas ``j``: 0 textures, 1 anchor); -1 where ``src``
        is -1 or ``ts`` is None."""
        uvt = np.full((len(vid), 2), -1.0, np.float32)
        if ts is None:
            return uvt
        for c in np.unique(src[src >= 0]):
            sel = np.flatnonzero(src == c)
            uv = ts.uv[c][vid[sel]]  # OpenCV pixels in camera c's frame
            h = ts.images[c].shape[0]
            uvt[sel, 0] = uv[:, 0] + 0.5 + PAD
            uvt[sel, 1] = self._atlas_row0[j][c] + PAD + h - uv[:, 1] - 0.5
        return uvt

    def learn_textures(self, images, pose, frame=0, root_offset=None, tol=0.01):
        """Learn (7.4) and install textures from this frame's images at ``pose``; returns the TextureSet.

        ``images``: view name -> (H, W, 3) uint8. Uses the renderer's triangles (:attr:`faces`)."""
        V = skin(self.rig, pose, rigid=self.rigid, root_offset=root_offset)
        ts = learn_textures(self.cameras, [images[c.name] for c in self.cameras], V, self.faces,
                            self.rig.vertex_parts(), len(PARTS), frame=frame, tol=tol)
        self.set_textures(ts)
        return ts

    def _check_textures(self, textures, what="textures"):
        owner = getattr(textures, "owner", None)
        if owner is not None:
            bad = len(owner) and (owner.min() < -1 or owner.max() >= len(self.cameras))  # -1: a still
            if len(owner) != len(textures.images) or bad:
                raise MocapError(f"{what}: the images' cameras {list(owner)} do not match the renderer's "
                                 f"{len(self.cameras)} cameras")
        elif len(textures.images) != len(self.cameras):
            raise MocapError(f"{what} were learned for {len(textures.images)} cameras, the renderer has "
                             f"{len(self.cameras)}")
        if textures.face_visible.shape[1] != self.n_faces:
            raise MocapError(f"{what} were learned on {textures.face_visible.shape[1]} triangles, the renderer "
                             f"draws {self.n_faces}; learn them with renderer.learn_textures() or pass "
                             f"renderer.faces to texture.learn_textures()")

    def set_textures(self, textures) -> None:
        """Install a :class:`mocap_addon.texture.TextureSet` (learned in the same camera order)."""
        self._check_textures(textures)
        atlas, self._atlas_row0[0] = _stack_images(textures.images)
        self._atlas = self._mipmapped_texture(atlas) if self.mipmaps else float_texture(atlas)
        self.textures = textures
        self._rebuild_vbos()

    def set_anchor(self, textures, weight, detail=0.0) -> None:
        """Beyond the thesis: a second, fixed texture set (e.g. the first frame's) that the criterion
        also compares with, against the drift of textures re-learned at the tracked pose.

        The per-pixel error becomes ``(1 - weight) |synt - real| + weight e_anchor`` with
        ``e_anchor = (1 - detail) |synt_anchor - real| + detail G |hp(synt_anchor) - hp(real)|``:
        ``detail`` (0..1) mixes in the difference of the high-pass grey images (:func:`highpass`,
        ``G`` = ``gpu_shaders.DETAIL_GAIN`` x 255), which a smooth change of shading between the
        anchor's images and the frame leaves alone. ``textures`` None or ``weight`` 0 switches the
        anchor off; 0 <= weight <= 1. Its images are uploaded once, to their own texture (bilinear), so
        refreshing the other set every frame costs no more."""
        if not 0.0 <= float(weight) <= 1.0:
            raise MocapError(f"anchor weight must be between 0 and 1, got {weight}")
        if not 0.0 <= float(detail) <= 1.0:
            raise MocapError(f"anchor detail weight must be between 0 and 1, got {detail}")
        if textures is None or float(weight) == 0.0:
            self.anchor, self.anchor_weight, self._anchor_atlas = None, 0.0, None
            self.anchor_detail = 0.0
        else:
            self._check_textures(textures, "anchor textures")
            atlas, self._atlas_row0[1] = _stack_images(textures.images, self._detail_sigmas(textures)
                                                       if detail else None)
            self._anchor_atlas = float_texture(atlas)
            self.anchor, self.anchor_weight, self.anchor_detail = textures, float(weight), float(detail)
        if self.textures is not None:
            self._rebuild_vbos()

    def _px_per_m(self, cam):
        """Pixels per metre at the subject in ``cam`` (at the rest mesh's centre)."""
        return px_per_m(cam, self.rig.verts.mean(axis=0))

    def _detail_sigmas(self, textures):
        """Per anchor image, the detail term's high-pass sigma in pixels: from the set's
        ``px_per_m`` where it has one (the stills), else from the image's camera."""
        n = len(textures.images)
        owner = np.arange(n) if textures.owner is None else np.asarray(textures.owner)
        own = [self._px_per_m(self.cameras[o]) if o >= 0 else np.nan for o in owner]
        given = getattr(textures, "px_per_m", None)
        scale = np.where(np.isfinite(given), given, own) if given is not None else np.array(own)
        fallback = np.mean([self._px_per_m(c) for c in self.cameras])
        return DETAIL_SIGMA_M * np.where(np.isfinite(scale), scale, fallback)

    def set_region(self, weight) -> None:
        """Beyond the thesis: weight 0..1 of the *region* term. Each part pixel's error (after the anchor's
        mix) becomes ``(1 - weight) e + weight |part colour - real|``, the part colour being the body
        part's mean texture colour (the anchor set's when there is one, its first frame's): it does not
        depend on where the texture sits on the surface, so it shows the part's outline against the
        background even where the textures drifted. 0 = off (the thesis's criterion)."""
        if not 0.0 <= float(weight) <= 1.0:
            raise MocapError(f"region weight must be between 0 and 1, got {weight}")
        self.region_weight = float(weight)

    def set_cross(self, weight) -> None:
        """Beyond the thesis: weight 0..1 of the *cross-view* term. Each part pixel's error against the
        view's own re-learned texture becomes ``(1 - weight) |own - real| + weight |other - real|``,
        ``other`` being the texture another tracking camera painted the triangle with
        (:meth:`TextureSet.cross_sources`; the own texture where no other camera saw it). A texture
        re-learned at a drifted pose reproduces its own camera's image at that pose, but painted from
        another viewpoint it does not reproduce this view's (multi-view photo-consistency), except for
        drift the surface carries with it (a twist moves every view's texture alike). 0 = off (the
        thesis's criterion)."""
        if not 0.0 <= float(weight) <= 1.0:
            raise MocapError(f"cross-view weight must be between 0 and 1, got {weight}")
        changed = (float(weight) > 0) != (self.cross_weight > 0)
        self.cross_weight = float(weight)
        if changed and self.textures is not None:
            self._rebuild_vbos()

    def set_edges(self, weight) -> None:
        """Beyond the thesis: weight (>= 0) of the *edge* term. The searched part's outline pixels (visible
        part pixels next to a pixel its projection does not cover) should lie on edges of the real
        frame: ``E -= weight * mean |grad I . n|`` over them (all views pooled), ``n`` the outline's
        normal, ``grad I`` the grey frame's gradient (intensity units per pixel, :data:`EDGE_SIGMA_PX`
        smoothing). The outline depends on the pose alone, not on where the texture sits on the
        surface, so it does not drift with re-learned textures. 0 = off (the thesis's criterion). The
        term is summed on the CPU from the pass read back whole (no GPU reduction)."""
        if not float(weight) >= 0.0:
            raise MocapError(f"edge weight must be >= 0, got {weight}")
        self.edge_weight = float(weight)

    def _grads(self):
        """The edge term's frame gradients, every view's raveled and concatenated: (gx, gy) float32 (n,)
        and (nV,) int64 offsets of each view's image in them (view ``v``'s pixel (row, col) is at
        ``off[v] + row * W_v + col``); made once per frame. The gradient: the grey frame smoothed by
        :data:`EDGE_SIGMA_PX`, Sobel / 8 (intensity units per pixel, image rows down)."""
        if self._frame_grad is None:
            import cv2

            gx, gy = [], []
            for f in self._frame:
                g = cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2GRAY).astype(np.float32)
                g = cv2.GaussianBlur(g, (0, 0), EDGE_SIGMA_PX)
                gx.append((cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0).ravel())
                gy.append((cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0).ravel())
            off = np.cumsum([0] + [len(a) for a in gx[:-1]]).astype(np.int64)
            self._frame_grad = (np.concatenate(gx), np.concatenate(gy), off)
        return self._frame_grad

    def _edge_sums(self, img, K, nV, tw, th, ncols, shifts, y0=0):
        """Edge term sums of one pass: (K, nV) sum of |grad I . n| over the outline pixels, and their count.

        ``img`` (h, FW, 4) the pass read back from GL row ``y0`` up (the whole pass, or the rows of the
        views drawn with :data:`EDGE_MARGIN_PX` rows of margin); channel 1 = visible part pixel, 2 = part
        projection. Tile ``v K + k`` holds hypothesis ``k`` in view ``v``; all views' outline pixels are
        gathered and summed at once (per tile in framebuffer row order)."""
        import cv2

        vis = img[..., 1] > 0.5
        m = (img[..., 2] > 0.5).astype(np.float32)
        # covered = the pixel and its 4 neighbours in the projection (tiles keep an empty margin)
        cover = cv2.erode(m, _CROSS, borderType=cv2.BORDER_REPLICATE) > 0.5
        yl, xs = np.divmod(np.flatnonzero(vis & ~cover), img.shape[1])   # row-major, as np.nonzero
        ys = yl + y0   # framebuffer rows
        n = K * nV
        tile = (ys // th) * ncols + xs // tw
        if len(tile) and tile.max() >= n:   # nothing is drawn outside the K nV tiles; be safe
            keep = tile < n
            yl, ys, xs, tile = yl[keep], ys[keep], xs[keep], tile[keep]
        if len(ys) == 0:
            return np.zeros((K, nV)), np.zeros((K, nV))
        ms = cv2.GaussianBlur(m, (0, 0), 1.0)
        nx = cv2.Sobel(ms, cv2.CV_32F, 1, 0, ksize=3)[yl, xs]
        ny = -cv2.Sobel(ms, cv2.CV_32F, 0, 1, ksize=3)[yl, xs]   # GL rows go up, image rows down
        nn = np.hypot(nx, ny) + 1e-6
        P = self._part
        roi, size = P["roi_px"], self._img_size   # (nV, 4) x0, y0, x1, y1; (nV, 2) W, H
        gx, gy, off = self._grads()
        # per tile v K + k: framebuffer px -> image px (through the ROI: col = x0 + x - shift_x, row =
        # y1 - 1 - (y - shift_y)), the image's last column / row, its offset and width in the gradients
        v_t = np.repeat(np.arange(nV), K)
        sh = shifts.transpose(1, 0, 2).reshape(n, 2).astype(np.int64)
        tab = np.stack([roi[v_t, 0] - sh[:, 0], roi[v_t, 3] - 1 + sh[:, 1], size[v_t, 0] - 1, size[v_t, 1] - 1,
                        off[v_t], size[v_t, 0]], axis=1)[tile]
        col = np.clip(tab[:, 0] + xs, 0, tab[:, 2])
        row = np.clip(tab[:, 1] - ys, 0, tab[:, 3])
        at = tab[:, 4] + row * tab[:, 5] + col
        a = np.abs(gx[at] * nx + gy[at] * ny) / nn
        sums = np.bincount(tile, weights=a, minlength=n).reshape(nV, K).T
        cnt = np.bincount(tile, minlength=n).reshape(nV, K).T.astype(np.float64)
        return sums, cnt

    def _rebuild_vbos(self):
        self._vbo, self._corner, self._vdata = zip(*[self._view_vbo(v) for v in range(len(self.cameras))])
        self._ibo_cache.clear()  # batches hold the old texture buffers

    def _mipmapped_texture(self, atlas):
        """GPU texture with mipmaps and trilinear filtering through a (hidden) Blender image."""
        import bpy
        import gpu

        self.free()
        h, w = atlas.shape[:2]
        img = bpy.data.images.new(".mocap_texture_atlas", w, h, alpha=True, float_buffer=True)
        img.colorspace_settings.name = "Non-Color"
        img.pixels.foreach_set(np.ascontiguousarray(atlas, np.float32).ravel())
        self._atlas_image = img
        return gpu.texture.from_image(img)

    def free(self) -> None:
        """Remove the Blender image holding the mipmapped texture atlas (if any)."""
        import bpy

        img, self._atlas_image = self._atlas_image, None
        if img is not None:
            try:
                bpy.data.images.remove(img)
            except ReferenceError:
                pass

    def set_frame(self, images) -> None:
        """Real images of the current frame: view name -> (H, W, 3) uint8 RGB (row 0 = top)."""
        frame = []
        for cam in self.cameras:
            if cam.name not in images:
                raise MocapError(f"no image for view {cam.name!r} in this frame")
            img = np.asarray(images[cam.name])
            if img.shape[:2] != (cam.size[1], cam.size[0]):
                raise MocapError(f"view {cam.name}: frame is {img.shape[1]}x{img.shape[0]}, camera "
                                 f"expects {cam.size[0]}x{cam.size[1]}")
            frame.append(img[..., :3])
        self._frame = frame
        self._frame_hp = None   # the detail term's high-pass, made when a part search needs it
        self._frame_grad = None   # the edge term's image gradients (_grads), likewise

    def set_background(self, plates, weight, match=BACKGROUND_MATCH) -> None:
        """Background plates for the criterion's background term (``background.BackgroundPlates``).

        Parameters
        ----------
        plates : dict view name -> (H, W, 4) float32 (RGB 0..1, row 0 = top; channel 3 = known), or
            None to switch the term off. Read when a part search begins (``begin_part``).
        weight : float, intensity units added to the error of a searched-part pixel whose real colour
            matches the known background.
        match : (lo, hi) intensity units (mean over RGB): a difference below ``lo`` from the plate is
            a full match, above ``hi`` none (smooth in between).
        """
        if plates is None or weight <= 0:
            self._background, self._bg_params = None, _BG_OFF
            return
        for cam in self.cameras:
            p = plates.get(cam.name)
            if p is None or p.shape != (cam.size[1], cam.size[0], 4):
                raise MocapError(f"background plate for view {cam.name!r} is missing or not "
                                 f"{cam.size[0]}x{cam.size[1]}x4")
        self._background = [plates[c.name] for c in self.cameras]
        self._bg_params = (float(weight), float(match[0]), float(match[1]))

    # ------------------------------------------------------------------ batches
    def _batch(self, view, key, faces_sel):
        """Cached GPUBatch over the triangles ``faces_sel`` (index array) for ``view``."""
        ck = (view, key)
        b = self._ibo_cache.get(ck)
        if b is None:
            b = self._ibo_cache[ck] = _indexed_batch(
                self._vbo[view], np.ascontiguousarray(self._corner[view][np.asarray(faces_sel, np.int64)]))
        return b

    def _compact_batch(self, view, key, faces_sel):
        """Cached GPUBatch of the triangles ``faces_sel`` of ``view`` in their own small vertex buffer
        (:func:`_ordered_batch`): the scored triangles of a part search. Dropped with the textures."""
        ck = (view, "compact", key)
        b = self._ibo_cache.get(ck)
        if b is None:
            b = self._ibo_cache[ck] = _ordered_batch(
                self._fmt, self._vdata[view], self._corner[view][np.asarray(faces_sel, np.int64)])
        return b

    def _occluder_batch(self, key, faces_sel):
        """Cached GPUBatch of the moving occluders ``faces_sel`` for the depth-only shader: positions and
        bone weights only, one vertex per mesh vertex (the same in every view, whatever the textures,
        so kept when they are refreshed)."""
        b = self._occ_cache.get(key)
        if b is None:
            b = self._occ_cache[key] = _ordered_batch(self._geo_fmt, self._geo_data,
                                                      self.faces[np.asarray(faces_sel, np.int64)])
        return b

    def _target(self, key, w, h, n_color=1):
        t = self._targets.get(key)
        if t is None or t.w != w or t.h != h:
            if len(self._targets) > 16:
                self._targets.clear()
            t = self._targets[key] = _Target(w, h, n_color)
        return t

    def _pass_target(self, key, w, h):
        """A target at least ``w x h`` (capacity rounded up to 64 px, so varying tile layouts reuse it)."""
        t = self._targets.get(key)
        if t is None or t.w < w or t.h < h or t.w * t.h > 4 * max(w * h, 4096):
            t = self._targets[key] = _Target(-(-w // 64) * 64, -(-h // 64) * 64)
        return t

    def _data_texture(self, S, shifts, rects, occ_top=None):
        """Bone/tile data texture: (K, 3B + 2 nV) RGBA32F, see gpu_shaders; ``occ_top`` (K, nV, 2): the
        top-right corner of the scored window in framebuffer px (the moving occluders' clip rectangle)."""
        K, B = S.shape[:2]
        nV = shifts.shape[1]
        d = np.zeros((K, 3 * B + 2 * nV, 4), np.float32)
        d[:, :3 * B] = S[:, :, :3, :].reshape(K, 3 * B, 4)
        d[:, 3 * B::2, :2] = shifts
        if occ_top is not None:
            d[:, 3 * B::2, 2:] = occ_top
        d[:, 3 * B + 1::2] = rects
        return float_texture(d)

    def _draw(self, shader, batch, data_tex, vp, roi_size, fb_size, view, K, extra=None, occluder=False):
        import gpu

        shader.uniform_sampler("bones", data_tex)
        if not occluder:   # the occluder and zl shaders sample the data texture only
            shader.uniform_sampler("atlas", self._atlas)
        shader.uniform_float("viewproj", matrix_to_gpu(vp) if isinstance(vp, np.ndarray) else vp)
        shader.uniform_float("roi_size", (float(roi_size[0]), float(roi_size[1])))
        shader.uniform_float("fb_size", (float(fb_size[0]), float(fb_size[1])))
        shader.uniform_int("view", view)
        shader.uniform_int("n_bones", self.rig.n_bones)
        for k, v in (extra or {}).items():
            if isinstance(v, int):
                shader.uniform_int(k, v)
            elif isinstance(v, tuple):
                shader.uniform_float(k, v)
            else:
                shader.uniform_sampler(k, v)
        gpu.state.face_culling_set(self.cull)
        gpu.state.clip_distances_set(4)
        batch.draw_instanced(shader, instance_start=0, instance_count=K)
        gpu.state.clip_distances_set(0)
        gpu.state.face_culling_set("NONE")

    def _render_static(self, S0, faces_sel, key, view, roi, batch_key=None, zl_only=False):
        """Render triangles at skinning matrices S0 (B,4,4) into an ROI target -> _Target (zl, colour; zl
        alone with ``zl_only``, the ``zl`` shader). ``key`` names the target (and the triangles' batch
        unless ``batch_key`` does)."""
        import gpu

        x0, y0, x1, y1 = roi
        w, h = x1 - x0, y1 - y0
        t = self._target(("static", key, view, zl_only), w, h, n_color=1 if zl_only else 2)
        data = self._data_texture(S0[None], np.zeros((1, len(self.cameras), 2)),
                                  np.tile([0.0, 0.0, w, h], (1, len(self.cameras), 1)))
        sh = gpu_shaders.get(("zl" if zl_only else "static") + self._variant)
        vp = view_projection(self.cameras[view], self.near, self.far, roi=roi)
        with t.fb.bind():
            gpu.state.viewport_set(0, 0, w, h)
            t.fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            t.color[0].clear(format="FLOAT", value=(EMPTY_Z, 0.0, 0.0, 0.0))
            gpu.state.depth_test_set("LESS")
            gpu.state.depth_mask_set(True)
            if len(faces_sel):
                self._draw(sh, self._batch(view, key if batch_key is None else batch_key, faces_sel), data, vp,
                           (w, h), (w, h), view, 1, occluder=zl_only)
            gpu.state.depth_test_set("NONE")
        return t

    # ------------------------------------------------------------------ full renders
    def render(self, pose, view, root_offset=None, faces_sel=None, key="all"):
        """Full-frame render of the textured puppet in camera ``view`` (index).

        Returns
        -------
        image : (H, W, 3) uint8 RGB (row 0 = top); labels : (H, W) int16 part id + 1 (0 = background);
        depth : (H, W) float32 camera z in metres (inf = background).
        """
        cam = self.cameras[view]
        S0 = skinning_matrices(self.rig, pose, root_offset)
        sel = self._fine if faces_sel is None else faces_sel
        t = self._render_static(S0, sel, key, view, (0, 0) + tuple(cam.size))
        zl = t.read(0)[::-1]
        col = t.read(1)[::-1]
        img = np.clip(np.rint(col[..., :3] * 255.0), 0, 255).astype(np.uint8)
        depth = np.where(zl[..., 0] >= EMPTY_Z * 0.5, np.inf, zl[..., 0]).astype(np.float32)
        return img, np.rint(zl[..., 1]).astype(np.int16), depth

    def depth_maps(self, pose, root_offset=None) -> list:
        """Full-frame z-buffers of the whole puppet at ``pose``, one (H, W) float32 per camera (camera z
        in metres, inf = background): the visibility test of texture learning, on the GPU."""
        S0 = skinning_matrices(self.rig, pose, root_offset)
        out = []
        for v, cam in enumerate(self.cameras):
            t = self._render_static(S0, self._fine, "all", v, (0, 0) + tuple(cam.size), zl_only=True)
            z = t.read(0)[::-1, :, 0]
            out.append(np.where(z >= EMPTY_Z * 0.5, np.inf, z).astype(np.float32))
        return out

    def part_faces(self, part) -> np.ndarray:
        """Indices of the image-LOD triangles of body part ``part`` (id into ``rig.PARTS``)."""
        return np.flatnonzero((self.face_label == part) & (self.face_lod == 0))

    def occlusion_ratios(self, pose, parts, root_offset=None) -> np.ndarray:
        """(len(parts),) ``V_j`` (eq. 7.8) pooled over views: a part's pixels in the whole-body label
        image / its pixels when rendered alone."""
        vis = np.zeros(len(parts))
        tot = np.zeros(len(parts))
        for v in range(len(self.cameras)):
            _, lab, _ = self.render(pose, v, root_offset)
            for j, p in enumerate(parts):
                vis[j] += np.count_nonzero(lab == p + 1)
                _, lab_j, _ = self.render(pose, v, root_offset, self.part_faces(p), f"part{p}")
                tot[j] += np.count_nonzero(lab_j == p + 1)
        return np.where(tot > 0, vis / np.maximum(tot, 1), 0.0)

    # ------------------------------------------------------------------ part search
    def _selection(self, search_bones, mask_parts):
        """What a part search draws, from its bones and scored parts alone (cached: the same for every
        frame and pose): ``moving`` (B,) bool bones; ``mov_faces`` / ``stat_faces`` the moving and
        static triangles; ``mov_sc`` / ``mov_occ`` the moving ones scored (the mask) and occluding; ``mv``
        the scored vertices; ``boxes`` (nb, 4, 8) and ``used`` (nb,) the bone boxes of the hypotheses'
        windows; ``mask_bits``; and the batch cache keys."""
        key = (search_bones, mask_parts)
        sel = self._sel_cache.get(key)
        if sel is not None:
            return sel
        rig = self.rig
        moving = subtree(rig.bone_parents, list(search_bones))
        corner_moving = np.any(moving[self._bidx.astype(np.int64)] & (self._bw > 0), axis=1)
        face_moving = np.any(corner_moving[self.faces], axis=1)
        in_mask = np.isin(self.face_label, list(mask_parts))
        fine = self.face_lod == 0
        if np.any(~fine):  # scored parts at image detail, moving occluders (children) coarse
            use = np.where(in_mask, fine, ~fine)
        else:
            use = fine
        mov_faces = np.flatnonzero(face_moving & use)
        stat_faces = np.flatnonzero(~face_moving & fine)
        mask_bits = int(sum(1 << (int(p) + 1) for p in set(mask_parts)))
        # bone boxes for per-hypothesis windows: rest-space AABB of the scored corners each bone drives
        # (with rigid skinning the vertices' dominant bones only: the shader moves a vertex by that bone
        # alone; with linear blending every weighted bone: a blended vertex lies in the hull of its
        # bones' boxes), as homogeneous corners (nb, 4, 8); only the scored (mask) triangles need
        # pixels: occluders matter only where they cover them
        scored = mov_faces[in_mask[mov_faces]]
        mv = np.unique(self.faces[scored if len(scored) else mov_faces])
        b_of = self._bidx[mv].astype(np.int64)
        b_of = b_of[:, :1] if self.rigid else np.where(self._bw[mv] > 0, b_of, -1)
        used = np.unique(b_of[b_of >= 0])
        boxes = np.zeros((len(used), 4, 8))
        for i, own in enumerate(np.any(b_of[:, :, None] == used, axis=1).T):
            X = rig.verts[mv[own]]
            boxes[i, :3] = np.array(np.meshgrid(*zip(X.min(0), X.max(0)), indexing="ij")).reshape(3, -1)
        boxes[:, 3] = 1.0
        # scored moving triangles and moving occluders (drawn first, depth only, cheap fragments)
        mov_sc, mov_occ = mov_faces[in_mask[mov_faces]], mov_faces[~in_mask[mov_faces]]
        sel = self._sel_cache[key] = dict(
            moving=moving, mov_faces=mov_faces, stat_faces=stat_faces, mask_bits=mask_bits, mv=mv, used=used,
            boxes=boxes, mov_sc=mov_sc, mov_occ=mov_occ, sc_key=hash(mov_sc.tobytes()),
            occ_key=hash(mov_occ.tobytes()), stat_key=("static", hash(stat_faces.tobytes())))
        return sel

    def begin_part(self, search_bones, pose, mask_parts=None, root_offset=None, roi=None) -> None:
        """Render the static body once per view; see ``PartRenderer.begin_part``."""
        import gpu

        if self._frame is None:
            raise MocapError("set_frame() must be called before begin_part()")
        rig = self.rig
        pose = np.asarray(pose, dtype=np.float64)
        search_bones = [int(b) for b in search_bones]
        if mask_parts is None:
            mask_parts = sorted({PARTS.index(rig.bone_parts.get(rig.bone_names[b], "torso")) for b in search_bones})
        sel = self._selection(tuple(search_bones), tuple(sorted({int(p) for p in mask_parts})))
        moving, mov_faces, stat_faces, mv = sel["moving"], sel["mov_faces"], sel["stat_faces"], sel["mv"]
        mov_sc, mov_occ, mask_bits = sel["mov_sc"], sel["mov_occ"], sel["mask_bits"]
        boxes, used = sel["boxes"], sel["used"]
        S0 = skinning_matrices(rig, pose, root_offset)
        # reachable sphere around the first search bone's head
        G = S0 @ np.concatenate([np.c_[rig.bone_heads, np.ones(rig.n_bones)][:, :, None]], axis=0)
        centre = G[search_bones[0], :3, 0]
        posed = skin(rig, pose, rigid=self.rigid, ids=mv, S=S0)   # the scored vertices only
        radius = 1.05 * np.max(np.linalg.norm(posed - centre, axis=1)) + 0.02 if len(mv) else 0.0
        views = []
        for v, cam in enumerate(self.cameras):
            r = roi.get(cam.name) if roi else None
            r = self._sphere_roi(cam, centre, radius) if r is None else tuple(int(x) for x in r)
            t = self._render_static(S0, stat_faces, ("static", id(self)), v, r, batch_key=sel["stat_key"],
                                    zl_only=True)
            x0, y0, x1, y1 = r
            real = self._frame[v][y0:y1, x0:x1][::-1].astype(np.float32) / 255.0
            if self.anchor_detail and self._frame_hp is None:   # once per frame, for the detail term
                self._frame_hp = [highpass(f, DETAIL_SIGMA_M * self._px_per_m(c))
                                  for f, c in zip(self._frame, self.cameras)]
            alpha = (self._frame_hp[v][y0:y1, x0:x1][::-1, :, None] if self.anchor_detail
                     else np.ones(real.shape[:2] + (1,), np.float32))
            real4 = np.concatenate([real, alpha], axis=2)
            bg = (float_texture(np.ascontiguousarray(self._background[v][y0:y1, x0:x1][::-1]))
                  if self._background is not None else self._no_bg)
            views.append(dict(roi=r, static=t, zl=t.color[0], real=float_texture(real4), bg=bg,
                              vp_gpu=matrix_to_gpu(view_projection(cam, self.near, self.far, roi=r)),
                              batch=self._compact_batch(v, sel["sc_key"], mov_sc),
                              occ=(self._occluder_batch(sel["occ_key"], mov_occ) if len(mov_occ) else None)))
        skin_plan = SkinningPlan(rig, pose, moving, root_offset, G0=forward_kinematics(rig, pose, root_offset),
                                 inv_rest=self._inv_rest, rest=self._rest)
        self._part = dict(pose=pose, moving=moving, skin=skin_plan, mask_bits=mask_bits, boxes=boxes, box_bones=used,
                          views=views, root_offset=root_offset, n_moving_faces=len(mov_faces),
                          n_static_faces=len(stat_faces),
                          # (nV, 3, 4) K [R | t] (ideal pinhole, as rendered) and (nV, 4) int ROIs (x0, y0, x1, y1)
                          proj=np.stack([c.K @ np.c_[c.R, c.t] for c in self.cameras]),
                          roi_px=np.array([v["roi"] for v in views], np.int64))
        gpu.state.depth_test_set("NONE")

    def _sphere_roi(self, cam, centre, radius):
        w, h = cam.size
        c = np.array(np.meshgrid(*[(x - radius, x + radius) for x in centre], indexing="ij")).reshape(3, -1).T
        uv, z = cam.project(c, with_depth=True)
        if np.any(z <= self.near) or not np.all(np.isfinite(uv)):
            return (0, 0, w, h)
        x0 = int(np.clip(np.floor(uv[:, 0].min()) - 2, 0, w - 1))
        y0 = int(np.clip(np.floor(uv[:, 1].min()) - 2, 0, h - 1))
        x1 = int(np.clip(np.ceil(uv[:, 0].max()) + 3, x0 + 1, w))
        y1 = int(np.clip(np.ceil(uv[:, 1].max()) + 3, y0 + 1, h))
        x0 -= x0 % ALIGN                      # same fragment-quad grid as a full-frame render
        y1 = min(h, y1 + (h - y1) % ALIGN)
        return (x0, y0, x1, y1)

    def end_part(self) -> None:
        self._part = None

    def _windows(self, S):
        """Per hypothesis and view image windows (K, nV, 4) int (x0, y0, x1, y1), clipped to the ROI."""
        P = self._part
        K, nV = len(S), len(self.cameras)
        boxes = P["boxes"]   # (nb, 4, 8) homogeneous rest-space corners, one box per bone
        if len(boxes) == 0:
            return np.zeros((K, nV, 4), np.int64)
        # corners skinned by their bone and projected into all views at once: (K, nV, 3, nb * 8)
        h = ((P["proj"][None, :, None] @ S[:, None, P["box_bones"]]) @ boxes).transpose(0, 1, 3, 2, 4)
        h = h.reshape(K, nV, 3, -1)
        z = h[:, :, 2:]
        uv = h[:, :, :2] / np.where(z > self.near, z, 1.0)
        out = np.concatenate([np.floor(uv.min(axis=3)) - 1, np.ceil(uv.max(axis=3)) + 2], axis=2)
        roi = P["roi_px"]
        if z.min() <= self.near:   # a corner behind the camera: the whole ROI
            out = np.where(np.any(z[:, :, 0] <= self.near, axis=2)[..., None], roi[None], out)
        out = np.minimum(np.maximum(out, roi[None, :, [0, 1, 0, 1]]), roi[None, :, [2, 3, 2, 3]])
        return out.astype(np.int64)

    def evaluate(self, poses) -> EvalResult:
        """Criterion of ``K`` hypotheses ((K, B, 3, 3) or (B, 3, 3)); one GPU pass per ``max_batch``."""
        return self.combine_sums(self.view_sums(poses))

    def view_sums(self, poses, share=(0.0, 1.0)) -> np.ndarray:
        """The criterion's per-view sums of ``K`` hypotheses: (K, nV, 3) error sum, visible and unoccluded
        pixel counts; with the edge term on (K, nV, 5), its outline sums and counts too.

        ``share`` (f0, f1), 0 <= f0 <= f1 <= 1: draw only that fraction of each pass's tiles (hypothesis
        ``k`` in view ``v`` is tile ``v K + k``; tiles ``round(f0 n)`` to ``round(f1 n)`` of the ``n``); the
        other tiles' sums are 0. Every pass is laid out over all its tiles whichever are drawn, so a
        tile's sums are those of a pass drawing all of them (bit for bit without the edge term; with
        it, unless its outline smoothing reaches an undrawn tile within a few pixels), and the shares
        of processes that split ``(0, 1)`` add up to the whole (:mod:`gpu_parallel`)."""
        if self._part is None:
            raise MocapError("begin_part() must be called before evaluate()")
        f0, f1 = (float(x) for x in share)
        if not 0.0 <= f0 <= f1 <= 1.0:
            raise MocapError(f"share must be 0 <= f0 <= f1 <= 1, not {share}")
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim == 3:
            poses = poses[None]
        parts = [self._evaluate(poses[i:i + self.max_batch], f0, f1) for i in range(0, len(poses), self.max_batch)]
        return np.concatenate(parts, axis=0)

    def combine_sums(self, sums) -> EvalResult:
        """:class:`EvalResult` of every view's per-view sums ((K, nV, 3) or (K, nV, 5), :meth:`view_sums`)."""
        res = combine(sums[..., 0], sums[..., 1], sums[..., 2], self.penalty)
        if self.edge_weight > 0:
            n = sums[..., 4].sum(axis=1)
            edge = np.where(n > 0, sums[..., 3].sum(axis=1) / np.maximum(n, 1), 0.0)
            res.E = res.E - self.edge_weight * edge
        return res

    def _evaluate(self, poses, f0=0.0, f1=1.0):
        """Per-view sums (K, nV, 3 or 5) of one pass, drawing tiles ``round(f0 n)`` to ``round(f1 n)``."""
        import gpu

        P = self._part
        K, nV = len(poses), len(self.cameras)
        S = P["skin"](poses)
        win = self._windows(S)
        # window origins aligned to ALIGN px (relative to the ROI's bottom-left, itself aligned to the
        # image) keep the fragment quads/blocks, hence mipmap LOD, identical whatever tile a hypothesis
        # lands in (batched == single == full-frame render)
        roi = P["roi_px"]   # (nV, 4) int (x0, y0, x1, y1)
        rx0, ry1 = roi[:, 0], roi[:, 3]
        win[..., 0] -= (win[..., 0] - rx0) % ALIGN
        win[..., 3] += (ry1 - win[..., 3]) % ALIGN
        size = win[..., 2:] - win[..., :2]
        tw = int(max(1, size[..., 0].max()))
        th = int(max(1, size[..., 1].max()))
        tw, th = -(-tw // BLOCK) * BLOCK, -(-th // BLOCK) * BLOCK
        n_tiles = K * nV
        ncols = int(max(1, min(n_tiles, np.ceil(np.sqrt(n_tiles * th / tw)))))
        nrows = -(-n_tiles // ncols)
        FW, FH = ncols * tw, nrows * th
        tile = np.arange(n_tiles)
        origin = np.stack([(tile % ncols) * tw, (tile // ncols) * th], axis=1).reshape(nV, K, 2).transpose(1, 0, 2)
        # window origin in ROI-GL coordinates (bottom-left): x = wx0 - x0, y = y1 - wy1 (the window's
        # bottom-left lands on the tile's origin; tiles are at least as large as any window)
        shifts = np.stack([origin[..., 0] - (win[..., 0] - rx0), origin[..., 1] - (ry1 - win[..., 3])],
                          axis=2).astype(np.float64)   # (K, nV, 2)
        lo = np.maximum(origin, shifts)
        hi = np.minimum(origin + (tw, th), shifts + (roi[:, 2:] - roi[:, :2]))
        empty = np.any(size <= 0, axis=2)[..., None]
        rects = np.where(empty, 0.0, np.concatenate([lo, hi], axis=2))   # (K, nV, 4)
        # the scored window sits at the tile's origin: the moving occluders are clipped to it (their
        # fragments elsewhere in the tile cannot cover a scored one)
        data = None   # the data texture of every hypothesis, made when a view draws them all
        t = self._pass_target("tiles", FW, FH)
        sh = gpu_shaders.get("crit" + self._variant + ("_anchor" if self.anchor is not None else ""),
                             region=self.region_weight, detail=self.anchor_detail if self.anchor is not None else 0.0,
                             cross=self.cross_weight)
        # the drawn tiles a .. b and the tile rows r0 .. r1 holding them (all when every tile is drawn):
        # only those rows are cleared, reduced and read back (framebuffer rows ya .. yb; with the edge
        # term a margin for its smoothing, cleared too, so the rows of undrawn tiles read as empty)
        a, b = int(round(f0 * n_tiles)), int(round(f1 * n_tiles))
        out = np.zeros((n_tiles, 3))
        if b <= a:
            out = out.reshape(nV, K, 3).transpose(1, 0, 2)
            return np.concatenate([out, np.zeros((K, nV, 2))], axis=2) if self.edge_weight > 0 else out
        r0, r1 = a // ncols, -(-b // ncols)
        margin = EDGE_MARGIN_PX if self.edge_weight > 0 else 0
        ya, yb = max(0, r0 * th - margin), min(FH, r1 * th + margin)
        with t.fb.bind():
            gpu.state.viewport_set(0, 0, FW, FH)
            if (ya, yb) != (0, FH):
                gpu.state.scissor_set(0, ya, FW, yb - ya)
                gpu.state.scissor_test_set(True)
            t.fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.scissor_test_set(False)
            gpu.state.depth_test_set("LESS")
            gpu.state.depth_mask_set(True)
            for v in range(nV):
                ka, kb = min(max(a - v * K, 0), K), min(max(b - v * K, 0), K)   # this view's drawn hypotheses
                if kb <= ka:
                    continue
                if (ka, kb) == (0, K):
                    dv = data = self._data_texture(S, shifts, rects, origin + size) if data is None else data
                else:
                    dv = self._data_texture(S[ka:kb], shifts[ka:kb], rects[ka:kb], (origin + size)[ka:kb])
                V = P["views"][v]
                x0, y0, x1, y1 = V["roi"]
                if V["occ"] is not None:   # moving occluders (not scored): depth only, cheap fragments
                    self._draw(gpu_shaders.get("occ" + self._variant), V["occ"], dv, V["vp_gpu"],
                               (x1 - x0, y1 - y0), (FW, FH), v, kb - ka, occluder=True)
                self._draw(sh, V["batch"], dv, V["vp_gpu"], (x1 - x0, y1 - y0), (FW, FH), v, kb - ka,
                           {"static_zl": V["zl"], "real": V["real"], "mask_bits": P["mask_bits"],
                            "bg": V["bg"], "bgparams": self._bg_params + (self.anchor_weight,),
                            **({"atlas2": self._anchor_atlas} if self.anchor is not None else {})})
            gpu.state.depth_test_set("NONE")
        ta, tb = a - r0 * ncols, b - r0 * ncols   # the drawn tiles, counted from row r0
        if self.edge_weight > 0:   # the edge term needs the pixels: read the drawn rows back whole
            img = t.read(0, FW, yb - ya, y=ya)
            out[a:b] = _tile_sums(img[r0 * th - ya:r1 * th - ya], r1 - r0, th, ncols, tw)[ta:tb]
            es, ec = self._edge_sums(img, K, nV, tw, th, ncols, shifts, y0=ya)   # 0 for undrawn tiles
            out = out.reshape(nV, K, 3).transpose(1, 0, 2)
            return np.concatenate([out, es[..., None], ec[..., None]], axis=2)
        if FW * FH <= DIRECT_READ_PX:   # (decided on the whole pass: a tile's sums never depend on the share)
            # small pass (a few hypotheses): reading the tiles back costs less than the reduction
            # shader's extra flush; sum them on the CPU
            out[a:b] = _tile_sums(t.read(0, FW, (r1 - r0) * th, y=r0 * th), r1 - r0, th, ncols, tw)[ta:tb]
        else:
            out[a:b] = self._reduced_tile_sums(t, tw, th, ncols, r0, r1)[ta:tb]
        return out.reshape(nV, K, 3).transpose(1, 0, 2)

    def _reduced_tile_sums(self, t, tw, th, ncols, r0, r1):
        """Tile sums of tile rows ``r0`` to ``r1`` (excluded) of pass target ``t`` through the GPU
        reduction (blocks of BLOCK x BLOCK summed by a shader, a few hundred bytes read back):
        ((r1 - r0) * ncols, 3) float64 (``_tile_sums``), from tile ``r0 * ncols`` on."""
        import gpu

        rtw, rth = tw // BLOCK, th // BLOCK
        RW = ncols * rtw
        r = self._pass_target("reduce", RW, r1 * rth)
        rs = gpu_shaders.get("reduce")
        with r.fb.bind():
            gpu.state.viewport_set(0, r0 * rth, RW, (r1 - r0) * rth)
            rs.uniform_sampler("src", t.color[0])
            rs.uniform_int("tile", (tw, th))
            rs.uniform_int("rtile", (rtw, rth))
            rs.uniform_int("block", BLOCK)
            self._quad.draw(rs)
        return _tile_sums(r.read(0, RW, (r1 - r0) * rth, y=r0 * rth), r1 - r0, rth, ncols, rtw)

    # ------------------------------------------------------------------ thesis-faithful baseline
    def evaluate_faithful(self, poses, mask_parts) -> EvalResult:
        """The thesis's loop (7.7): per hypothesis and view, render the full puppet over the full frame,
        read colour and labels back, compute eq. 7.6 on the CPU. No occlusion penalty (U = N)."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim == 3:
            poses = poses[None]
        labels = np.array([p + 1 for p in mask_parts])
        K, nV = len(poses), len(self.cameras)
        es, n = np.zeros((K, nV)), np.zeros((K, nV))
        for k in range(K):
            for v in range(nV):
                img, lab, _ = self.render(poses[k], v)
                m = np.isin(lab, labels)
                d = np.abs(img[m].astype(np.int16) - self._frame[v][m].astype(np.int16)).mean(axis=1)
                es[k, v], n[k, v] = d.sum(), m.sum()
        return combine(es, n, n, self.penalty)
