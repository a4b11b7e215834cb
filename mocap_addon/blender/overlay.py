"""Viewport overlay: landmarks of the active camera view, reprojections and error lines.

A ``SpaceView3D`` draw handler (``POST_PIXEL``; viewport only, so never in renders, and hidden when
the viewport's overlays are off) draws, when the 3D View looks through a view's camera:

* placed landmarks (yellow; the active one larger, white), predicted ones (cyan),
* after calibration (view ``calibrated`` and ``Scene.mocap.points3d`` present): the reprojected 3D
  landmarks and a line from each placed landmark to its reprojection, coloured by the error
  (green <= 1 px, through yellow, red >= 5 px).

Geometry is computed by :func:`overlay_geometry` (tested without a window); shaders are created on
first draw, never at import or register time.
"""
from __future__ import annotations

import numpy as np

from ..viewcoords import error_color, pixel_to_region

COL_PLACED = (1.0, 0.85, 0.1, 1.0)
COL_ACTIVE = (1.0, 1.0, 1.0, 1.0)
COL_PREDICTED = (0.2, 0.85, 1.0, 1.0)

_handle = None
_shaders = {}


def overlay_geometry(view, frame, active_index=-1, camera=None, points3d=None):
    """Region-space geometry for one view.

    Parameters
    ----------
    view : MOCAP_PG_view (``landmarks``, ``width``, ``height``).
    frame : (x_left, y_bottom, x_right, y_top) camera frame in region pixels.
    active_index : index of the active landmark.
    camera : engine Camera of the view (None: no reprojection).
    points3d : dict name -> (3,) world point.

    Returns
    -------
    dict with ``points (N, 2)``, ``point_colors (N, 4)``, ``point_sizes (N,)`` scale factors,
    ``reproj (M, 2)``, ``reproj_colors (M, 4)``, ``lines (2L, 2)`` segment end points,
    ``line_colors (2L, 4)``, ``errors (L,)`` px — all float32 region coordinates (+y up).
    """
    size = (view.width, view.height)
    pts, cols, scale = [], [], []
    placed = {}
    for i, lm in enumerate(view.landmarks):
        if lm.state == 'MISSING':
            continue
        pts.append((lm.x, lm.y))
        if i == active_index:
            cols.append(COL_ACTIVE)
            scale.append(1.5)
        else:
            cols.append(COL_PLACED if lm.state == 'PLACED' else COL_PREDICTED)
            scale.append(1.0)
        if lm.state == 'PLACED':
            placed[lm.name] = (lm.x, lm.y)
    out = {"points": np.zeros((0, 2), np.float32), "point_colors": np.zeros((0, 4), np.float32),
           "point_sizes": np.zeros(0, np.float32), "reproj": np.zeros((0, 2), np.float32),
           "reproj_colors": np.zeros((0, 4), np.float32), "lines": np.zeros((0, 2), np.float32),
           "line_colors": np.zeros((0, 4), np.float32), "errors": np.zeros(0, np.float32)}
    if size[0] <= 0 or size[1] <= 0:
        return out
    if pts:
        out["points"] = pixel_to_region(np.array(pts), frame, size).astype(np.float32)
        out["point_colors"] = np.array(cols, np.float32)
        out["point_sizes"] = np.array(scale, np.float32)
    if camera is not None and points3d:
        names = list(points3d)
        uv, z = camera.project(np.array([points3d[n] for n in names], float), with_depth=True, distort=True)
        ok = (z > 0) & np.all(np.isfinite(uv), axis=1)
        names = [n for n, k in zip(names, ok) if k]
        uv = uv[ok]
        if len(names):
            err = np.full(len(names), np.nan)
            for j, n in enumerate(names):
                if n in placed:
                    err[j] = np.hypot(*(uv[j] - placed[n]))
            reg = pixel_to_region(uv, frame, size)
            out["reproj"] = reg.astype(np.float32)
            out["reproj_colors"] = np.where(np.isnan(err)[:, None], np.array([[0.8, 0.8, 0.8, 1.0]]),
                                            error_color(np.nan_to_num(err))).astype(np.float32)
            has = ~np.isnan(err)
            if has.any():
                a = pixel_to_region(np.array([placed[n] for n, h in zip(names, has) if h]), frame, size)
                b = reg[has]
                out["lines"] = np.stack([a, b], axis=1).reshape(-1, 2).astype(np.float32)
                c = error_color(err[has])
                out["line_colors"] = np.repeat(c, 2, axis=0)
                out["errors"] = err[has].astype(np.float32)
    return out


