"""Rendering and ground-truth extraction for :mod:`mocap_addon.blender.synth` (bpy).

One Blender scene per call: the subject (armature + textured mesh), cameras, background; Cycles
stills + exact masks, frame sequences, visible-landmark pixels by ray casts, job and truth files.
"""
from __future__ import annotations

import json
import os
import time

import bpy
import numpy as np

from ..angles import all_arm_angles
from ..jobs import Capture, CaptureView, Take, TakeView, write_capture, write_take
from ..rig import LANDMARKS
from ..skeleton import posed_joints
from . import cameras as bcams
from . import synth_scene as sc
from .rig_builder import add_sample_rig, build_rig_objects
from .scene_io import apply_pose, evaluated_verts


# ---------------------------------------------------------------------- scene
def build_scene(setup, params, frames=None):
    """Fresh scene with subject, cameras, background and lights.

    Returns
    -------
    dict with ``scene, arm, mesh, cam_objs {name: obj}, vcam_objs {name: obj}, collection``.
    """
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    col = bpy.data.collections.new("Synth")
    scene.collection.children.link(col)
    subj = setup["subject"]
    arm, mesh = build_rig_objects(subj, "Subject", collection=col, scene=scene)
    region, limb = sc.limb_attributes(subj)
    sc.set_point_attribute(mesh.data, "synth_region", region)
    sc.set_point_attribute(mesh.data, "synth_limb", limb)
    mesh.data.materials.clear()
    mesh.data.materials.append(sc.body_material(setup["info"]["skin_tone"], seed=params["seed"]))
    mesh.pass_index = sc.SUBJECT_INDEX
    cam_objs = {c.name: bcams.camera_to_blender(c, name=c.name, collection=col, scene=scene) for c in setup["cams"]}
    vcam_objs = {}
    for c in setup["vcams"]:
        o = bcams.camera_to_blender(c, name=f"{c.name}_video", collection=col, scene=scene)
        del o["mocap_view"]  # the still camera of the same view carries the view name
        o["synth_video_of"] = c.name
        vcam_objs[c.name] = o
    bg = bpy.data.collections.new("Synth Background")
    scene.collection.children.link(bg)
    sc.build_background(bg, setup["cams"], seed=params["seed"], frames=frames)
    sc.build_lights(bg, seed=params["seed"], subject_height=subj.height())
    sc.setup_world(scene)
    sc.setup_cycles(scene, samples=params["samples"])
    return dict(scene=scene, arm=arm, mesh=mesh, cam_objs=cam_objs, vcam_objs=vcam_objs, collection=col,
                background=bg)


def render_still(scene, cam_obj, path):
    """Render the active frame through ``cam_obj`` to ``path`` (PNG)."""
    bcams.use_view_resolution(scene, cam_obj, make_active=True)
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)


class MaskMode:
    """Context: every non-subject object a holdout, transparent film, one point sample per pixel
    centre (filter ~0), no denoising — the alpha of a render is then the exact subject mask."""

    def __init__(self, scene, mesh):
        self.scene, self.mesh = scene, mesh

    def __enter__(self):
        s, cy = self.scene, self.scene.cycles
        self.saved = dict(samples=cy.samples, den=cy.use_denoising, film=s.render.film_transparent,
                          fw=cy.filter_width, mode=s.render.image_settings.color_mode, bounces=cy.max_bounces)
        self.holdouts = [o for o in s.objects if o.type == 'MESH' and o != self.mesh and not o.is_holdout]
        for o in self.holdouts:
            o.is_holdout = True
        cy.samples, cy.use_denoising, cy.filter_width, cy.max_bounces = 1, False, 0.01, 0
        s.render.film_transparent = True
        s.render.image_settings.color_mode = 'RGBA'
        return self

    def __exit__(self, *exc):
        s, cy, v = self.scene, self.scene.cycles, self.saved
        for o in self.holdouts:
            o.is_holdout = False
        cy.samples, cy.use_denoising, cy.filter_width, cy.max_bounces = v["samples"], v["den"], v["fw"], v["bounces"]
        s.render.film_transparent = v["film"]
        s.render.image_settings.color_mode = v["mode"]
        return False


