"""A real generated Rigify rig (Blender's bundled Rigify add-on): roles resolve to the FK controls,
the Rig keeps the few dozen bones that matter, and posing the FK controls through apply_pose moves
Blender's skin like the engine's skinning of the read Rig."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mocap_addon import skeleton  # noqa: E402
from mocap_addon.blender import scene_io  # noqa: E402


@pytest.fixture(scope="module")
def rigify_rig():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    try:
        bpy.ops.preferences.addon_enable(module="rigify")
    except Exception as err:  # pragma: no cover - Rigify ships with Blender and the bpy module
        pytest.skip(f"Rigify not available: {err}")
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    bpy.ops.pose.rigify_generate()
    rig = next(o for o in bpy.context.scene.objects if o.type == 'ARMATURE' and o != meta)
    bpy.ops.object.mode_set(mode='OBJECT')
    yield meta, rig
    bpy.ops.preferences.addon_disable(module="rigify")  # leave the session as we found it


def _points_mesh(arm, bone_names, per_bone=5):
    """A vertex-only mesh: points just off each deform bone, weighted 1 to it."""
    pts, groups = [], []
    for n in bone_names:
        b = arm.data.bones[n]
        h, t = np.array(b.head_local), np.array(b.tail_local)
        z = np.array(b.matrix_local)[:3, 2]
        for s in np.linspace(0.15, 0.85, per_bone):
            pts.append(h + s * (t - h) + 0.03 * z)
            groups.append(n)
    me = bpy.data.meshes.new("pts")
    me.from_pydata([tuple(p) for p in pts], [], [])
    obj = bpy.data.objects.new("pts", me)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = arm
    obj.modifiers.new("Armature", 'ARMATURE').object = arm
    for i, n in enumerate(groups):
        vg = obj.vertex_groups.get(n) or obj.vertex_groups.new(name=n)
        vg.add([i], 1.0, 'REPLACE')
    return obj


def test_rigify_roles_resolve_to_fk_controls(rigify_rig):
    meta, rig = rigify_rig
    roles, missing = scene_io.resolve_roles(rig)
    assert not missing, missing
    assert roles["upper_arm_l"] == ["upper_arm_fk.L"] and roles["forearm_l"] == ["forearm_fk.L"]
    assert roles["hand_r"] == ["hand_fk.R"] and roles["shin_l"] == ["shin_fk.L"]
    assert roles["root"] == ["torso"]
    flat = [b for bl in roles.values() for b in bl]
    assert not any(b.startswith(("ORG-", "DEF-", "MCH-")) for b in flat)
    # the metarig is not a generated rig: its roles (if any) never include the FK controls
    assert "upper_arm_fk.L" not in [b.name for b in meta.data.bones]


def test_rigify_fk_pose_moves_skin_like_engine(rigify_rig):
    meta, rig = rigify_rig
    limbs = [f"DEF-{s}.{x}{seg}" for x in ("L", "R") for s in ("upper_arm", "forearm", "hand", "thigh", "shin",
                                                                "foot") for seg in ("", ".001")]
    limbs = [n for n in limbs if n in rig.data.bones]
    assert len(limbs) >= 18
    mesh = _points_mesh(rig, limbs)
    r = scene_io.rig_from_objects(rig, mesh)
    assert len(r.bone_names) < 120 < len(rig.data.bones), len(r.bone_names)
    j = r.bone_index("upper_arm_fk.L")
    assert r.weights[:, j].sum() > 5  # DEF-upper_arm.L and .001 moved onto the FK control
    pose = skeleton.identity_pose(r)
    for name, axis, ang in (("upper_arm_fk.L", [1, 0, 0.3], 0.5), ("forearm_fk.L", [1, 0, 0], 0.7),
                            ("hand_fk.L", [0, 0, 1], 0.4), ("thigh_fk.R", [1, 0, 0], -0.5),
                            ("shin_fk.R", [1, 0, 0], 0.6)):
        pose[r.bone_index(name)] = skeleton.axis_angle(axis, ang)
    rest = scene_io.evaluated_verts(mesh)
    scene_io.apply_pose(rig, r, pose)
    switched = [pb.name for pb in rig.pose.bones if "IK_FK" in pb.keys() and pb["IK_FK"] == 1.0]
    bpy.context.view_layer.update()
    ev = scene_io.evaluated_verts(mesh)
    ref = skeleton.skin(r, pose)
    moved = np.linalg.norm(ev - rest, axis=1).max()
    err = np.linalg.norm(ev - ref, axis=1)
    print(f"Rigify FK pose: Blender skin vs engine: max {err.max() * 100:.2f} cm, median "
          f"{np.median(err) * 100:.2f} cm; points moved up to {moved * 100:.1f} cm; IK_FK set on {switched}")
    assert switched and moved > 0.2
    assert np.abs(rest - r.verts).max() < 1e-5
    assert err.max() < 0.02
