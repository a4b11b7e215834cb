"""Cycles ground-truth footage for the tracker bench (never rendered by the tracker's renderer).

The subject (the sample MakeHuman body with S's procedural clothing: checkered sleeves with a
stripe so twist is visible) performs S's ``combined`` arm motion (elbow 0-140 deg, shoulder
elevation/rotation, forearm twist +-80 deg, a forearm crossing in front of the other) in front of a
cluttered background with moving props, filmed by two of the thesis's six cameras (:data:`DEFAULT_VIEWS`), rendered with
Cycles.  Frames are cached under ``artifacts/tracker_bench/<key>/`` with ``truth.npz`` (poses,
angles, true cameras) so a rerun does not re-render.

Used by ``bench/tracker.py`` (and nothing else); building blocks are S's
``mocap_addon.blender.synth_scene`` / ``motions`` / ``camrigs``.
"""
from __future__ import annotations

import os
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


DEFAULT_VIEWS = ("cam2", "cam6")
"""The bench's tracking pair: the thesis layout's left-side and front-right cameras (125 deg apart), so
each arm has a view that sees it. The generator's default pair (back cam3 + right side cam5) hides the
left forearm behind the torso whenever it flexes forwards (``--views cam3,cam5`` tracks that case); a
frontal pair (cam1 + cam6) sees forward flexion end-on in both views."""


def footage(n_frames=120, size=(640, 480), samples=8, seed=0, motion="combined", out_dir=None, log=print,
            need=None, views=DEFAULT_VIEWS):
    """Render (or load cached) footage.

    Returns
    -------
    dict with ``dir``, ``frames`` (N,) ints, ``poses`` (N, B, 3, 3), ``angles`` {side: {name: (N,)}},
    ``stills`` (list of 6 true still Cameras), ``video`` (list of 2 true video Cameras),
    ``pattern`` {view: printf path}, ``still_images`` {still camera name: path} (the subject in the
    capture stance, :func:`mocap_addon.motions.still_pose`, filmed by the 6 still cameras with the
    same lights).  ``need``: only the first ``need`` frames must exist (a partial cache is used as it is).
    """
    import bpy

    from mocap_addon.blender import synth_scene as ss
    from mocap_addon.blender.cameras import camera_to_blender
    from mocap_addon.blender.rig_builder import build_rig_objects
    from mocap_addon.blender.scene_io import apply_pose
    from mocap_addon.camrigs import thesis_layout, video_cameras
    from mocap_addon.motions import make_motion, still_pose
    from mocap_addon.rig import load_sample_rig

    from mocap_addon.blender.synth import VERSION

    # the generator's version is in the key: a fix to the motions or the scene re-renders the footage
    key = f"{motion}_{n_frames}f_{size[0]}x{size[1]}_s{samples}_seed{seed}_{'-'.join(views)}_v{VERSION}"
    out = out_dir or os.path.join(ROOT, "artifacts", "tracker_bench", key)
    rig = load_sample_rig()
    mo = make_motion(rig, motion, frames=n_frames, frame_start=1)
    stills = thesis_layout(size=size, subject_height=rig.height(), seed=seed, center=[0, 0, rig.height() * 0.62],
                           fill=(0.6, 0.8))
    video = video_cameras(stills, list(views))
    pattern = {c.name: os.path.join(out, c.name, "frame_%04d.png") for c in video}
    need = n_frames if need is None else min(need, n_frames)
    still_images = {c.name: os.path.join(out, "stills", f"{c.name}.png") for c in stills}
    done = all(os.path.exists(p % f) for p in pattern.values() for f in range(1, need + 1))
    done = done and all(os.path.exists(p) for p in still_images.values())
    if not done:
        os.makedirs(out, exist_ok=True)
        t0 = time.perf_counter()
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        coll = scene.collection
        arm_obj, mesh_obj = build_rig_objects(rig, "Truth", scene=scene)
        region, limb = ss.limb_attributes(rig)
        ss.set_point_attribute(mesh_obj.data, "synth_region", region)
        ss.set_point_attribute(mesh_obj.data, "synth_limb", limb)
        mesh_obj.data.materials.clear()
        mesh_obj.data.materials.append(ss.body_material(seed=seed))
        ss.build_background(coll, stills, seed=seed, frames=(1, n_frames))
        ss.build_lights(coll, seed=seed, subject_height=rig.height())
        ss.setup_world(scene)
        ss.setup_cycles(scene, samples=samples)
        scene.render.resolution_x, scene.render.resolution_y = size
        scene.render.resolution_percentage = 100
        cam_objs = [camera_to_blender(c, c.name, scene=scene) for c in video]
        if not all(os.path.exists(p) for p in still_images.values()):
            scene.frame_set(int(mo.frames[0]))
            apply_pose(arm_obj, rig, still_pose(rig))
            bpy.context.view_layer.update()
            for c in stills:
                scene.camera = camera_to_blender(c, f"still_{c.name}", scene=scene)
                scene.render.filepath = still_images[c.name]
                bpy.ops.render.render(write_still=True)
            log(f"footage: {len(stills)} stills rendered")
        for i, f in enumerate(mo.frames):
            scene.frame_set(int(f))
            apply_pose(arm_obj, rig, mo.poses[i])
            bpy.context.view_layer.update()
            for c, o in zip(video, cam_objs):
                p = pattern[c.name] % int(f)
                if os.path.exists(p):
                    continue
                os.makedirs(os.path.dirname(p), exist_ok=True)
                scene.camera = o
                scene.render.filepath = p
                bpy.ops.render.render(write_still=True)
            if i % 10 == 0:
                log(f"footage: frame {f}/{n_frames} ({time.perf_counter() - t0:.0f} s)")
        log(f"footage rendered in {time.perf_counter() - t0:.0f} s -> {out}")
    np.savez(os.path.join(out, "truth.npz"), frames=mo.frames, poses=mo.poses,
             **{f"angle:{s}:{a}": v for s, d in mo.angles.items() for a, v in d.items()})
    return {"dir": out, "frames": mo.frames, "poses": mo.poses, "angles": mo.angles, "stills": stills,
            "video": video, "pattern": pattern, "still_images": still_images, "rig": rig}
