"""Build Blender objects (armature + skinned mesh) from an engine :class:`~mocap_addon.rig.Rig`.

The inverse of :func:`mocap_addon.blender.scene_io.rig_from_objects`: building a rig and reading
it back gives the same arrays (to float32 precision).

Stored ID properties (JSON strings, so they survive .blend save/load and library linking):

* mesh object ``mocap_landmarks``: ``{landmark name: vertex index}``
* armature object ``mocap_roles``: ``{role: [bone names]}``
* armature object ``mocap_bone_parts``: ``{bone name: body part}``
"""
from __future__ import annotations

import json

import bpy
import numpy as np
from mathutils import Matrix

from ..errors import MocapError
from ..rig import Rig, load_sample_rig

SKIN_RGBA = (0.80, 0.58, 0.47, 1.0)
GENERIC_COLLECTION = "Mocap Generic"


def _link(obj, collection, scene=None):
    if collection is None:
        collection = (scene or bpy.context.scene).collection
    collection.objects.link(obj)


def _edit_mode(arm_obj):
    """Enter edit mode on ``arm_obj`` (made active); returns a callable that restores object mode."""
    view_layer = bpy.context.view_layer
    view_layer.update()  # syncs layer collections with newly linked collections/objects
    if view_layer.objects.get(arm_obj.name) is None:
        raise MocapError(f"armature {arm_obj.name!r} is not in the current view layer "
                         "(is its collection excluded?)")
    prev_active = view_layer.objects.active
    if bpy.context.object is not None and bpy.context.object.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    view_layer.objects.active = arm_obj
    bpy.ops.object.mode_set(mode='EDIT')

    def leave():
        bpy.ops.object.mode_set(mode='OBJECT')
        if prev_active is not None and prev_active.name in view_layer.objects:
            view_layer.objects.active = prev_active
    return leave


def build_armature(rig: Rig, name="MakeHuman", collection=None, scene=None):
    """Armature object with one bone per rig bone, at the world origin.

    Each edit bone gets ``head``/``tail`` from the rig and its roll from ``rig.bone_rest``: the
    bone's local x axis (``bone.matrix_local`` column 0) equals ``bone_rest[:, :, 0]``.  A bone
    whose head coincides with its parent's tail (1e-6 m) is connected.

    Returns
    -------
    bpy.types.Object (type 'ARMATURE')
    """
    arm = bpy.data.armatures.new(name)
    arm_obj = bpy.data.objects.new(name, arm)
    _link(arm_obj, collection, scene)
    arm.display_type = 'OCTAHEDRAL'
    arm_obj.show_in_front = True
    leave = _edit_mode(arm_obj)
    try:
        ebs = []
        for b, bname in enumerate(rig.bone_names):
            eb = arm.edit_bones.new(bname)
            h, t = rig.bone_heads[b], rig.bone_tails[b]
            eb.head, eb.tail = h.tolist(), t.tolist()
            M = np.eye(4)
            M[:3, :3] = rig.bone_rest[b]
            M[:3, 3] = h
            eb.matrix = Matrix(M.tolist())  # sets roll (and the tail along y at the same length)
            eb.tail = t.tolist()  # exact tail; y already points along head -> tail
            ebs.append(eb)
        for b, eb in enumerate(ebs):
            p = int(rig.bone_parents[b])
            if p >= 0:
                eb.parent = ebs[p]
                eb.use_connect = bool(np.linalg.norm(rig.bone_heads[b] - rig.bone_tails[p]) < 1e-6)
    finally:
        leave()
    arm_obj["mocap_bone_order"] = json.dumps(list(rig.bone_names))  # Blender reorders bones
    arm_obj["mocap_roles"] = json.dumps(rig.roles)
    arm_obj["mocap_bone_parts"] = json.dumps(rig.bone_parts)
    for pb in arm_obj.pose.bones:
        pb.rotation_mode = 'QUATERNION'
    return arm_obj


def build_mesh(rig: Rig, name="MakeHuman_body", collection=None, scene=None):
    """Mesh object (no armature yet) from ``rig``: quads (``rig.polys``) or triangles, UVs, one
    vertex group per weighted bone, landmarks as ``mocap_landmarks``, a skin material.

    Returns
    -------
    bpy.types.Object (type 'MESH')
    """
    me = bpy.data.meshes.new(name)
    polys = rig.polys if rig.polys is not None else rig.faces
    me.from_pydata(np.asarray(rig.verts, np.float64).tolist(), [], np.asarray(polys).tolist())
    if rig.loop_uv is not None and rig.polys is not None:
        uv = me.uv_layers.new(name="UVMap")
        uv.data.foreach_set("uv", np.asarray(rig.loop_uv, np.float32).ravel())
    me.polygons.foreach_set("use_smooth", np.ones(len(me.polygons), dtype=bool))
    me.update()
    me.materials.append(skin_material())
    obj = bpy.data.objects.new(name, me)
    _link(obj, collection, scene)
    set_vertex_weights(obj, rig.bone_names, rig.weights)
    obj["mocap_landmarks"] = json.dumps({k: int(v) for k, v in rig.landmarks.items()})
    return obj


