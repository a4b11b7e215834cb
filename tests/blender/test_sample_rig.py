"""Sample rig in Blender: build, read back, pose (Blender's deform == engine LBS), role resolution for
Rigify / Mixamo / MPFB naming, generic-model discovery, the operator, and a 4-side look render."""
import importlib
import importlib.util
import json
import os
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Matrix  # noqa: E402

from mocap_addon import skeleton  # noqa: E402
from mocap_addon.blender import look, rig_builder, scene_io  # noqa: E402
from mocap_addon.errors import MocapError  # noqa: E402
from mocap_addon.rig import LANDMARKS, Rig, load_sample_rig  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _fresh():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


@pytest.fixture(scope="module")
def rig():
    return load_sample_rig()


def _random_pose(rig, seed=0, lo=0.2, hi=0.6):
    rng = np.random.default_rng(seed)
    pose = skeleton.identity_pose(rig)
    for b in range(rig.n_bones):
        pose[b] = skeleton.axis_angle(rng.normal(size=3), rng.uniform(lo, hi))
    return pose


def test_build_rest_pose_and_round_trip(rig):
    scene = _fresh()
    arm, mesh = rig_builder.add_sample_rig(scene)
    assert arm.users_collection[0].name == rig_builder.GENERIC_COLLECTION
    assert mesh.parent == arm and mesh.modifiers[0].object == arm
    # the evaluated (armature-deformed) rest mesh reproduces the rig's rest vertices
    ev = scene_io.evaluated_verts(mesh)
    assert np.abs(ev - rig.verts).max() < 1e-6
    # Blender bone frames: local x = rig.bone_rest x, y along head->tail, connections
    for b, name in enumerate(rig.bone_names):
        bone = arm.data.bones[name]
        M = np.array(bone.matrix_local)
        assert np.allclose(M[:3, :3], rig.bone_rest[b], atol=2e-5), name
        assert np.allclose(bone.head_local, rig.bone_heads[b], atol=1e-6)
        assert np.allclose(bone.tail_local, rig.bone_tails[b], atol=1e-6)
        p = rig.bone_parents[b]
        assert (bone.parent.name if bone.parent else None) == (rig.bone_names[p] if p >= 0 else None)
        if p >= 0 and np.allclose(rig.bone_heads[b], rig.bone_tails[p]):
            assert bone.use_connect, name
    assert len(mesh.data.uv_layers) == 1 and len(mesh.data.polygons) == len(rig.polys)
    assert json.loads(mesh["mocap_landmarks"]) == rig.landmarks
    # read back: identical arrays (float32 storage)
    r2 = scene_io.rig_from_objects(arm, mesh)
    assert r2.bone_names == rig.bone_names and (r2.bone_parents == rig.bone_parents).all()
    assert np.abs(r2.verts - rig.verts).max() < 1e-6
    assert np.abs(r2.weights - rig.weights).max() < 1e-6
    assert np.abs(r2.bone_rest - rig.bone_rest).max() < 2e-5
    assert (r2.polys == rig.polys).all() and np.abs(r2.loop_uv - rig.loop_uv).max() < 1e-6
    assert r2.landmarks == rig.landmarks and r2.roles == rig.roles and r2.bone_parts == rig.bone_parts


def test_apply_pose_matches_engine_skinning(rig):
    scene = _fresh()
    arm, mesh = rig_builder.build_rig_objects(rig, "Posed")
    r2 = scene_io.rig_from_objects(arm, mesh)
    pose = _random_pose(r2, seed=1)
    scene_io.apply_pose(arm, r2, pose)
    bpy.context.view_layer.update()
    ev = scene_io.evaluated_verts(mesh)
    ref = skeleton.skin(r2, pose)
    err = np.abs(ev - ref).max()
    moved = np.linalg.norm(ref - r2.verts, axis=1).max()
    print(f"Blender deform vs skeleton.skin: max {err:.2e} m (vertices moved up to {moved:.2f} m)")
    assert moved > 0.3 and err < 1e-4
    # also against the engine's own sample rig (same bone order, same frames)
    assert np.abs(ev - skeleton.skin(rig, pose)).max() < 1e-4