def _shader(name):
    import gpu

    if name not in _shaders:
        try:
            _shaders[name] = gpu.shader.from_builtin(name)
        except (ValueError, TypeError):
            _shaders[name] = gpu.shader.from_builtin('FLAT_COLOR')
    return _shaders[name]


def draw_geometry(geom, point_size=8.0):
    """Draw :func:`overlay_geometry` output with the current (region pixel) matrices."""
    import gpu
    from gpu_extras.batch import batch_for_shader

    gpu.state.blend_set('ALPHA')
    if len(geom["lines"]):
        sh = _shader('POLYLINE_FLAT_COLOR')
        pos = np.hstack([geom["lines"], np.zeros((len(geom["lines"]), 1), np.float32)])
        batch = batch_for_shader(sh, 'LINES', {"pos": pos, "color": geom["line_colors"]})
        vp = gpu.state.viewport_get()
        try:
            sh.uniform_float("viewportSize", (float(vp[2]), float(vp[3])))
            sh.uniform_float("lineWidth", 2.0)
        except ValueError:  # the FLAT_COLOR fallback has no such uniforms
            pass
        batch.draw(sh)
    sh = _shader('POINT_FLAT_COLOR')
    if len(geom["reproj"]):
        gpu.state.point_size_set(max(2.0, 0.6 * point_size))
        batch_for_shader(sh, 'POINTS', {"pos": geom["reproj"], "color": geom["reproj_colors"]}).draw(sh)
    if len(geom["points"]):
        for s in np.unique(geom["point_sizes"]):
            k = geom["point_sizes"] == s
            gpu.state.point_size_set(float(point_size * s))
            batch_for_shader(sh, 'POINTS', {"pos": geom["points"][k], "color": geom["point_colors"][k]}).draw(sh)
    gpu.state.point_size_set(1.0)
    gpu.state.blend_set('NONE')


def _draw_callback():
    import bpy

    from . import cameras, views_io

    ctx = bpy.context
    scene, region, rv3d, space = ctx.scene, ctx.region, ctx.region_data, ctx.space_data
    if scene is None or rv3d is None or not hasattr(scene, "mocap"):
        return
    st = scene.mocap
    if not st.overlay_show or rv3d.view_perspective != 'CAMERA' or scene.camera is None:
        return
    if space is not None and hasattr(space, "overlay") and not space.overlay.show_overlays:
        return
    view = next((v for v in st.views if v.camera == scene.camera), None)
    if view is None:
        return
    frame = views_io.camera_frame_in_region(scene, view.camera, region, rv3d)
    if frame is None:
        return
    cam = pts = None
    if view.calibrated and len(st.points3d):
        try:
            cam = cameras.camera_from_blender(view.camera, size=(view.width, view.height))
            pts = views_io.points3d(scene)
        except Exception:  # noqa: BLE001 - never let a draw handler raise every redraw
            cam = None
    idx = st.active_landmark_index if st.active_view_index == list(st.views).index(view) else -1
    draw_geometry(overlay_geometry(view, frame, idx, cam, pts), st.overlay_point_size)


def register():
    global _handle
    import bpy

    if _handle is None:
        _handle = bpy.types.SpaceView3D.draw_handler_add(_draw_callback, (), 'WINDOW', 'POST_PIXEL')


def unregister():
    global _handle
    import bpy

    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, 'WINDOW')
        _handle = None
    _shaders.clear()