def set_vertex_weights(obj, bone_names, weights):
    """Vertex groups from a dense weight matrix.

    Parameters
    ----------
    obj : mesh object
    bone_names : list[str], length B
    weights : (V, B) float; zeros are not stored.

    Blender has no bulk setter for deform weights; ``VertexGroup.add`` takes many vertices with one
    weight, so each bone's vertices are grouped by identical weight (one call per distinct value,
    ~10k calls for the sample rig instead of one per vertex and bone).
    """
    W = np.asarray(weights, dtype=np.float32)
    for b, bname in enumerate(bone_names):
        col = W[:, b]
        idx = np.flatnonzero(col > 0)
        if idx.size == 0:
            continue
        vg = obj.vertex_groups.get(bname) or obj.vertex_groups.new(name=bname)
        vals, inv = np.unique(col[idx], return_inverse=True)
        order = np.argsort(inv, kind="stable")
        splits = np.cumsum(np.bincount(inv, minlength=len(vals)))[:-1]
        for val, members in zip(vals, np.split(idx[order], splits)):
            vg.add(members.tolist(), float(val), 'REPLACE')


def skin_material(name="Mocap Skin"):
    """A simple skin-coloured Principled BSDF material (also coloured for Workbench/solid view)."""
    mat = bpy.data.materials.get(name)
    if mat is not None:
        return mat
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = SKIN_RGBA
    mat.roughness = 0.6
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True  # always on (and deprecated) from 5.0
    bsdf = next((n for n in mat.node_tree.nodes if n.type == 'BSDF_PRINCIPLED'), None)
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = SKIN_RGBA
        bsdf.inputs["Roughness"].default_value = 0.6
    return mat


def build_rig_objects(rig: Rig, name="MakeHuman", collection=None, scene=None, generated=None):
    """Armature + skinned mesh for ``rig``.

    Parameters
    ----------
    rig : Rig
        Arrays in world space (metres, Z up).
    name : str
        Armature object name; the mesh is ``<name>_body``.
    collection : bpy.types.Collection, optional
        Where both objects are linked (default the scene collection); must be in the view layer.
    generated : str, optional
        Marks pipeline outputs (e.g. ``"intermediate"``, ``"subject"``): stored as the ID property
        ``mocap_generated`` on both objects, so :func:`scene_io.find_generic_model` never takes
        them for the user's generic model.

    Returns
    -------
    (armature_obj, mesh_obj)
        The mesh is parented to the armature and deformed by an Armature modifier (linear blend,
        no preserve-volume), so its evaluated rest pose equals ``rig.verts``.
    """
    arm_obj = build_armature(rig, name, collection, scene)
    mesh_obj = build_mesh(rig, f"{name}_body", collection, scene)
    mesh_obj.parent = arm_obj
    mesh_obj.matrix_parent_inverse = Matrix.Identity(4)
    mod = mesh_obj.modifiers.new("Armature", 'ARMATURE')
    mod.object = arm_obj
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    mod.use_deform_preserve_volume = False
    if generated:
        arm_obj["mocap_generated"] = mesh_obj["mocap_generated"] = str(generated)
    return arm_obj, mesh_obj


def generic_collection(scene, name=GENERIC_COLLECTION):
    """The ``Mocap Generic`` collection under the scene collection (created when missing)."""
    col = bpy.data.collections.get(name)
    if col is None:
        col = bpy.data.collections.new(name)
    if scene.collection.children.get(col.name) is None and col not in scene.collection.children_recursive:
        scene.collection.children.link(col)
    return col


def add_sample_rig(scene=None, collection=None, name="MakeHuman"):
    """Add the embedded CC0 MakeHuman body (see :func:`mocap_addon.rig.load_sample_rig`).

    Parameters
    ----------
    scene : bpy.types.Scene, optional (default the context scene)
    collection : bpy.types.Collection, optional (default the ``Mocap Generic`` collection)

    Returns
    -------
    (armature_obj, mesh_obj)
    """
    scene = scene or bpy.context.scene
    if collection is None:
        collection = generic_collection(scene)
    return build_rig_objects(load_sample_rig(), name=name, collection=collection, scene=scene)
