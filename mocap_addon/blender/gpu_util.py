"""Headless GPU helpers (ARCHITECTURE.md section 8).

* :func:`init_gpu` makes Blender's ``gpu`` module usable in background mode (``blender -b`` and the
  ``bpy`` module), where it refuses to draw until a GPU context exists: rendering one tiny Workbench
  frame creates it (on a machine without a GPU, Mesa's llvmpipe through EGL). Idempotent. Unless
  the environment sets it, it sets ``LP_NUM_THREADS=0`` first (:data:`LLVMPIPE_THREADS`).
* :func:`buffer_to_numpy` converts a ``gpu.types.Buffer`` to a C-ordered numpy array. ``np.asarray``
  of a multi-dimensional Buffer exposes C-ordered data with *Fortran* strides, i.e. a silently
  transposed view; this helper undoes that.
* :func:`projection_from_K` builds the OpenGL projection matrix that reproduces the engine's
  ``Camera.project`` exactly (OpenCV pixel centres).
"""
from __future__ import annotations

import numpy as np

_READY = False

LLVMPIPE_THREADS = "0"
"""``LP_NUM_THREADS`` that :func:`init_gpu` sets in background mode when the environment has none: 0
makes llvmpipe rasterise on the calling thread. The tracker's passes are small and many (a part
search is mostly one hypothesis per pass), and handing each to rasteriser threads and waiting for
them cost more than the threads gave on the 2-core machine the figures come from: bench/tracker.py
seed 2, identical results, 0.68 against 0.91 s/frame; ``make demo``'s tracking 0.59 against 0.76
s/frame; bench/renderer.py 700.7 against 468.1 single but 854.6 against 1134.3 batched evaluations/s
(README). Ignored by GPU drivers; set ``LP_NUM_THREADS`` yourself to choose otherwise."""


def _offscreen_works() -> bool:
    import gpu

    try:
        off = gpu.types.GPUOffScreen(4, 4)
    except Exception:  # SystemError: "GPU functions for drawing are not available in background mode"
        return False
    off.free()
    return True


def init_gpu() -> str:
    """Make the ``gpu`` module usable; return the renderer string (e.g. ``"llvmpipe (LLVM 15...)"``).

    In the UI the GPU context already exists and nothing is done. In background mode one 4x4
    Workbench frame is rendered in a temporary scene (deleted afterwards, the user's scenes are not
    touched). Calling it again is free.

    Raises
    ------
    MocapError
        When no GPU context can be created (no EGL / Mesa on this machine).
    """
    global _READY
    import bpy
    import gpu

    if _READY or _offscreen_works():
        _READY = True
        return gpu.platform.renderer_get()
    import os

    os.environ.setdefault("LP_NUM_THREADS", LLVMPIPE_THREADS)   # read when Mesa's screen is created, below
    scene = bpy.data.scenes.new("mocap_gpu_init")
    cam_data = bpy.data.cameras.new("mocap_gpu_init")
    cam = bpy.data.objects.new("mocap_gpu_init", cam_data)
    try:
        scene.collection.objects.link(cam)
        scene.camera = cam
        scene.render.engine = "BLENDER_WORKBENCH"
        scene.render.resolution_x = scene.render.resolution_y = 4
        scene.render.resolution_percentage = 100
        with bpy.context.temp_override(scene=scene) if hasattr(bpy.context, "temp_override") else _nullctx():
            bpy.ops.render.render(write_still=False, scene=scene.name)
    finally:
        bpy.data.objects.remove(cam)
        bpy.data.cameras.remove(cam_data)
        bpy.data.scenes.remove(scene)
    if not _offscreen_works():
        from ..errors import MocapError

        raise MocapError("the GPU could not be initialised in background mode; install Mesa's EGL "
                         "(apt-get install libegl1 libgl1-mesa-dri) or run with a GPU")
    _READY = True
    return gpu.platform.renderer_get()


