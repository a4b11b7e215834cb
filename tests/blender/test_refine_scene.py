"""``mocap.refine_silhouettes``: the final subject model as new objects, overlays, undoable operator."""
import os
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
cv2 = pytest.importorskip("cv2")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "engine"))

from mocap_ui_util import fresh_scene, submodule  # noqa: E402


def test_refine_operator_builds_subject_and_overlays(tmp_path):
    import refine_scene as RS
    from mocap_addon import meshcheck as MC
    from mocap_addon.rig import load_sample_rig

    rig_builder = submodule("mocap_addon.blender.rig_builder")
    cam_io = submodule("mocap_addon.blender.cameras")
    submodule("mocap_addon.blender.refine_io")
    scene = fresh_scene()
    g = load_sample_rig()
    true = RS.make_true_subject(g)
    inter = RS.make_intermediate(g, true)
    cams = RS.make_cameras(size=(300, 400))[:4]
    masks = RS.make_masks(true, cams, supersample=2)
    generic_arm, generic_mesh = rig_builder.build_rig_objects(g, "MakeHuman", scene=scene)
    generic_before = np.array([v.co[:] for v in generic_mesh.data.vertices])
    arm_i, mesh_i = rig_builder.build_rig_objects(inter, "MakeHuman_intermediate", scene=scene,
                                                  generated="intermediate")
    st = scene.mocap
    st.intermediate_armature, st.intermediate_mesh = arm_i, mesh_i
    st.output_dir = str(tmp_path / "out")
    st.silhouette_source = 'MASKS'
    for c, m in zip(cams, masks):
        obj = cam_io.camera_to_blender(c, c.name, scene=scene)
        p = tmp_path / f"{c.name}_mask.png"
        cv2.imwrite(str(p), m)
        v = st.views.add()
        v.name = c.name
        v.camera = obj
        v.mask_path = str(p)
        v.width, v.height = c.size
        v.calibrated = True
    assert bpy.ops.mocap.refine_silhouettes.poll()
    assert bpy.ops.mocap.refine_silhouettes() == {'FINISHED'}
    arm_s = bpy.data.objects.get("MakeHuman_subject")
    mesh_s = bpy.data.objects.get("MakeHuman_subject_body")
    assert arm_s is not None and mesh_s is not None
    assert arm_s.get("mocap_generated") == "subject" and st.subject_armature == arm_s
    assert arm_s.users_collection[0].name == "Mocap"
    # the final skin fits the true one better than the intermediate; generic model untouched
    Vs = np.array([v.co[:] for v in mesh_s.data.vertices])
    di = MC.point_surface_distance(inter.verts, true.verts, true.faces)
    ds = MC.point_surface_distance(Vs, true.verts, true.faces)
    assert np.percentile(ds, 95) < 0.8 * np.percentile(di, 95)
    assert np.allclose(np.array([v.co[:] for v in generic_mesh.data.vertices]), generic_before)
    # per-view overlay PNGs exist and are loaded as images
    for c in cams:
        p = tmp_path / "out" / f"silhouette_{c.name}.png"
        assert p.is_file()
        img = cv2.imread(str(p))
        assert img.shape[:2] == (2 * c.size[1], 2 * c.size[0])
        assert (img[..., 2] > 200).sum() > 100          # the red final silhouette is drawn
        assert any(os.path.samefile(bpy.path.abspath(im.filepath), p) for im in bpy.data.images if im.filepath)
    # running again replaces the previous subject instead of piling up objects
    assert bpy.ops.mocap.refine_silhouettes() == {'FINISHED'}
    assert len([o for o in bpy.data.objects if o.get("mocap_generated") == "subject"]) == 2


def test_refine_operator_reports_missing_intermediate():
    submodule("mocap_addon.blender.refine_io")
    scene = fresh_scene()
    assert not bpy.ops.mocap.refine_silhouettes.poll()
    refine_io = submodule("mocap_addon.blender.refine_io")
    from mocap_addon.errors import MocapError as _E  # noqa: F401
    with pytest.raises(Exception, match="no intermediate model"):
        refine_io.refine_in_scene(scene)
