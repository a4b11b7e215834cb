"""Write tracked poses as keyframes on an armature, in bulk, on Blender 4.2 through 5.x.

Blender 4.4 introduced *slotted* (layered) actions: an action holds layers -> strips -> one
channelbag per slot, and the F-curves live in the channelbag; 5.0 removed the legacy
``Action.fcurves``.  :func:`fcurves_for` hides the difference: layered actions go through
``strip.channelbag(slot, ensure=True)``, older Blenders use ``action.fcurves``.

Keys are written with ``keyframe_points.add`` + ``foreach_set`` (one call per F-curve, not per key).
Re-writing a frame range replaces the keys inside that range only.  Quaternions are made sign
continuous (``q`` and ``-q`` are the same rotation; interpolating between opposite signs spins the
bone the long way round), also across the boundary with keys kept before the range.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..joints import matrix_to_quat

PROP_PREFIX = "mocap_E_"
"""Custom-property prefix of the per-frame criterion curves (``mocap_E_forearm_l`` ...)."""


# ------------------------------------------------------------------ action / slot / channelbag
def ensure_action(obj, name=None):
    """The object's action (created and assigned if missing; a slot is assigned on >= 4.4)."""
    ad = obj.animation_data or obj.animation_data_create()
    act = ad.action
    if act is None:
        act = bpy.data.actions.new(name or f"{obj.name}_mocap")
        ad.action = act
    if hasattr(act, "layers") and hasattr(ad, "action_slot"):
        slot = ad.action_slot
        if slot is None:
            slot = next((s for s in act.slots if s.target_id_type in ('OBJECT', 'UNSPECIFIED')), None) \
                if len(act.slots) else None
            if slot is None:
                slot = act.slots.new(id_type='OBJECT', name=obj.name)
            ad.action_slot = slot
    return act


def fcurves_for(obj):
    """The F-curve collection keyed for ``obj`` (channelbag of its slot on >= 4.4, else legacy)."""
    act = ensure_action(obj)
    if hasattr(act, "layers"):
        ad = obj.animation_data
        layer = act.layers[0] if len(act.layers) else act.layers.new("Layer")
        strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type='KEYFRAME')
        return strip.channelbag(ad.action_slot, ensure=True)
    return act


def _fcurve(owner, data_path, index, group):
    """Find or create one F-curve on a channelbag (>= 4.4) or legacy action."""
    fcs = owner.fcurves
    fc = fcs.find(data_path, index=index)
    if fc is not None:
        return fc
    if hasattr(owner, "slot"):  # a channelbag (>= 4.4): groups live on it
        fc = fcs.new(data_path, index=index)
        grp = owner.groups.get(group) or owner.groups.new(group)
        fc.group = grp
        return fc
    return fcs.new(data_path, index=index, action_group=group)


# ------------------------------------------------------------------ bulk writing
def set_keys(fc, frames, values, replace=True):
    """Set keys ``(frames[i], values[i])`` on an F-curve, replacing keys within the frame range.

    Parameters
    ----------
    fc : bpy.types.FCurve
    frames : (N,) float frame numbers, ascending.
    values : (N,) float.
    replace : bool, drop existing keys with ``frames.min() - 0.5 <= frame <= frames.max() + 0.5``.
    """
    frames = np.asarray(frames, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    kp = fc.keyframe_points
    n_old = len(kp)
    old = np.zeros(2 * n_old)
    if n_old:
        kp.foreach_get("co", old)
    old = old.reshape(-1, 2)
    if replace and n_old:
        keep = (old[:, 0] < frames.min() - 0.5) | (old[:, 0] > frames.max() + 0.5)
        old = old[keep]
    co = np.concatenate([old, np.stack([frames, values], axis=1)])
    co = co[np.argsort(co[:, 0], kind="stable")]
    kp.clear()
    kp.add(len(co))
    kp.foreach_set("co", co.ravel())
    if _LINEAR is not None:
        kp.foreach_set("interpolation", np.full(len(co), _LINEAR, dtype=np.int32))
    fc.update()


def _interp_enum():
    try:
        return bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    except Exception:  # pragma: no cover
        return None


_LINEAR = _interp_enum()


def continuous_quaternions(q, previous=None) -> np.ndarray:
    """(N, 4) quaternions with signs flipped so consecutive ones have a positive dot product.

    ``previous`` (4,) is the key before the range (continuity across the boundary).
    """
    q = np.array(q, dtype=np.float64, copy=True)
    ref = None if previous is None else np.asarray(previous, float)
    for i in range(len(q)):  # sequential by nature (N frames, a few hundred)
        if ref is not None and np.dot(q[i], ref) < 0:
            q[i] = -q[i]
        ref = q[i]
    return q


def write_pose_keys(arm_obj, frames, poses, bone_names, props=None, replace=True):
    """Key the local rotations of ``bone_names`` (and criterion custom properties) for all frames.

    Parameters
    ----------
    arm_obj : armature Object (the subject rig).
    frames : (N,) int scene frames.
    poses : (N, B, 3, 3) local rotations (``mocap_addon.skeleton`` = ``matrix_basis`` semantics),
        indexed like the rig's bones.
    bone_names : dict bone index -> pose-bone name to key.
    props : dict property name -> (N,) float, keyed as ``arm_obj[PROP_PREFIX + name]``.
    replace : bool, replace existing keys inside ``[min(frames), max(frames)]`` only.
    """
    frames = np.asarray(frames, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    owner = fcurves_for(arm_obj)
    for b, name in bone_names.items():
        pb = arm_obj.pose.bones.get(name)
        if pb is None:
            from ..errors import MocapError
            raise MocapError(f"armature {arm_obj.name!r} has no bone {name!r}")
        pb.rotation_mode = 'QUATERNION'
        dp = f'pose.bones["{bpy.utils.escape_identifier(name)}"].rotation_quaternion'
        fcs = [_fcurve(owner, dp, i, name) for i in range(4)]
        prev = None
        f0 = frames.min()
        if len(fcs[0].keyframe_points) and any(k.co[0] < f0 - 0.5 for k in fcs[0].keyframe_points):
            prev = np.array([fc.evaluate(f0 - 1) for fc in fcs])
        q = continuous_quaternions(matrix_to_quat(poses[:, b]), prev)
        for i in range(4):
            set_keys(fcs[i], frames, q[:, i], replace)
        pb.rotation_quaternion = q[-1]
    for pname, vals in (props or {}).items():
        key = PROP_PREFIX + pname
        vals = np.nan_to_num(np.asarray(vals, dtype=np.float64), nan=-1.0)
        if key not in arm_obj.keys():
            arm_obj[key] = 0.0
        try:
            ui = arm_obj.id_properties_ui(key)
            ui.update(description="Tracking criterion (mean |synthetic - real| per pixel, 0-255) per frame")
        except Exception:
            pass
        fc = _fcurve(owner, f'["{key}"]', 0, "Mocap criterion")
        set_keys(fc, frames, vals, replace)
        arm_obj[key] = float(vals[-1])


def read_pose_keys(arm_obj, frames, bone_name) -> np.ndarray:
    """(N, 4) keyed quaternions (w, x, y, z) of one bone at ``frames`` (evaluating its F-curves)."""
    owner = fcurves_for(arm_obj)
    dp = f'pose.bones["{bpy.utils.escape_identifier(bone_name)}"].rotation_quaternion'
    fcs = [owner.fcurves.find(dp, index=i) for i in range(4)]
    return np.array([[fc.evaluate(float(f)) for fc in fcs] for f in frames])
