"""Export a tracked rig's action with Blender's bundled exporters (BVH, FBX)."""
from __future__ import annotations

import os
import tempfile

import bpy

from ..errors import MocapError


def find_subject_rig(scene, rig_name=None):
    """The armature to export: ``rig_name``, else the ``*_subject`` armature in collection Mocap,
    else the only animated armature."""
    if rig_name:
        obj = bpy.data.objects.get(rig_name)
        if obj is None or obj.type != 'ARMATURE':
            raise MocapError(f"no armature named {rig_name!r} in the scene")
        return obj
    arms = [o for o in scene.objects if o.type == 'ARMATURE']
    subj = [o for o in arms if o.name.endswith("_subject")]
    if len(subj) == 1:
        return subj[0]
    animated = [o for o in arms if o.animation_data and o.animation_data.action]
    if len(animated) == 1:
        return animated[0]
    names = ", ".join(o.name for o in arms) or "none"
    raise MocapError(f"cannot tell which armature to export (armatures: {names}); name one with --rig")


def _frame_range(obj, scene):
    ad = obj.animation_data
    if ad and ad.action:
        a, b = ad.action.frame_range
        return int(round(a)), int(round(b))
    return scene.frame_start, scene.frame_end


def export_action(scene, path, fmt, rig_name=None) -> dict:
    """Write ``path`` (.bvh or .fbx) from the rig's action. Written to a temporary file, then renamed.

    Returns a dict for the report (rig, format, frame range).
    """
    obj = find_subject_rig(scene, rig_name)
    f0, f1 = _frame_range(obj, scene)
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix="." + fmt, dir=folder)
    os.close(fd)
    from .output import _default_mode

    os.chmod(tmp, _default_mode())  # mkstemp makes 0600; an export is an ordinary output file
    view_layer = bpy.context.view_layer
    for o in view_layer.objects:
        o.select_set(False)
    obj.hide_set(False)
    obj.select_set(True)
    view_layer.objects.active = obj
    with bpy.context.temp_override(active_object=obj, object=obj, selected_objects=[obj]):
        try:
            if fmt == "bvh":
                res = bpy.ops.export_anim.bvh(filepath=tmp, frame_start=f0, frame_end=f1, rotate_mode='NATIVE',
                                              root_transform_only=False)
            else:
                for child in obj.children:
                    if child.type == 'MESH':
                        child.select_set(True)
                res = bpy.ops.export_scene.fbx(filepath=tmp, use_selection=True, object_types={'ARMATURE', 'MESH'},
                                               bake_anim=True, add_leaf_bones=False)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
    if 'FINISHED' not in res:
        os.unlink(tmp)
        raise MocapError(f"the {fmt.upper()} exporter failed for {obj.name}")
    os.replace(tmp, path)
    return {"rig": obj.name, "format": fmt, "path": path, "frame_start": f0, "frame_end": f1}
