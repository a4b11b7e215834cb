"""Bridge for the silhouette refinement (thesis ch. 5-6): scene -> engine -> new subject objects.

:func:`refine_in_scene` reads the intermediate model (``Scene.mocap.intermediate_armature`` /
``intermediate_mesh``, or the objects marked ``mocap_generated = "intermediate"``), the calibrated
view cameras and each view's mask or photo, runs :func:`mocap_addon.refine.refine`, and writes

* the final model as NEW objects ``<generic>_subject`` (armature) + ``<generic>_subject_body``
  (mesh) in the ``Mocap`` collection (a previous ``_subject`` pair made by this step is replaced);
* one overlay PNG per view in the output folder, like the thesis's figures 6.7/6.8: the photo with
  the image silhouette (green), the intermediate model's silhouette (blue) and the final model's
  silhouette (red); each is also loaded as a Blender image so it can be shown in the Image Editor.
"""
from __future__ import annotations

import os
import time

import bpy
import numpy as np

from ..errors import MocapError
from ..progress import drive
from .. import refine as RF, segment, silhouette as S

COLLECTION = "Mocap"
COLOURS = {"image": (60, 220, 60), "intermediate": (70, 120, 255), "final": (255, 40, 40)}


def _abspath(p):
    return os.path.normpath(bpy.path.abspath(p)) if p else ""


def read_rgb(path):
    """(H, W, 3) uint8 RGB of an image file, or None when ``path`` is empty."""
    import cv2

    if not path:
        return None
    img = cv2.imread(_abspath(path), cv2.IMREAD_COLOR)
    if img is None:
        raise MocapError(f"cannot read image file {path}")
    return np.ascontiguousarray(img[..., ::-1])


