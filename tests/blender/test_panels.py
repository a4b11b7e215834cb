"""Panels, UI lists, status lines, the generic-model choice and the overlay, through bpy."""
import json
import os
import sys
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mocap_ui_util as U  # noqa: E402

bpy = pytest.importorskip("bpy")


def _png(path, w=160, h=120):
    import cv2
    os.makedirs(os.path.dirname(str(path)), exist_ok=True)
    assert cv2.imwrite(str(path), np.zeros((h, w, 3), np.uint8))
    return str(path)


class Rec:
    """A stand-in for ``UILayout`` that records calls and checks every property / operator named."""

    def __init__(self, log):
        object.__setattr__(self, "log", log)

    def __setattr__(self, k, v):
        self.log.append(("set", k, v))

    def __getattr__(self, name):
        log = self.log

        def call(*a, **k):
            log.append((name, a, k))
            if name in ("prop", "prop_search"):
                assert a[0].bl_rna.properties.get(a[1]) is not None, f"{a[0]} has no property {a[1]}"
                if name == "prop_search":
                    assert a[2].bl_rna.properties.get(a[3]) is not None
            if name == "template_list":
                assert hasattr(bpy.types, a[0]), a[0]
                assert a[2].bl_rna.properties.get(a[3]) is not None and a[4].bl_rna.properties.get(a[5]) is not None
            if name == "operator":
                mod, _, op = a[0].partition(".")
                rna = getattr(getattr(bpy.ops, mod), op).get_rna_type()
                return OpRec(rna, log)
            return Rec(log)
        return call


class OpRec:
    def __init__(self, rna, log):
        object.__setattr__(self, "rna", rna)
        object.__setattr__(self, "log", log)

    def __setattr__(self, k, v):
        assert self.rna.properties.get(k) is not None, f"operator {self.rna.identifier} has no property {k}"
        self.log.append(("opset", k, v))


def _draw_all(context):
    """Draw every Mocap panel and UI list row; returns the log of layout calls."""
    pkg = U.addon()
    import importlib
    main = importlib.import_module(pkg.__name__ + ".panels.main")
    pipe = importlib.import_module(pkg.__name__ + ".panels.pipeline")
    log = []
    for cls in main.classes + pipe.classes:
        if issubclass(cls, bpy.types.Panel):
            if hasattr(cls, "poll") and not cls.poll(context):
                continue
            cls.draw(SimpleNamespace(layout=Rec(log)), context)
    st = context.scene.mocap
    for v in st.views:
        main.MOCAP_UL_views.draw_item(None, context, Rec(log), st, v, 0, st, "active_view_index", 0)
        for lm in v.landmarks:
            main.MOCAP_UL_landmarks.draw_item(None, context, Rec(log), v, lm, 0, st, "active_landmark_index", 0)
    for r in st.roles:
        main.MOCAP_UL_roles.draw_item(None, context, Rec(log), st, r, 0, st, "active_role_index", 0)
    return log


def _labels(log):
    return [k.get("text", "") for name, a, k in log if name == "label"]


def _operators(log):
    return [a[0] for name, a, k in log if name == "operator"]


@pytest.fixture()
def scene():
    U.addon()
    return U.fresh_scene()


def test_panels_registered_in_workflow_order(scene):
    names = ["MOCAP_PT_model", "MOCAP_PT_views", "MOCAP_PT_landmarks", "MOCAP_PT_build", "MOCAP_PT_silhouettes",
             "MOCAP_PT_track", "MOCAP_PT_export"]
    classes = [getattr(bpy.types, n) for n in names]
    assert all(c.bl_category == "Mocap" and c.bl_space_type == 'VIEW_3D' and c.bl_region_type == 'UI'
               for c in classes)
    assert [c.bl_order for c in classes] == sorted(c.bl_order for c in classes)
    for n in ("MOCAP_UL_views", "MOCAP_UL_landmarks", "MOCAP_UL_roles"):
        assert hasattr(bpy.types, n)


def test_empty_scene_panels_say_what_is_missing(scene):
    log = _draw_all(bpy.context)
    labels = _labels(log)
    assert "no generic model" in labels and "no views" in labels
    assert any("add a view from a photo" in t for t in labels)
    ops = _operators(log)
    assert "mocap.add_view" in ops and "mocap.add_sample_rig" in ops and "mocap.import_capture" in ops


