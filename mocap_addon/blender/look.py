"""Quick look renders of a model: landmark markers and front/back/left/right Workbench shots.

Used by the sample-rig test (artifacts/) and usable by ``make demo`` (out/).  Workbench needs no
GPU beyond Mesa's llvmpipe; each 300x500 frame takes well under a second.
"""
from __future__ import annotations

import os

import bpy
import numpy as np

from ..camera import Camera, look_at, make_K
from . import cameras

MARKER_RGBA = {"l": (1.0, 0.0, 1.0, 1.0), "r": (0.0, 0.2, 1.0, 1.0), "m": (0.0, 1.0, 0.0, 1.0)}
"""Marker colours: magenta = subject's left (``_l``), blue = right (``_r``), green = midline."""

SIDES = {"front": (0.0, -1.0), "back": (0.0, 1.0), "left": (1.0, 0.0), "right": (-1.0, 0.0)}
"""Camera directions (x, y) from the subject, who faces -Y with the left side at +X."""


def marker_kind(name):
    """'l', 'r' or 'm' for a landmark name."""
    return name[-1] if name[-2:] in ("_l", "_r") else "m"


def add_landmark_markers(positions: dict, radius=0.012, collection=None, scene=None):
    """One small UV sphere per landmark, coloured by side (:data:`MARKER_RGBA`).

    Parameters
    ----------
    positions : dict name -> (3,) world position (metres)
    radius : float, metres
    collection : bpy.types.Collection, optional (default a new ``Landmark Markers`` collection)

    Returns
    -------
    dict name -> bpy.types.Object
    """
    scene = scene or bpy.context.scene
    if collection is None:
        collection = bpy.data.collections.new("Landmark Markers")
        scene.collection.children.link(collection)
    mats = {}
    for k, rgba in MARKER_RGBA.items():
        m = bpy.data.materials.new(f"marker_{k}")
        m.diffuse_color = rgba
        mats[k] = m
    # one shared sphere mesh per colour, instanced as linked duplicates
    meshes = {}
    out = {}
    for name, p in positions.items():
        k = marker_kind(name)
        if k not in meshes:
            me = bpy.data.meshes.new(f"marker_{k}")
            _uv_sphere(me, radius)
            me.materials.append(mats[k])
            meshes[k] = me
        ob = bpy.data.objects.new(f"lm_{name}", meshes[k])
        ob.location = tuple(float(x) for x in p)
        collection.objects.link(ob)
        out[name] = ob
    return out


def _uv_sphere(me, radius, seg=12, rings=6):
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, seg, endpoint=False)
    ring = np.stack([np.outer(np.sin(th), np.cos(ph)), np.outer(np.sin(th), np.sin(ph)),
                     np.repeat(np.cos(th)[:, None], seg, axis=1)], axis=-1).reshape(-1, 3)
    verts = np.vstack([[0, 0, 1], ring, [0, 0, -1]]) * radius
    n = len(verts)
    faces = [(0, 1 + (j + 1) % seg, 1 + j) for j in range(seg)]
    for i in range(rings - 2):
        a, b = 1 + i * seg, 1 + (i + 1) * seg
        faces += [(a + j, a + (j + 1) % seg, b + (j + 1) % seg, b + j) for j in range(seg)]
    last = 1 + (rings - 2) * seg
    faces += [(last + j, last + (j + 1) % seg, n - 1) for j in range(seg)]
    me.from_pydata(verts.tolist(), [], faces)
    me.polygons.foreach_set("use_smooth", np.ones(len(me.polygons), dtype=bool))
    me.update()


def render_four_sides(scene, out_dir, center=(0.0, 0.0, 0.86), distance=4.5, size=(300, 500),
                      focal_px=1150.0, prefix="sample_rig"):
    """Workbench renders from front/back/left/right into ``out_dir/<prefix>_<side>.png``.

    Parameters
    ----------
    scene : bpy.types.Scene
    out_dir : str (created)
    center : (3,) point the cameras look at (metres); they sit ``distance`` m away, 0.2 m higher.
    size : (w, h) pixels;  focal_px : focal length in pixels.

    Returns
    -------
    dict side -> (Camera, path) — the engine camera of each shot (for checks) and the PNG path.
    The scene's render engine, camera and resolution are changed; the look cameras are left in the
    scene as ``look_<side>``.
    """
    os.makedirs(out_dir, exist_ok=True)
    scene.render.engine = 'BLENDER_WORKBENCH'
    shading = scene.display.shading
    shading.light = 'STUDIO'
    shading.color_type = 'MATERIAL'
    scene.render.film_transparent = False
    if scene.world is None:
        scene.world = bpy.data.worlds.new("Look Background")
    scene.world.color = (0.03, 0.03, 0.05)
    c = np.asarray(center, float)
    out = {}
    prev_path = scene.render.filepath
    for side, (x, y) in SIDES.items():
        R, t = look_at(c + [x * distance, y * distance, 0.2], c)
        cam = Camera(make_K(focal_px, size), R, t, size=size, name=f"look_{side}")
        obj = cameras.camera_to_blender(cam, f"look_{side}", scene=scene, obj=scene.objects.get(f"look_{side}"),
                                        set_resolution=True)
        scene.camera = obj
        path = os.path.join(out_dir, f"{prefix}_{side}.png")
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        out[side] = (cam, path)
    scene.render.filepath = prev_path
    return out


def read_png_rgb(path):
    """(H, W, 3) float32 RGB of a PNG, row 0 = top (Blender's image pixels start at the bottom)."""
    img = bpy.data.images.load(path)
    try:
        w, h = img.size
        px = np.empty(w * h * 4, dtype=np.float32)
        img.pixels.foreach_get(px)
        return px.reshape(h, w, 4)[::-1, :, :3].copy()
    finally:
        bpy.data.images.remove(img)