def test_mixamo_like_object_transform(rig):
    """An armature object with 0.01 scale and a 90 degree X rotation (FBX import): the Rig is in
    world metres and Blender's deform still equals the engine's."""
    scene = _fresh()
    T = np.array(Matrix.Rotation(np.pi / 2, 4, "X") @ Matrix.Diagonal((0.01, 0.01, 0.01, 1.0)))
    Ti = np.linalg.inv(T)
    local = lambda P: P @ Ti[:3, :3].T + Ti[:3, 3]  # noqa: E731
    rest_local = np.einsum("ij,bjk->bik", Ti[:3, :3] * 100.0, rig.bone_rest)
    r_local = Rig(name="cm", verts=local(rig.verts), faces=rig.faces, bone_names=rig.bone_names,
                  bone_parents=rig.bone_parents, bone_heads=local(rig.bone_heads),
                  bone_tails=local(rig.bone_tails), bone_rest=rest_local, weights=rig.weights,
                  landmarks=rig.landmarks, polys=rig.polys, loop_uv=rig.loop_uv)
    arm, mesh = rig_builder.build_rig_objects(r_local, "Armature")
    arm.matrix_world = Matrix(T.tolist())
    bpy.context.view_layer.update()
    r2 = scene_io.rig_from_objects(arm, mesh)
    assert np.abs(r2.verts - rig.verts).max() < 1e-5
    assert np.abs(r2.bone_heads - rig.bone_heads).max() < 1e-5
    assert np.abs(r2.bone_rest - rig.bone_rest).max() < 1e-4
    pose = _random_pose(r2, seed=2)
    scene_io.apply_pose(arm, r2, pose)
    bpy.context.view_layer.update()
    err = np.abs(scene_io.evaluated_verts(mesh) - skeleton.skin(r2, pose)).max()
    assert err < 1e-4, err