def test_buttons_only_for_registered_operators(scene):
    pkg = U.addon()
    import importlib
    main = importlib.import_module(pkg.__name__ + ".panels.main")
    log = []
    assert main.op_button(Rec(log), "mocap.no_such_step") is None and log == []
    assert main.op_button(Rec(log), "mocap.add_view") is not None
    log = _draw_all(bpy.context)
    for idname in ("mocap.build_intermediate_model", "mocap.refine_silhouettes", "mocap.track", "mocap.export"):
        registered = main.status.operator_available(idname)
        assert (idname in _operators(log)) == registered


def test_views_status_line_and_rows(scene, tmp_path):
    for n in ("c1", "c2", "c3"):
        bpy.ops.mocap.add_view(filepath=_png(tmp_path / f"{n}.png"))
    st = scene.mocap
    st.views[0].calibrated, st.views[0].reprojection_error_px = True, 1.0
    st.views[1].calibrated, st.views[1].reprojection_error_px = True, 1.6
    for i, name in enumerate(("head_top", "chin", "elbow_l")):
        bpy.ops.mocap.place_landmark(view="c1", landmark=name, pixel=(10.0 + i, 20.0))
        bpy.ops.mocap.place_landmark(view="c2", landmark=name, pixel=(30.0 + i, 20.0))
    log = _draw_all(bpy.context)
    labels = _labels(log)
    assert "2/3 views calibrated, 1.3 px" in labels
    assert "view c1 has 3 landmarks seen in another view; calibration needs at least 6" in labels
    assert "view c3 has 0 landmarks seen in another view; calibration needs at least 6" in labels
    assert "1.6 px" in labels  # per-view row of c2
    assert "c1: 0/32 placed" not in labels


def test_model_pick_sample_rig_and_roles(scene):
    bpy.ops.mocap.add_sample_rig()
    assert bpy.ops.mocap.pick_model() == {'FINISHED'}
    st = scene.mocap
    assert st.armature.type == 'ARMATURE' and st.mesh.type == 'MESH'
    roles = {r.name: r for r in st.roles}
    assert roles["upper_arm_l"].bones == "upperarm01.L, upperarm02.L" and roles["upper_arm_l"].auto
    scene_io = U.submodule("mocap_addon.blender.scene_io")
    model_io = U.submodule("mocap_addon.blender.model_io")
    # a manual mapping is stored in the scene and on the armature, where every later step reads it
    assert bpy.ops.mocap.set_role(role="hand_l", bones="lowerarm02.L") == {'FINISHED'}
    assert not roles["hand_l"].auto
    assert scene_io.resolve_roles(st.armature)[0]["hand_l"] == ["lowerarm02.L"]
    with pytest.raises(RuntimeError, match="has no bone 'nope'"):
        bpy.ops.mocap.set_role(role="hand_l", bones="nope")
    with pytest.raises(RuntimeError, match="unknown bone role"):
        bpy.ops.mocap.set_role(role="tail", bones="root")
    # editing the field in the UI (property update) does the same
    roles["hand_r"].bones = "lowerarm02.R"
    assert json.loads(st.armature["mocap_roles"])["hand_r"] == ["lowerarm02.R"]
    # a role cleared by hand shows as missing in the Model panel
    roles["forearm_l"].bones = ""
    status = [s for s in model_io.role_status(scene) if s[0] == "forearm_l"][0]
    assert status[3] is False
    labels = _labels(_draw_all(bpy.context))
    assert any(t.startswith("arm roles not mapped: forearm_l") for t in labels)
    assert any(t.startswith("13/14 roles, 32/32 landmark vertices") for t in labels)
    # resolve again: manual entries kept, cleared role resolved automatically
    bpy.ops.mocap.resolve_roles()
    assert roles["hand_l"].bones == "lowerarm02.L" and roles["forearm_l"].bones == "lowerarm01.L, lowerarm02.L"
    bpy.ops.mocap.resolve_roles(keep_manual=False)
    assert roles["hand_l"].bones == "wrist.L" and roles["hand_l"].auto