class _nullctx:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def buffer_to_numpy(buf, dtype=None) -> np.ndarray:
    """C-ordered numpy copy of a ``gpu.types.Buffer``.

    Parameters
    ----------
    buf : gpu.types.Buffer
        Any dimensions, e.g. ``(h, w, 4)`` from ``GPUFrameBuffer.read_color``.
    dtype : numpy dtype, optional
        Cast the result.

    Returns
    -------
    (*buf.dimensions) ndarray, ``out[i, j, k] == buf[i][j][k]``.

    Notes
    -----
    ``np.asarray(buf)`` of a multi-dimensional Buffer has the right shape but Fortran strides over
    C-ordered memory, so ``np.asarray(buf)[i, j] != buf[i][j]``; reading the raw memory in F order
    and reshaping in C order gives the true array.
    """
    dims = buf.dimensions
    dims = (dims,) if isinstance(dims, int) else tuple(dims)
    raw = np.asarray(buf)
    out = raw.ravel(order="F").reshape(dims) if raw.ndim > 1 else raw.reshape(dims).copy()
    return out if dtype is None else out.astype(dtype, copy=False)


def projection_from_K(K, size, near=0.05, far=100.0) -> np.ndarray:
    """OpenGL projection for an OpenCV camera, applied to camera-frame points ``x_cam = R X + t``.

    The returned matrix maps ``(x, y, z, 1)`` (OpenCV camera frame: +y down, looking along +z) to
    clip space such that, after the viewport transform of a ``w x h`` framebuffer whose row 0 is the
    image BOTTOM (OpenGL), window coordinates are ``(u + 0.5, h - (v + 0.5))`` where ``(u, v)`` is
    ``Camera.project`` (OpenCV pixel centres at integers). Pixel (u, v) of the engine image is thus
    the framebuffer pixel (u, h - 1 - v); a ``read_color`` result flipped vertically is the image.
    Depth: ``z_ndc = (f + n)/(f - n) - 2 f n / ((f - n) z)`` (standard, increasing with z).

    Parameters
    ----------
    K : (3, 3) intrinsics; size : (w, h) pixels; near, far : clip distances (metres).

    Returns
    -------
    P : (4, 4) float64 (row-major, acts on column vectors).
    """
    K = np.asarray(K, dtype=np.float64)
    w, h = size
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    # window x = u + 0.5 = fx x/z + s y/z + cx + 0.5 ; ndc_x = 2 (u + 0.5) / w - 1
    # window y = h - v - 0.5 ;  ndc_y = 1 - 2 (v + 0.5) / h
    P = np.zeros((4, 4))
    P[0, 0] = 2 * fx / w
    P[0, 1] = 2 * s / w
    P[0, 2] = 2 * (cx + 0.5) / w - 1.0
    P[1, 1] = -2 * fy / h
    P[1, 2] = 1.0 - 2 * (cy + 0.5) / h
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = 1.0
    return P


def view_projection(camera, near=0.05, far=100.0, roi=None) -> np.ndarray:
    """(4, 4) world -> clip matrix of an engine Camera, optionally restricted to a pixel region.

    Parameters
    ----------
    camera : mocap_addon.camera.Camera
    roi : (x0, y0, x1, y1) int, optional
        Image region (OpenCV pixel indices, x1/y1 exclusive) that fills the framebuffer of size
        ``(x1 - x0, y1 - y0)``; default the whole image.
    """
    K = camera.K.copy()
    size = camera.size
    if roi is not None:
        x0, y0, x1, y1 = roi
        K[0, 2] -= x0
        K[1, 2] -= y0
        size = (x1 - x0, y1 - y0)
    M = np.eye(4)
    M[:3, :3] = camera.R
    M[:3, 3] = camera.t
    return projection_from_K(K, size, near, far) @ M


def matrix_to_gpu(M):
    """A (4, 4) numpy matrix as a ``mathutils.Matrix`` for ``shader.uniform_float``."""
    from mathutils import Matrix

    return Matrix(np.asarray(M, dtype=np.float64).tolist())


def float_buffer(a):
    """1-D FLOAT ``gpu.types.Buffer`` holding ``a`` (any shape, flattened C-order; no Python loop)."""
    import gpu

    a = np.ascontiguousarray(a, dtype=np.float32).ravel()
    return gpu.types.Buffer("FLOAT", a.size, a)


def float_texture(a, fmt="RGBA32F"):
    """A 2-D ``GPUTexture`` from an ``(h, w, c)`` float array whose row 0 is texture row 0 (bottom).

    ``c`` must match the format's channels (4 for RGBA32F, 1 for R32F).
    """
    import gpu

    a = np.asarray(a, dtype=np.float32)
    h, w = a.shape[:2]
    return gpu.types.GPUTexture((w, h), format=fmt, data=float_buffer(a))
