"""Build step in Blender: capture.json -> solved camera objects + a NEW <generic>_intermediate model."""
import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mocap_ui_util as U  # noqa: E402

bpy = pytest.importorskip("bpy")


@pytest.fixture(scope="module")
def truth():
    from mocap_addon.calib_truth import make_truth
    return make_truth(1.0, seed=1)


def _write_capture(T, folder, drop=None):
    import cv2
    views = []
    for k, (names, uv) in T.observations.items():
        w, h = T.cameras[k].size
        img = os.path.join(folder, f"{k}.png")
        if not os.path.exists(img):
            cv2.imwrite(img, np.full((h, w, 3), 40, np.uint8))
        lms = {n: [float(a), float(b)] for n, (a, b) in zip(names, uv)}
        if drop and k == drop[0]:
            lms = dict(list(lms.items())[:drop[1]])
        views.append({"name": k, "image": f"{k}.png", "focal_px": float(T.cameras[k].focal), "landmarks": lms})
    path = os.path.join(folder, "capture.json")
    with open(path, "w") as f:
        json.dump({"format": "markerless-mocap/capture@1", "views": views,
                   "subject_height_m": float(T.subject.height())}, f)
    return path


@pytest.fixture()
def scene():
    U.addon()
    sc = U.fresh_scene()
    U.submodule("mocap_addon.blender.rig_builder").add_sample_rig(sc)
    return sc


def test_build_from_capture_lines_up_with_the_clicks(scene, truth, tmp_path):
    cams = U.submodule("mocap_addon.blender.cameras")
    generic = bpy.data.objects["MakeHuman_body"]
    before = np.array([v.co[:] for v in generic.data.vertices])
    cap = _write_capture(truth, str(tmp_path))
    assert bpy.ops.mocap.import_capture(filepath=cap) == {'FINISHED'}
    rep = str(tmp_path / "report.json")
    assert bpy.ops.mocap.build_intermediate_model(report_path=rep) == {'FINISHED'}
    st = scene.mocap
    arm, mesh = bpy.data.objects["MakeHuman_intermediate"], bpy.data.objects["MakeHuman_intermediate_body"]
    col = bpy.data.collections["Mocap"]
    assert arm.name in col.objects and mesh.name in col.objects and mesh.parent == arm
    assert st.intermediate_armature == arm and st.intermediate_mesh == mesh
    stance = json.loads(arm["mocap_stance_pose"])          # the generic pose behind the rest = stance
    assert "upperarm01.L" in stance and "lowerleg01.R" in stance
    after = np.array([v.co[:] for v in generic.data.vertices])
    assert np.array_equal(before, after)                                  # generic untouched
    # the solved Blender cameras project the new mesh's landmark vertices onto the clicks
    lm = json.loads(mesh["mocap_landmarks"])
    V = np.array([v.co[:] for v in mesh.data.vertices]) @ np.array(mesh.matrix_world)[:3, :3].T \
        + np.array(mesh.matrix_world)[:3, 3]
    errs = []
    for v in st.views:
        assert v.calibrated and v.reprojection_error_px > 0
        cam = cams.camera_from_blender(v.camera)
        assert v.camera.data.show_background_images and v.camera.data.background_images[0].image is not None
        names, uv = truth.observations[v.name]
        sel = [i for i, n in enumerate(names) if n in lm]
        proj = cam.project(V[[lm[names[i]] for i in sel]])
        errs.append(np.linalg.norm(proj - uv[sel], axis=1))
        placed = [x for x in v.landmarks if x.state == 'PLACED']
        assert placed and all(x.error_px >= 0 for x in placed)
    e = np.concatenate(errs)
    assert e.mean() < 2.5 and np.median(e) < 2.5
    assert 0 < st.calibration_error_px < 2.5
    with open(rep) as f:
        r = json.load(f)
    assert set(r["calibration"]["view_errors_px"]) == set(truth.cameras)
    assert r["calibration"]["given"]["focal_given"]["cam1"] and r["generic"]["untouched"]
    assert "elbow_l" in r["calibration"]["landmark_errors_px"]
    # rerun replaces the intermediate model instead of piling up copies
    assert bpy.ops.mocap.build_intermediate_model(stance_fit='OFF') == {'FINISHED'}
    assert not [o for o in bpy.data.objects if o.name.startswith("MakeHuman_intermediate.")]


def test_bad_view_is_reported_and_scene_unchanged(scene, truth, tmp_path):
    cap = _write_capture(truth, str(tmp_path), drop=("cam3", 4))
    bpy.ops.mocap.import_capture(filepath=cap)
    n_obj = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="view cam3 has 4 landmarks"):
        bpy.ops.mocap.build_intermediate_model()
    assert len(bpy.data.objects) == n_obj and "MakeHuman_intermediate" not in bpy.data.objects
    assert {'UNDO', 'REGISTER'} <= set(bpy.types.MOCAP_OT_build_intermediate_model.bl_options)


def test_batch_bridge_with_parsed_capture(scene, truth, tmp_path):
    from mocap_addon import jobs  # noqa: F401  (engine import path works too)
    jb = U.submodule("mocap_addon.jobs")
    bm = U.submodule("mocap_addon.blender.build_model")
    cap = jb.load_capture(_write_capture(truth, str(tmp_path)))
    lines = []
    res = bm.build_model_in_scene(scene, cap, stage="intermediate", bundle=True, stance=True, progress=lines.append)
    assert res["report"]["stages_run"] == ["intermediate"] and res["report"]["given"]["bundle_adjustment"]
    assert res["armature"].name == "MakeHuman_intermediate" and any("calibrated" in s for s in lines)
    json.dumps(res["report"])                                             # JSON-ready