def test_pick_model_errors_leave_scene_unchanged(scene):
    with pytest.raises(RuntimeError, match="no armature deforms a mesh"):
        bpy.ops.mocap.pick_model()
    with pytest.raises(RuntimeError, match="no armature named 'Rig'"):
        bpy.ops.mocap.pick_model(armature="Rig")
    assert scene.mocap.armature is None and len(scene.mocap.roles) == 0


def test_overlay_geometry(scene, tmp_path):
    ov = U.submodule("mocap_addon.blender.overlay")
    cams = U.submodule("mocap_addon.blender.cameras")
    bpy.ops.mocap.add_view(filepath=_png(tmp_path / "cam1.png", 160, 120), focal_mode='PX', focal_px=150.0)
    v = scene.mocap.views[0]
    cam = cams.camera_from_blender(v.camera)
    P = {"head_top": np.array([0.0, 0.0, 1.3]), "wrist_l": np.array([0.3, 0.0, 0.9])}
    uv = cam.project(np.array([P["head_top"], P["wrist_l"]]))
    bpy.ops.mocap.place_landmark(view="cam1", landmark="head_top", pixel=tuple(uv[0] + (3.0, 4.0)))
    bpy.ops.mocap.place_landmark(view="cam1", landmark="chin", pixel=(10.0, 10.0))
    frame = (0.0, 0.0, 320.0, 240.0)  # 2 region px per photo px
    g = ov.overlay_geometry(v, frame, active_index=2)  # chin is index 2
    assert g["points"].shape == (2, 2) and len(g["reproj"]) == 0
    assert np.allclose(g["points"][1], (2 * 10.5, 240 - 2 * 10.5))
    assert np.allclose(g["point_colors"][1], ov.COL_ACTIVE) and np.allclose(g["point_colors"][0], ov.COL_PLACED)
    g = ov.overlay_geometry(v, frame, camera=cam, points3d=P)
    assert g["reproj"].shape == (2, 2) and g["lines"].shape == (2, 2)
    assert g["errors"][0] == pytest.approx(5.0, abs=1e-3)
    assert np.allclose(g["line_colors"][0], (1.0, 0.0, 0.0, 1.0), atol=1e-3)  # 5 px: red
    assert np.allclose(g["lines"][1], g["reproj"][0])


def test_overlay_draws_offscreen(scene, tmp_path):
    """Draw the overlay geometry into an offscreen buffer: the points land where they should."""
    gpu_util = U.submodule("mocap_addon.blender.gpu_util")
    try:
        gpu_util.init_gpu()
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"no GPU context: {e}")
    import gpu
    from mathutils import Matrix
    ov = U.submodule("mocap_addon.blender.overlay")
    w, h = 64, 48
    geom = {"points": np.array([[10.5, 20.5], [40.5, 30.5]], np.float32),
            "point_colors": np.array([[1, 0, 0, 1], [0, 0, 1, 1]], np.float32),
            "point_sizes": np.ones(2, np.float32),
            "reproj": np.zeros((0, 2), np.float32), "reproj_colors": np.zeros((0, 4), np.float32),
            "lines": np.array([[5.5, 5.5], [50.5, 5.5]], np.float32),
            "line_colors": np.array([[0, 1, 0, 1], [0, 1, 0, 1]], np.float32), "errors": np.zeros(1, np.float32)}
    off = gpu.types.GPUOffScreen(w, h)
    with off.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=(0.0, 0.0, 0.0, 0.0))
        proj = Matrix(((2 / w, 0, 0, -1), (0, 2 / h, 0, -1), (0, 0, 1, 0), (0, 0, 0, 1)))
        with gpu.matrix.push_pop():
            gpu.matrix.load_matrix(Matrix.Identity(4))
            gpu.matrix.load_projection_matrix(proj)
            ov.draw_geometry(geom, point_size=5.0)
        buf = fb.read_color(0, 0, w, h, 4, 0, 'FLOAT')
    off.free()
    img = gpu_util.buffer_to_numpy(buf).reshape(h, w, 4)  # row 0 = bottom = region y 0
    assert img[20, 10, 0] > 0.9 and img[20, 10, 2] < 0.1
    assert img[30, 40, 2] > 0.9
    assert img[5, 30, 1] > 0.9
    assert img[40, 60].max() < 0.1