def _armature(names_parents, name="Rig"):
    """A bare armature from [(bone, parent, head, tail)]."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    ebs = {}
    for bname, parent, head, tail in names_parents:
        eb = arm.edit_bones.new(bname)
        eb.head, eb.tail = head, tail
        if parent:
            eb.parent = ebs[parent]
        ebs[bname] = eb
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def _chain(names, x=0.0):
    out, parent = [], None
    for i, n in enumerate(names):
        out.append((n, parent, (x, 0.0, 1.0 - 0.1 * i), (x, 0.0, 0.9 - 0.1 * i)))
        parent = n
    return out


def test_resolve_roles_rigify_mixamo_game_engine():
    _fresh()
    bones = _chain(["root", "torso", "spine_fk", "spine_fk.001", "spine_fk.002", "spine_fk.003"])
    for s, x in (("L", 0.2), ("R", -0.2)):
        bones += [(n, p, h, t) for n, p, h, t in _chain([f"upper_arm_fk.{s}", f"forearm_fk.{s}", f"hand_fk.{s}"], x)]
        bones += [(n, p, h, t) for n, p, h, t in _chain([f"thigh_fk.{s}", f"shin_fk.{s}", f"foot_fk.{s}"], x / 2)]
        bones += _chain([f"ORG-upper_arm.{s}", f"DEF-upper_arm.{s}", f"DEF-upper_arm.{s}.001", f"DEF-forearm.{s}",
                         f"MCH-upper_arm_ik.{s}", f"upper_arm_ik.{s}"], x)
    bones += _chain(["metarig_spine"])
    rigify = _armature(bones, "rigify")
    roles, missing = scene_io.resolve_roles(rigify)
    assert not missing, missing
    assert roles["upper_arm_l"] == ["upper_arm_fk.L"] and roles["forearm_r"] == ["forearm_fk.R"]
    assert roles["hand_l"] == ["hand_fk.L"] and roles["root"] == ["torso"]
    assert roles["spine"] == ["spine_fk.001", "spine_fk.002", "spine_fk.003"]
    assert not any(b.startswith(("ORG-", "DEF-", "MCH-")) for bl in roles.values() for b in bl)
    assert scene_io.rig_family(rigify) == "rigify"

    mix = []
    for pfx in ("mixamorig:",):
        mix = _chain([pfx + n for n in ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head")])
        for side, x in (("Left", 0.2), ("Right", -0.2)):
            mix += _chain([f"{pfx}{side}{n}" for n in ("Shoulder", "Arm", "ForeArm", "Hand", "HandIndex1")], x)
            mix += _chain([f"{pfx}{side}{n}" for n in ("UpLeg", "Leg", "Foot", "ToeBase")], x / 2)
    mixamo = _armature(mix, "mixamo")
    roles, missing = scene_io.resolve_roles(mixamo)
    assert not missing, missing
    assert roles["upper_arm_l"] == ["mixamorig:LeftArm"] and roles["forearm_r"] == ["mixamorig:RightForeArm"]
    assert roles["shin_l"] == ["mixamorig:LeftLeg"] and roles["spine"][0] == "mixamorig:Spine"
    names = [b.name for b in mixamo.data.bones]
    parents = np.array([names.index(b.parent.name) if b.parent else -1 for b in mixamo.data.bones])
    parts = scene_io.bone_parts_for(names, parents, roles)
    assert parts["mixamorig:LeftHandIndex1"] == "hand_l" and parts["mixamorig:RightToeBase"] == "foot_r"
    assert parts["mixamorig:Head"] == "head" and parts["mixamorig:LeftShoulder"] == "torso"
    assert parts["mixamorig:RightUpLeg"] == "thigh_r" and parts["mixamorig:LeftForeArm"] == "forearm_l"
    more = ["DEF-forearm.L", "DEF-upper_arm.R.001", "LeftEye", "jaw", "DEF-thigh.L", "calf_twist_01_r",
            "f_index.01.L", "DEF-spine.003", "ORG-shin.R"]
    parts = scene_io.bone_parts_for(more, np.full(len(more), -1), {})
    assert [parts[b] for b in more] == ["forearm_l", "upper_arm_r", "head", "head", "thigh_l", "shin_r",
                                        "hand_l", "torso", "shin_r"]

    ge = _chain(["root", "pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head"])
    for s, x in (("l", 0.2), ("r", -0.2)):
        ge += _chain([f"clavicle_{s}", f"upperarm_{s}", f"lowerarm_{s}", f"hand_{s}"], x)
        ge += _chain([f"thigh_{s}", f"calf_{s}", f"foot_{s}", f"ball_{s}"], x / 2)
    game = _armature(ge, "game")
    roles, missing = scene_io.resolve_roles(game)
    assert not missing, missing
    assert roles["upper_arm_r"] == ["upperarm_r"] and roles["shin_l"] == ["calf_l"]

    # an unrelated armature: everything is reported missing
    other = _armature(_chain(["a", "b"]), "other")
    roles, missing = scene_io.resolve_roles(other)
    assert not roles and "upper_arm_l" in missing


def test_rigify_weights_move_to_fk_controls():
    """DEF- weights follow the FK controls so engine posing of upper_arm_fk.L moves the arm skin."""
    _fresh()
    bones = _chain(["root", "torso"])
    bones += _chain(["DEF-upper_arm.L", "DEF-upper_arm.L.001"], 0.3)
    bones += [("upper_arm_fk.L", "torso", (0.3, 0, 1.0), (0.3, 0, 0.8))]
    arm = _armature(bones, "rigify_w")
    me = bpy.data.meshes.new("m")
    me.from_pydata([(0.3, 0.0, 0.95), (0.3, 0.0, 0.85), (0.0, 0.0, 0.95)], [], [(0, 1, 2)])
    mesh = bpy.data.objects.new("m", me)
    bpy.context.scene.collection.objects.link(mesh)
    mesh.modifiers.new("Armature", 'ARMATURE').object = arm
    for g, v in (("DEF-upper_arm.L", 0), ("DEF-upper_arm.L.001", 1), ("torso", 2)):
        mesh.vertex_groups.new(name=g).add([v], 1.0, 'REPLACE')
    r = scene_io.rig_from_objects(arm, mesh)
    j = r.bone_index("upper_arm_fk.L")
    assert np.allclose(r.weights[:2, j], 1.0) and r.weights[2, j] == 0
    pose = skeleton.identity_pose(r)
    pose[j] = skeleton.axis_angle([1, 0, 0], 0.5)
    moved = np.linalg.norm(skeleton.skin(r, pose) - r.verts, axis=1)
    assert moved[0] > 0.01 and moved[1] > 0.05 and moved[2] < 1e-9


def test_find_generic_model(rig):
    scene = _fresh()
    with pytest.raises(MocapError, match="no armature deforms a mesh"):
        scene_io.find_generic_model(scene)
    arm, mesh = rig_builder.add_sample_rig(scene)
    assert scene_io.find_generic_model(scene) == (arm, mesh)
    # pipeline outputs are not candidates
    a2, m2 = rig_builder.build_rig_objects(rig, "MakeHuman_subject")
    assert scene_io.find_generic_model(scene) == (arm, mesh)
    a4, m4 = rig_builder.build_rig_objects(rig, "Warped", generated="intermediate")
    assert a4["mocap_generated"] == "intermediate"
    assert scene_io.find_generic_model(scene) == (arm, mesh)
    a3, m3 = rig_builder.build_rig_objects(rig, "Other")
    with pytest.raises(MocapError, match="several armatures.*MakeHuman.*Other"):
        scene_io.find_generic_model(scene)
    assert scene_io.find_generic_model(scene, rig="Other") == (a3, m3)
    assert scene_io.find_generic_model(scene, mesh=m3.name) == (a3, m3)
    with pytest.raises(MocapError, match="no armature named 'Nope'"):
        scene_io.find_generic_model(scene, rig="Nope")
    # one armature deforming body + a small extra mesh (eyes, clothes): the body is the model
    scene = _fresh()
    arm, mesh = rig_builder.add_sample_rig(scene)
    me = bpy.data.meshes.new("eyes")
    me.from_pydata([(0, 0, 1.5), (0.01, 0, 1.5), (0, 0.01, 1.5)], [], [(0, 1, 2)])
    eyes = bpy.data.objects.new("eyes", me)
    scene.collection.objects.link(eyes)
    eyes.modifiers.new("Armature", 'ARMATURE').object = arm
    assert scene_io.find_generic_model(scene) == (arm, mesh)
    assert scene_io.deform_armature(eyes) == arm


def test_add_sample_rig_operator():
    """mocap.add_sample_rig registered from the extension package, undoable, selects the rig."""
    pkg = "markerless_mocap"
    if pkg not in sys.modules:
        spec = importlib.util.spec_from_file_location(pkg, os.path.join(ROOT, "__init__.py"),
                                                      submodule_search_locations=[ROOT])
        mod = importlib.util.module_from_spec(spec)
        sys.modules[pkg] = mod
        spec.loader.exec_module(mod)
    model = importlib.import_module(f"{pkg}.operators.model")
    op_cls = model.MOCAP_OT_add_sample_rig
    assert 'UNDO' in op_cls.bl_options and op_cls.bl_description
    registered = hasattr(bpy.types, "MOCAP_OT_add_sample_rig")
    if not registered:
        bpy.utils.register_class(op_cls)
    try:
        scene = _fresh()
        assert bpy.ops.mocap.add_sample_rig() == {'FINISHED'}
        arm = bpy.context.view_layer.objects.active
        assert arm.type == 'ARMATURE' and arm.select_get()
        assert any(o.type == 'MESH' and o.select_get() for o in scene.objects)
        assert arm.users_collection[0].name == "Mocap Generic"
        assert scene_io.find_generic_model(scene)[0] == arm
    finally:
        if not registered:
            bpy.utils.unregister_class(op_cls)


def test_render_four_sides(rig, artifacts):
    """Workbench renders of the rig from front/back/left/right with the landmarks as coloured balls
    (magenta = subject's left, blue = right, green = midline) to artifacts/sample_rig_<side>.png; the
    engine's projection of each landmark facing a camera lands on its ball's colour (so a wrong
    landmark side, a mirrored camera or a flipped image fails)."""
    scene = _fresh()
    arm, mesh = rig_builder.add_sample_rig(scene)
    look.add_landmark_markers({n: rig.verts[v] for n, v in rig.landmarks.items()}, radius=0.012)
    out = look.render_four_sides(scene, artifacts, prefix="sample_rig")
    facing = {"front": ["nose_tip", "chin", "jugular_notch", "navel", "nipple_l", "nipple_r", "shoulder_l",
                        "knee_l", "knee_r", "toe_l"],
              "left": ["ear_l", "elbow_l", "hip_l", "ankle_l", "shoulder_l"],
              "right": ["ear_r", "elbow_r", "hip_r", "ankle_r"],
              "back": ["c7", "sacrum", "heel_l", "heel_r"]}
    bad = []
    for side, names in facing.items():
        cam, path = out[side]
        assert os.path.getsize(path) > 1000
        px = look.read_png_rgb(path)
        assert px.shape == (cam.size[1], cam.size[0], 3)
        uv = cam.project(rig.landmark_positions(names))
        for name, (u, v) in zip(names, np.round(uv).astype(int)):
            r, g, b = px[v, u]
            # skin is r > g > b; the balls are magenta (left), blue (right), green (midline)
            want = {"l": min(r, b) > g + 0.1, "r": b > max(r, g) + 0.1,
                    "m": g > max(r, b) + 0.1}[look.marker_kind(name)]
            if not want:
                bad.append((side, name, (u, v), np.round([r, g, b], 2).tolist()))
    assert not bad, f"landmark balls not where the engine projects them: {bad}"
    assert set(rig.landmarks) == set(LANDMARKS)