def render_mask(scene, cam_obj, path, tmp):
    """Exact binary mask (uint8 0/255, white = subject) through pixel centres, written to ``path``."""
    import cv2

    render_still(scene, cam_obj, tmp)
    rgba = cv2.imread(tmp, cv2.IMREAD_UNCHANGED)
    mask = np.where(rgba[:, :, 3] > 127, 255, 0).astype(np.uint8)
    cv2.imwrite(path, mask)
    os.remove(tmp)
    return mask


VISIBLE_TOL_M = 0.03
"""A landmark counts as visible when the first surface its ray hits is within this distance of it."""


def visible_landmarks(scene, mesh, cam, X, names, depsgraph=None, tol=VISIBLE_TOL_M):
    """Landmarks seen by ``cam``: in front, inside the image, first hit of the ray is the subject
    within ``tol`` metres of the landmark (3 cm: a landmark just past a grazing silhouette, such as the
    top of the head seen from eye level, is still where a person would click it; anything behind a
    limb or the torso is much further than that).

    Parameters
    ----------
    X : (N, 3) world positions of the landmark vertices on the evaluated mesh.

    Returns
    -------
    dict name -> (u, v) pixels (distorted by ``cam.dist``), list of hidden names.
    """
    from mathutils import Vector

    dg = depsgraph or bpy.context.evaluated_depsgraph_get()
    uv, z = cam.project(X, with_depth=True, distort=True)
    C = cam.center
    out, hidden = {}, []
    inside = cam.in_image(np.nan_to_num(uv, nan=-1e9))
    for i, n in enumerate(names):
        if z[i] <= 0 or not inside[i]:
            hidden.append(n)
            continue
        d = X[i] - C
        L = float(np.linalg.norm(d))
        hit, loc, _, _, obj, _ = scene.ray_cast(dg, Vector(C.tolist()), Vector((d / L).tolist()), distance=L + 0.05)
        ok = hit and obj is not None and obj.original == mesh and np.linalg.norm(np.array(loc) - X[i]) < tol
        if ok:
            out[n] = [float(uv[i, 0]), float(uv[i, 1])]
        else:
            hidden.append(n)
    return out, hidden