def read_mask(path):
    """(H, W) uint8 mask (white = subject) of an image file, or None when ``path`` is empty."""
    import cv2

    if not path:
        return None
    m = cv2.imread(_abspath(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise MocapError(f"cannot read mask file {path}")
    if m.ndim == 3:
        m = m[..., 3] if m.shape[2] == 4 and m[..., 3].min() < 255 else m[..., :3].max(axis=2)
    if m.dtype != np.uint8:
        m = (m.astype(np.float64) / np.iinfo(m.dtype).max * 255).round().astype(np.uint8)
    return m


def find_intermediate(scene):
    """(armature, mesh) of the intermediate model, or a MocapError saying what to run first."""
    st = scene.mocap
    arm, mesh = st.intermediate_armature, st.intermediate_mesh
    if arm is None or mesh is None:
        arms = [o for o in scene.objects if o.get("mocap_generated") == "intermediate" and o.type == 'ARMATURE']
        meshes = [o for o in scene.objects if o.get("mocap_generated") == "intermediate" and o.type == 'MESH']
        arm = arm or (arms[0] if arms else None)
        mesh = mesh or (meshes[0] if meshes else None)
    if arm is None or mesh is None:
        raise MocapError("no intermediate model in the scene; run Build model (stage intermediate) first")
    return arm, mesh


def _views(scene):
    from .cameras import camera_from_blender

    out = []
    for v in scene.mocap.views:
        if v.camera is None or not v.calibrated and not v.camera_given:
            continue
        size = (v.width, v.height) if v.width > 0 and v.height > 0 else None
        out.append((v, camera_from_blender(v.camera, size=size, scene=scene)))
    if len(out) < 2:
        raise MocapError(f"silhouette refinement needs at least 2 calibrated views; the scene has {len(out)}")
    return out


def image_silhouettes(scene, rig, views, source='MASKS', progress=None):
    """Image silhouettes of the views: list of :class:`~mocap_addon.segment.ImageSilhouette`.

    ``source`` ``'MASKS'`` uses each view's mask (views without one fall back to automatic
    segmentation), ``'AUTO'`` segments every photo with GrabCut seeded by the projected model.
    """
    sils = []
    for v, cam in views:
        mask = read_mask(v.mask_path) if source == 'MASKS' and v.mask_path else None
        photo = None if mask is not None else read_rgb(v.image_path)
        if mask is None and photo is None:
            raise MocapError(f"view {v.name} has neither a mask nor a photo for its silhouette")
        model_mask = None
        if mask is None:
            model_mask = S.rasterize(rig.verts, rig.faces, cam)
        img = mask if mask is not None else photo
        if img.shape[1] != cam.size[0] or img.shape[0] != cam.size[1]:
            raise MocapError(f"view {v.name}: image is {img.shape[1]}x{img.shape[0]} but its camera is "
                             f"{cam.size[0]}x{cam.size[1]}")
        band = segment.seed_band_px(cam, rig.verts) if mask is None else None
        sils.append(segment.image_silhouette(v.name, mask=mask, image=photo, model_mask=model_mask, camera=cam,
                                             band_px=band))
        if progress:
            progress(f"silhouette {v.name}: {sils[-1].source}, {len(sils[-1].uv)} points")
    return sils


def draw_overlay(photo, curves, thickness=1):
    """Draw closed curves on a copy of ``photo`` (H, W, 3) uint8 RGB.

    ``curves``: list of ``(uv (N, 2) pixels, (r, g, b))``, drawn anti-aliased at 1/16 px precision.
    """
    import cv2

    out = np.ascontiguousarray(photo.copy())
    for uv, colour in curves:
        pts = np.round((np.asarray(uv) + 0.0) * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], True, tuple(int(c) for c in colour), thickness, cv2.LINE_AA, shift=4)
    return out


def write_overlays(out_dir, views, sils, inter, final, scale=None):
    """Per-view overlay PNGs (figs. 6.7/6.8): photo (or mask) + image/intermediate/final silhouettes.

    Returns {view name: path}. Images are upscaled so that the curves are legible (``scale``:
    default 2 for images under 1000 px wide).
    """
    import cv2

    os.makedirs(out_dir, exist_ok=True)
    paths = {}
    for (v, cam), sil in zip(views, sils):
        base = read_rgb(v.image_path) if v.image_path and os.path.isfile(_abspath(v.image_path)) else None
        if base is None:
            base = np.repeat(sil.mask[..., None], 3, axis=2) // 3
        s = scale or (2 if cam.size[0] < 1000 else 1)
        big = cv2.resize(base, None, fx=s, fy=s, interpolation=cv2.INTER_LINEAR) if s != 1 else base
        up = lambda uv: s * (np.asarray(uv) + 0.5) - 0.5  # noqa: E731  pixel centres under scaling
        ms_i = S.model_silhouette(inter.verts, inter.faces, cam)
        ms_f = S.model_silhouette(final.verts, final.faces, cam)
        img = draw_overlay(big, [(up(sil.uv), COLOURS["image"]), (up(ms_i.uv), COLOURS["intermediate"]),
                                 (up(ms_f.uv), COLOURS["final"])])
        path = os.path.join(out_dir, f"silhouette_{bpy.path.clean_name(v.name)}.png")
        tmp = path + ".tmp.png"
        cv2.imwrite(tmp, img[..., ::-1])
        os.replace(tmp, path)
        paths[v.name] = path
    return paths


def _load_overlay_images(paths):
    imgs = {}
    for name, p in paths.items():
        img = bpy.data.images.load(p, check_existing=True)
        img.reload()
        if bpy.data.filepath:
            try:
                img.filepath = bpy.path.relpath(p)
            except ValueError:  # another drive on Windows
                pass
        imgs[name] = img.name
    return imgs


def _remove_previous(scene, name):
    for n in (name, f"{name}_body"):
        obj = bpy.data.objects.get(n)
        if obj is not None and obj.get("mocap_generated") == "subject":
            data = obj.data
            bpy.data.objects.remove(obj, do_unlink=True)
            if data is not None and data.users == 0:
                (bpy.data.armatures if isinstance(data, bpy.types.Armature) else bpy.data.meshes).remove(data)


def refine_in_scene(scene=None, source=None, rounds=None, output_dir=None, params=None, progress=None) -> dict:
    """Run the silhouette refinement on the scene's intermediate model.

    Parameters
    ----------
    scene : bpy.types.Scene (default the context scene).
    source : ``'MASKS'`` or ``'AUTO'`` (default ``scene.mocap.silhouette_source``).
    rounds : int trace-match-refine rounds (default ``scene.mocap.refine_iterations``).
    output_dir : str folder for the overlay PNGs (default ``scene.mocap.output_dir``).
    params : RefineParams, optional engine settings (``rounds`` overrides its field).
    progress : callable(str), optional.

    Returns
    -------
    dict report: ``subject_armature``, ``subject_mesh`` (object names), ``views`` {name: {source,
    error_intermediate_px, error_final_px, overlay}}, ``iterations``, ``centres``, ``seconds``,
    ``history`` (mean/max px per iteration).
    """
    from .rig_builder import build_rig_objects
    from .scene_io import rig_from_objects

    scene = scene or bpy.context.scene
    st = scene.mocap
    t0 = time.perf_counter()
    arm, mesh = find_intermediate(scene)
    rig = rig_from_objects(arm, mesh)
    views = _views(scene)
    source = source or st.silhouette_source
    sils = image_silhouettes(scene, rig, views, source, progress)
    params = params or RF.RefineParams()
    params.rounds = int(rounds or st.refine_iterations or params.rounds)
    cams = [c for _, c in views]
    curves = sils                     # ImageSilhouette: its confident flags are used by the matching
    before = RF.silhouette_errors(rig.verts, rig.faces, cams, curves)
    def report_step(p):
        if progress and p["iteration"] % 50 == 0:
            progress(f"refine round {p['round']} iteration {p['iteration']}: mean {p['mean_px']:.2f} px")

    res = drive(RF.refine_steps(rig, cams, curves, params), report_step)
    base = arm.name[:-len("_intermediate")] if arm.name.endswith("_intermediate") else arm.name
    name = f"{base}_subject"
    _remove_previous(scene, name)
    col = bpy.data.collections.get(COLLECTION)
    if col is None:
        col = bpy.data.collections.new(COLLECTION)
    if col not in scene.collection.children_recursive:
        scene.collection.children.link(col)
    final = res.rig
    final.name = name
    arm_f, mesh_f = build_rig_objects(final, name, collection=col, scene=scene, generated="subject")
    st.subject_armature, st.subject_mesh = arm_f, mesh_f
    out_dir = _abspath(output_dir or st.output_dir or "//mocap_out")
    overlays = write_overlays(out_dir, views, sils, rig, final)
    images = _load_overlay_images(overlays)
    report = {
        "stage": "refine", "source": source, "rounds": params.rounds,
        "subject_armature": arm_f.name, "subject_mesh": mesh_f.name,
        "iterations": len(res.history),
        "centres": int(sum(max(h["centres"] for h in res.history if h["round"] == r)
                           for r in {h["round"] for h in res.history})),
        "seconds": time.perf_counter() - t0, "refine_seconds": res.seconds,
        "views": {v.name: {"source": s.source, "error_intermediate_px": before[v.name],
                           "error_final_px": res.view_error_px[v.name], "overlay": overlays[v.name],
                           "image": images[v.name]} for (v, _), s in zip(views, sils)},
        "history": [{"iteration": h["iteration"], "round": h["round"], "mean_px": h["mean_px"],
                     "max_px": h["max_px"]} for h in res.history],
    }
    if progress:
        e = np.mean([r["error_final_px"] for r in report["views"].values()])
        progress(f"refined model {name}: mean silhouette error {e:.2f} px ({report['seconds']:.1f} s)")
    return report
