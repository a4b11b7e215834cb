"""Captured motion for synthetic takes: a BVH clip, imported with Blender's bundled importer
(``io_anim_bvh``), retargeted to a rig's arms through the anatomical angles of ARCHITECTURE.md §5
(:func:`mocap_addon.motions.retarget_arm_angles`), so real captured motion can drive the subject.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..errors import MocapError
from ..motions import match_source_joints, motion_from_angles, retarget_arm_angles


def _enable_importer():
    if not hasattr(bpy.ops.import_anim, "bvh") or not bpy.ops.import_anim.bvh.poll():
        import addon_utils

        addon_utils.enable("io_anim_bvh", default_set=True)


def bvh_joint_tracks(path, max_frames=None, scene=None):
    """World joint positions of a BVH clip.

    Parameters
    ----------
    path : str, .bvh file.
    max_frames : int, optional — at most this many frames from the start of the clip.

    Returns
    -------
    joints : dict joint name (``motions.BVH_JOINTS`` keys) -> (N, 3) float64 positions (Blender
        world, the importer's Y-up -> Z-up conversion applied); fps : float.
    The imported armature and its action are removed again.
    """
    scene = scene or bpy.context.scene
    _enable_importer()
    before = set(bpy.data.objects)
    acts_before = set(bpy.data.actions)
    frame0 = scene.frame_current
    try:
        res = bpy.ops.import_anim.bvh(filepath=str(path), global_scale=1.0, frame_start=1, use_fps_scale=False,
                                      update_scene_fps=False, update_scene_duration=False, rotate_mode='NATIVE',
                                      axis_forward='-Z', axis_up='Y')
    except RuntimeError as e:
        raise MocapError(f"{path}: could not import the BVH file ({e})") from None
    if 'FINISHED' not in res:
        raise MocapError(f"{path}: the BVH importer did not finish")
    new = [o for o in bpy.data.objects if o not in before]
    try:
        arm = next((o for o in new if o.type == 'ARMATURE'), None)
        if arm is None:
            raise MocapError(f"{path}: no skeleton in the BVH file")
        names = match_source_joints([b.name for b in arm.pose.bones])
        act = arm.animation_data.action if arm.animation_data else None
        f0, f1 = (int(round(x)) for x in act.frame_range) if act else (1, 1)
        n = f1 - f0 + 1 if max_frames is None else min(int(max_frames), f1 - f0 + 1)
        out = {j: np.empty((n, 3)) for j in names}
        for i in range(n):
            scene.frame_set(f0 + i)
            M = np.array(arm.matrix_world)
            for j, b in names.items():
                h = np.array(arm.pose.bones[b].head)
                out[j][i] = M[:3, :3] @ h + M[:3, 3]
        fps = scene.render.fps / scene.render.fps_base
        return out, float(fps)
    finally:
        for o in new:
            data = o.data
            bpy.data.objects.remove(o, do_unlink=True)
            if data is not None and data.users == 0 and isinstance(data, bpy.types.Armature):
                bpy.data.armatures.remove(data)
        for a in set(bpy.data.actions) - acts_before:
            bpy.data.actions.remove(a)
        scene.frame_set(frame0)


def bvh_motion(path, rig, max_frames=None, frame_start=1, scene=None):
    """A :class:`mocap_addon.motions.Motion` on ``rig`` from a BVH clip (arms only).

    Forearm twist is not observable from the BVH joint positions and stays 0.
    """
    joints, _ = bvh_joint_tracks(path, max_frames=max_frames, scene=scene)
    ang = retarget_arm_angles(joints)
    return motion_from_angles(rig, ang, name="bvh:" + str(path).replace("\\", "/").rsplit("/", 1)[-1],
                              frame_start=frame_start)