def _warp(path, maps, nearest=False):
    import cv2

    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    out = cv2.remap(img, maps[0], maps[1], cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    cv2.imwrite(path, out)


# ---------------------------------------------------------------------- everything
def render_all(paths, params, log, threads=None, save_blend=True):
    """Build, render and write every output of :func:`mocap_addon.blender.synth.generate`.

    Returns
    -------
    dict of timings (seconds).
    """
    from .synth import add_click_noise, distortion_maps, engine_setup, joints_dict

    T = {}
    t = time.time()
    setup = engine_setup(params)
    subj, cams, vcams, motion = setup["subject"], setup["cams"], setup["vcams"], setup["motion"]
    frames = (int(motion.frames[0]), int(motion.frames[-1])) if motion is not None else None
    S = build_scene(setup, params, frames=frames)
    scene, arm, mesh = S["scene"], S["arm"], S["mesh"]
    if threads:
        scene.render.threads_mode, scene.render.threads = 'FIXED', int(threads)
    T["setup"] = round(time.time() - t, 2)
    rng = np.random.default_rng(params["seed"] + 1000)
    d = paths["dir"]
    names = [n for n in LANDMARKS if n in subj.landmarks]
    lm_idx = [subj.landmarks[n] for n in names]

    # ---- stills
    t = time.time()
    scene.frame_set(0)
    apply_pose(arm, subj, setup["still_pose"])
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()
    still_verts = evaluated_verts(mesh, dg)
    X = still_verts[lm_idx]
    views, truth_2d, hidden = [], {}, {}
    for cam in cams:
        img = os.path.join(d, f"{cam.name}.png")
        render_still(scene, S["cam_objs"][cam.name], img)
        log(f"still {cam.name} {cam.size[0]}x{cam.size[1]}")
        truth_2d[cam.name], hidden[cam.name] = visible_landmarks(scene, mesh, cam, X, names, dg)
    T["stills"] = round(time.time() - t, 2)
    t = time.time()
    with MaskMode(scene, mesh):
        for cam in cams:
            render_mask(scene, S["cam_objs"][cam.name], os.path.join(d, f"{cam.name}_mask.png"),
                        os.path.join(d, f".{cam.name}_alpha.png"))
    T["masks"] = round(time.time() - t, 2)
    for cam in cams:
        if np.any(cam.dist):
            maps = distortion_maps(cam)
            _warp(os.path.join(d, f"{cam.name}.png"), maps)
            _warp(os.path.join(d, f"{cam.name}_mask.png"), maps, nearest=True)
        views.append(CaptureView(
            name=cam.name, image=os.path.join(d, f"{cam.name}.png"), mask=os.path.join(d, f"{cam.name}_mask.png"),
            focal_px=float(cam.focal) if params["include_focal"] else None,
            dist=[float(x) for x in cam.dist] if np.any(cam.dist) else None,
            landmarks={k: tuple(v) for k, v in add_click_noise(truth_2d[cam.name], params["noise_px"], rng).items()}))
    write_capture(paths["capture"], Capture(views=views, model_landmarks={n: int(subj.landmarks[n]) for n in names},
                                            subject_height_m=round(float(subj.height()), 4)))
    still_heads, still_tails = posed_joints(subj, setup["still_pose"])

    # ---- video
    npz = dict(faces=subj.faces.astype(np.int32), rest_verts=subj.verts.astype(np.float32),
               still_verts=still_verts.astype(np.float32), rest_heads=subj.bone_heads, rest_tails=subj.bone_tails,
               bone_rest=subj.bone_rest, still_heads=still_heads, still_tails=still_tails,
               still_pose=setup["still_pose"], bone_names=np.array(subj.bone_names),
               landmark_names=np.array(names), landmark_vertices=np.array(lm_idx, dtype=np.int32))
    frames_truth = None
    if motion is not None:
        t = time.time()
        from .keyframes import write_pose_keys

        arm_bones = sorted({b for s in ("l", "r") for r in ("upper_arm", "forearm")
                            for b in subj.role_bones(f"{r}_{s}")})
        write_pose_keys(arm, motion.frames, motion.poses, {b: subj.bone_names[b] for b in arm_bones})
        scene.frame_start, scene.frame_end = frames
        scene.render.fps = int(round(params["video"]["fps"]))
        take_views = []
        cy = scene.cycles
        cy.samples = int(params["video"]["samples"])
        cy.max_bounces = cy.diffuse_bounces = int(params["video"]["bounces"])
        for vc in vcams:
            obj = S["vcam_objs"][vc.name]
            os.makedirs(os.path.join(d, vc.name), exist_ok=True)
            bcams.use_view_resolution(scene, obj, make_active=True)
            scene.render.filepath = os.path.join(d, vc.name, "frame_####")
            bpy.ops.render.render(animation=True)
            log(f"video {vc.name} {vc.size[0]}x{vc.size[1]} frames {frames[0]}-{frames[1]}")
            if params["video"].get("masks"):
                import cv2

                with MaskMode(scene, mesh):
                    scene.render.filepath = os.path.join(d, vc.name, "mask_####")
                    bpy.ops.render.render(animation=True)
                for f in range(frames[0], frames[1] + 1):
                    mp = os.path.join(d, vc.name, f"mask_{f:04d}.png")
                    a = cv2.imread(mp, cv2.IMREAD_UNCHANGED)[:, :, 3]
                    cv2.imwrite(mp, np.where(a > 127, 255, 0).astype(np.uint8))
        T["video"] = round(time.time() - t, 2)
        t = time.time()
        N = len(motion.frames)
        fverts = np.empty((N, len(subj.verts), 3), np.float32)
        f2d = {vc.name: {n: [None] * N for n in names} for vc in vcams}
        for i, f in enumerate(motion.frames):
            scene.frame_set(int(f))
            dg = bpy.context.evaluated_depsgraph_get()
            V = evaluated_verts(mesh, dg)
            fverts[i] = V
            for vc in vcams:
                vis, _ = visible_landmarks(scene, mesh, vc, V[lm_idx], names, dg)
                for n, p in vis.items():
                    f2d[vc.name][n][i] = p
        for vc in vcams:
            if np.any(vc.dist):
                maps = distortion_maps(vc)
                for f in motion.frames:
                    _warp(os.path.join(d, vc.name, f"frame_{int(f):04d}.png"), maps)
                    if params["video"].get("masks"):
                        _warp(os.path.join(d, vc.name, f"mask_{int(f):04d}.png"), maps, nearest=True)
            first = {n: f2d[vc.name][n][0] for n in names if f2d[vc.name][n][0] is not None}
            take_views.append(TakeView(name=vc.name, frames=os.path.join(d, vc.name, "frame_%04d.png"),
                                       fps=float(params["video"]["fps"]), scale=float(params["video"]["scale"]),
                                       landmarks={k: tuple(v) for k, v in
                                                  add_click_noise(first, params["noise_px"], rng).items()}))
        write_take(paths["take"], Take(views=take_views, frame_start=frames[0], frame_end=frames[1],
                                       track=["arm_l", "arm_r"], fps=float(params["video"]["fps"])))
        H = np.empty((N, subj.n_bones, 3))
        Tl = np.empty((N, subj.n_bones, 3))
        for i in range(N):
            H[i], Tl[i] = posed_joints(subj, motion.poses[i])
        npz.update(frame_verts=fverts, frame_heads=H, frame_tails=Tl, frame_poses=motion.poses,
                   frames=motion.frames)
        frames_truth = dict(frame_start=frames[0], frame_end=frames[1], fps=params["video"]["fps"],
                            motion=motion.name, angles=motion.to_dict()["angles"], landmarks_2d=f2d,
                            joints="truth_mesh.npz:frame_heads/frame_tails")
        T["video_truth"] = round(time.time() - t, 2)

    np.savez_compressed(paths["mesh"], **npz)
    truth = {
        "format": "markerless-mocap/truth@1",
        "generator": {"params": params},
        "subject": setup["info"],
        "cameras": {c.name: c.to_dict() for c in cams},
        "video_cameras": {c.name: c.to_dict() for c in vcams},
        "mesh": os.path.basename(paths["mesh"]),
        "rest": {"joints": joints_dict(subj, subj.bone_heads, subj.bone_tails), "height_m": float(subj.height())},
        "still": {"angles": all_arm_angles(subj, setup["still_pose"]),
                  "landmarks_3d": {n: np.round(X[i], 7).tolist() for i, n in enumerate(names)},
                  "landmarks_2d": truth_2d, "hidden": hidden,
                  "joints": joints_dict(subj, still_heads, still_tails)},
        "frames": frames_truth,
        "noise_px": params["noise_px"],
    }
    with open(paths["truth"], "w") as fh:
        json.dump(truth, fh, indent=1)
    if save_blend:
        scene.frame_set(frames[0] if frames else 0)
        bpy.ops.wm.save_as_mainfile(filepath=paths["scene_blend"], copy=True, compress=True)
        bpy.ops.wm.read_factory_settings(use_empty=True)
        add_sample_rig(bpy.context.scene)
        bpy.ops.wm.save_as_mainfile(filepath=paths["generic_blend"], copy=True, compress=True)
    return T
