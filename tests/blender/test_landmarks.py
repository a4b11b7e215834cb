"""Landmark operators through bpy: vertex assignment, placement, prediction, clip tracks, errors."""
import json
import os
import sys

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


@pytest.fixture()
def scene(tmp_path):
    U.addon()
    sc = U.fresh_scene()
    bpy.ops.mocap.add_view(filepath=_png(tmp_path / "cam1.png"), focal_mode='PX', focal_px=150.0)
    return sc


def _lm(view, name):
    return [x for x in view.landmarks if x.name == name][0]


def _state(scene):
    return [(v.name, [(lm.name, lm.state, lm.x, lm.y) for lm in v.landmarks]) for v in scene.mocap.views]


def test_place_and_advance_and_clear(scene):
    st = scene.mocap
    v = st.views[0]
    assert bpy.ops.mocap.place_landmark(view="cam1", landmark="elbow_l", pixel=(100.25, 60.5)) == {'FINISHED'}
    lm = _lm(v, "elbow_l")
    assert lm.state == 'PLACED' and (lm.x, lm.y) == (100.25, 60.5)
    # default landmark = the active one
    st.active_landmark_index = 0
    bpy.ops.mocap.place_landmark(view="cam1", pixel=(80.0, 5.0))
    assert _lm(v, "head_top").state == 'PLACED'
    vio = U.submodule("mocap_addon.blender.views_io")
    names = [x.name for x in v.landmarks]
    assert names[vio.next_missing(v, 0)] == "nose_tip"
    assert names[vio.next_missing(v, names.index("elbow_r") - 1)] == "elbow_r"
    assert names[vio.next_missing(v, names.index("shoulder_r"))] == "elbow_r"  # skips placed elbow_l
    bpy.ops.mocap.clear_landmark(view="cam1", landmark="elbow_l")
    assert _lm(v, "elbow_l").state == 'MISSING'


def test_place_through_invoke_with_explicit_args(scene):
    """The UI entry point (invoke) runs the headless path when a pixel is given."""
    assert bpy.ops.mocap.place_landmark('INVOKE_DEFAULT', view="cam1", landmark="knee_l",
                                        pixel=(12.0, 34.0)) == {'FINISHED'}
    assert _lm(scene.mocap.views[0], "knee_l").state == 'PLACED'
    # without a pixel and without a camera view (background: no 3D View) it refuses, changing nothing
    before = _state(scene)
    with pytest.raises(RuntimeError, match="look through a view's camera first|give pixel="):
        bpy.ops.mocap.place_landmark('INVOKE_DEFAULT', view="cam1", landmark="knee_r")
    with pytest.raises(RuntimeError, match="give pixel="):
        bpy.ops.mocap.place_landmark(view="cam1", landmark="knee_r")
    assert _state(scene) == before


def test_place_bad_input_leaves_scene_unchanged(scene):
    bpy.ops.mocap.place_landmark(view="cam1", landmark="chin", pixel=(10.0, 10.0))
    before = _state(scene)
    with pytest.raises(RuntimeError, match="unknown landmark name 'elbow_x'"):
        bpy.ops.mocap.place_landmark(view="cam1", landmark="elbow_x", pixel=(10.0, 10.0))
    with pytest.raises(RuntimeError, match=r"outside the 160x120 photo"):
        bpy.ops.mocap.place_landmark(view="cam1", landmark="chin", pixel=(160.0, 10.0))
    with pytest.raises(RuntimeError, match=r"outside"):
        bpy.ops.mocap.place_landmark(view="cam1", landmark="chin", pixel=(10.0, -0.6))
    with pytest.raises(RuntimeError, match="no view named 'nope'"):
        bpy.ops.mocap.place_landmark(view="nope", landmark="chin", pixel=(10.0, 10.0))
    assert _state(scene) == before
    # the photo border itself is inside (pixel centres: [-0.5, w-0.5])
    bpy.ops.mocap.place_landmark(view="cam1", landmark="chin", pixel=(159.5, -0.5))


def test_view_without_camera_is_a_clear_error(scene, tmp_path):
    v = scene.mocap.views[0]
    cam = v.camera
    bpy.data.objects.remove(cam)
    assert v.camera is None
    with pytest.raises(RuntimeError, match="view cam1 has no camera object"):
        bpy.ops.mocap.set_active_view(view="cam1")
    with pytest.raises(RuntimeError, match="view cam1 has no camera object"):
        bpy.ops.mocap.update_view_camera(view="cam1")
    # a calibrated view that lost its camera: prediction and capture export say so, change nothing
    vio = U.submodule("mocap_addon.blender.views_io")
    v.calibrated = True
    vio.set_points3d(scene, {"chin": (0.0, 0.0, 1.5)})
    before = _state(scene)
    with pytest.raises(RuntimeError, match="view cam1 has no camera object"):
        bpy.ops.mocap.predict_landmarks()
    v.camera_given = True
    with pytest.raises(RuntimeError, match="view cam1 has no camera object"):
        bpy.ops.mocap.export_capture(filepath=str(tmp_path / "c.json"))
    assert _state(scene) == before and not (tmp_path / "c.json").exists()


def test_assign_vertex_headless_and_edit_mode(scene):
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    scene.mocap.mesh = cube
    assert bpy.ops.mocap.assign_landmark_vertex(landmark="navel", vertex=5) == {'FINISHED'}
    assert json.loads(cube["mocap_landmarks"]) == {"navel": 5}
    with pytest.raises(RuntimeError, match="vertex 99 does not exist"):
        bpy.ops.mocap.assign_landmark_vertex(landmark="chin", vertex=99)
    with pytest.raises(RuntimeError, match="unknown landmark name"):
        bpy.ops.mocap.assign_landmark_vertex(landmark="chinn", vertex=1)
    with pytest.raises(RuntimeError, match="enter Edit Mode"):
        bpy.ops.mocap.assign_landmark_vertex(landmark="chin")
    assert json.loads(cube["mocap_landmarks"]) == {"navel": 5}
    # Edit Mode: the single selected vertex
    bpy.ops.object.mode_set(mode='EDIT')
    import bmesh
    bm = bmesh.from_edit_mesh(cube.data)
    for vt in bm.verts:
        vt.select = vt.index == 3
    bm.select_history.clear()
    bmesh.update_edit_mesh(cube.data)
    assert bpy.ops.mocap.assign_landmark_vertex(landmark="chin") == {'FINISHED'}
    bpy.ops.object.mode_set(mode='OBJECT')
    assert json.loads(cube["mocap_landmarks"]) == {"navel": 5, "chin": 3}
    # recorded for capture export as model_landmarks
    vio = U.submodule("mocap_addon.blender.views_io")
    assert vio.scene_to_capture(scene).model_landmarks == {"navel": 5, "chin": 3}


def _two_calibrated_views(scene, tmp_path):
    cams = U.submodule("mocap_addon.blender.cameras")
    vio = U.submodule("mocap_addon.blender.views_io")
    from mocap_addon.camera import Camera, look_at, make_K
    bpy.ops.mocap.add_view(filepath=_png(tmp_path / "cam2.png", 120, 160))
    truth = {}
    for v, c in zip(scene.mocap.views, ((0.0, -4.0, 1.0), (3.0, -3.0, 1.5))):
        R, t = look_at(c, (0.0, 0.0, 1.0))
        size = (v.width, v.height)
        truth[v.name] = Camera(make_K(140.0, size), R, t, size=size, name=v.name)
        cams.camera_to_blender(truth[v.name], obj=v.camera)
        v.calibrated = True
    P = {"head_top": (0.0, 0.0, 1.6), "wrist_l": (0.3, 0.0, 0.9), "knee_r": (-0.1, 0.05, 0.5)}
    vio.set_points3d(scene, P)
    return truth, P


def test_predict_missing(scene, tmp_path):
    truth, P = _two_calibrated_views(scene, tmp_path)
    v1, v2 = scene.mocap.views
    uv1 = truth["cam1"].project(np.array([P["head_top"]]))[0]
    bpy.ops.mocap.place_landmark(view="cam1", landmark="head_top", pixel=tuple(uv1 + (1.5, 0.0)))
    assert bpy.ops.mocap.predict_landmarks() == {'FINISHED'}
    for v in (v1, v2):
        for name in ("wrist_l", "knee_r"):
            lm = _lm(v, name)
            exp = truth[v.name].project(np.array([P[name]]))[0]
            assert lm.state == 'PREDICTED' and np.hypot(lm.x - exp[0], lm.y - exp[1]) < 1e-3
    head = _lm(v1, "head_top")
    assert head.state == 'PLACED' and head.error_px == pytest.approx(1.5, abs=1e-3)
    assert _lm(v2, "head_top").state == 'PREDICTED'
    assert _lm(v1, "chin").state == 'MISSING'  # no 3D point: stays missing
    # confirm one, then all
    bpy.ops.mocap.confirm_landmarks(view="cam1", landmark="wrist_l")
    assert _lm(v1, "wrist_l").state == 'PLACED' and _lm(v1, "knee_r").state == 'PREDICTED'
    bpy.ops.mocap.confirm_landmarks(view="cam2", all=True)
    assert all(lm.state != 'PREDICTED' for lm in v2.landmarks)
    # predicted landmarks are not exported as data
    vio = U.submodule("mocap_addon.blender.views_io")
    cap = vio.scene_to_capture(scene)
    assert set(cap.views[0].landmarks) == {"head_top", "wrist_l"}


def test_predict_needs_two_calibrated_views(scene, tmp_path):
    _two_calibrated_views(scene, tmp_path)
    scene.mocap.views[1].calibrated = False
    before = _state(scene)
    with pytest.raises(RuntimeError, match="1 view\\(s\\) calibrated; predicting landmarks needs at least 2"):
        bpy.ops.mocap.predict_landmarks()
    assert _state(scene) == before


def test_import_clip_tracks(scene, tmp_path):
    # a clip that is the photo downscaled by 2 (80x60); markers at known normalised positions
    clip_png = _png(tmp_path / "clip" / "f_0001.png", 80, 60)
    clip = bpy.data.movieclips.load(clip_png)
    assert tuple(clip.size) == (80, 60)
    for name, co in (("wrist_l", (0.25, 0.75)), ("knee_r", (0.5, 0.5)), ("bogus", (0.1, 0.1))):
        tr = clip.tracking.tracks.new(name=name, frame=clip.frame_start)
        tr.markers.find_frame(clip.frame_start).co = co
    v = scene.mocap.views[0]
    assert bpy.ops.mocap.import_clip_tracks(view="cam1", clip=clip.name) == {'FINISHED'}
    w = _lm(v, "wrist_l")
    # photo is 160x120: x = 0.25 * 160 - 0.5, y = (1 - 0.75) * 120 - 0.5
    assert w.state == 'PLACED' and (w.x, w.y) == pytest.approx((39.5, 29.5))
    assert (_lm(v, "knee_r").x, _lm(v, "knee_r").y) == pytest.approx((79.5, 59.5))
    with pytest.raises(RuntimeError, match="no Movie Clip named"):
        bpy.ops.mocap.import_clip_tracks(view="cam1", clip="nope")
    with pytest.raises(RuntimeError, match="has no video clip"):
        bpy.ops.mocap.import_clip_tracks(view="cam1")


def test_region_pixel_pure_functions():
    from mocap_addon.viewcoords import frame_from_corners, nearest, pixel_to_region, region_to_pixel
    frame = frame_from_corners([(300, 250), (300, 50), (20, 50), (20, 250)])
    assert frame == (20.0, 50.0, 300.0, 250.0)
    size = (140, 100)
    # frame corners are the photo's outer border; pixel centres are half a pixel inside
    assert region_to_pixel((20, 250), frame, size) == pytest.approx((-0.5, -0.5))
    assert region_to_pixel((300, 50), frame, size) == pytest.approx((139.5, 99.5))
    assert region_to_pixel((21, 248), frame, size) == pytest.approx((0.0, 0.5))
    rng = np.random.default_rng(0)
    px = rng.uniform(0, 100, size=(10, 2))
    assert np.allclose(region_to_pixel(pixel_to_region(px, frame, size), frame, size), px)
    assert nearest([(0, 0), (10, 10)], (9, 8), 5) == 1 and nearest([(0, 0)], (9, 8), 5) == -1


def test_modal_click_drag_delete_esc(scene):
    """Drive the modal operator's event handling with a stand-in camera-view region."""
    import types
    from types import SimpleNamespace
    from mathutils import Matrix

    pkg = U.addon()
    import importlib
    ops = importlib.import_module(pkg.__name__ + ".operators.landmarks")
    Op = ops.MOCAP_OT_place_landmark
    st = scene.mocap
    v = st.views[0]
    obj = v.camera
    bpy.context.view_layer.update()
    # region 400x300 showing the 160x120 frame at 2 px per photo px, lower-left corner at (40, 30)
    rw, rh, s = 400, 300, 2.0
    dg = bpy.context.evaluated_depsgraph_get()
    P = obj.calc_matrix_camera(dg, x=160, y=120)
    fw, fh = s * 160, s * 120
    win = Matrix(((fw / rw, 0, 0, 0), (0, fh / rh, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1))) @ P
    headers = []
    area = SimpleNamespace(type='VIEW_3D', header_text_set=headers.append, tag_redraw=lambda: None)
    # the main region sits at window (100, 50); the operator may have been started from the sidebar
    region = SimpleNamespace(x=100, y=50, width=rw, height=rh, type='WINDOW')
    rv3d = SimpleNamespace(perspective_matrix=win @ obj.matrix_world.inverted(), view_perspective='CAMERA')
    ctx = SimpleNamespace(scene=scene, region=SimpleNamespace(x=700, y=50, width=60, height=rh), area=area,
                          region_data=None)
    fake = SimpleNamespace(_view=v, _drag=None, _region=region, _rv3d=rv3d)
    for name in ("_mouse", "_pixel", "_hit", "_status", "_finish"):
        setattr(fake, name, types.MethodType(getattr(Op, name), fake))

    def ev(t, value='PRESS', px=None):
        x, y = (0, 0) if px is None else (40 + (px[0] + 0.5) * s, 30 + fh - (px[1] + 0.5) * s)
        return SimpleNamespace(type=t, value=value, mouse_x=x + 100, mouse_y=y + 50)

    st.active_landmark_index = 0
    assert Op.modal(fake, ctx, ev('LEFTMOUSE', px=(20.0, 30.0))) == {'RUNNING_MODAL'}
    head = _lm(v, "head_top")
    assert head.state == 'PLACED' and (head.x, head.y) == pytest.approx((20.0, 30.0), abs=1e-4)
    assert st.active_landmark_index == 1  # advanced to the next missing landmark (nose_tip)
    Op.modal(fake, ctx, ev('LEFTMOUSE', 'RELEASE', px=(20.0, 30.0)))
    Op.modal(fake, ctx, ev('LEFTMOUSE', px=(100.0, 50.0)))
    assert _lm(v, "nose_tip").state == 'PLACED' and st.active_landmark_index == 2
    Op.modal(fake, ctx, ev('LEFTMOUSE', 'RELEASE', px=(100.0, 50.0)))
    # press on head_top (within the pick radius) and drag it
    Op.modal(fake, ctx, ev('LEFTMOUSE', px=(21.0, 31.0)))
    assert fake._drag == 0 and st.active_landmark_index == 0
    Op.modal(fake, ctx, ev('MOUSEMOVE', px=(60.0, 70.0)))
    Op.modal(fake, ctx, ev('LEFTMOUSE', 'RELEASE', px=(60.0, 70.0)))
    assert (head.x, head.y) == pytest.approx((60.0, 70.0), abs=1e-4) and fake._drag is None
    assert _lm(v, "chin").state == 'MISSING'  # the drag placed nothing else
    # Delete over nose_tip removes it
    Op.modal(fake, ctx, ev('DEL', px=(100.0, 50.0)))
    assert _lm(v, "nose_tip").state == 'MISSING' and head.state == 'PLACED'
    # a click outside the photo passes through (navigation) and places nothing
    out = SimpleNamespace(type='LEFTMOUSE', value='PRESS', mouse_x=105, mouse_y=55)
    assert Op.modal(fake, ctx, out) == {'PASS_THROUGH'}
    sidebar = SimpleNamespace(type='LEFTMOUSE', value='PRESS', mouse_x=720, mouse_y=100)  # outside the region
    assert Op.modal(fake, ctx, sidebar) == {'PASS_THROUGH'}
    assert sum(lm.state == 'PLACED' for lm in v.landmarks) == 1
    assert Op.modal(fake, ctx, ev('MIDDLEMOUSE')) == {'PASS_THROUGH'}
    assert Op.modal(fake, ctx, ev('ESC')) == {'FINISHED'} and headers[-1] is None


def test_store_calibration_then_predict(scene, tmp_path):
    """The build step's write-back (store_calibration) feeds prediction and the status lines."""
    from mocap_addon.camera import Camera, look_at, make_K
    vio = U.submodule("mocap_addon.blender.views_io")
    cams = U.submodule("mocap_addon.blender.cameras")
    bpy.ops.mocap.add_view(filepath=_png(tmp_path / "cam2.png", 120, 160))
    solved = {}
    for v, c in zip(scene.mocap.views, ((0.0, -4.0, 1.0), (3.0, -3.0, 1.5))):
        R, t = look_at(c, (0.0, 0.0, 1.0))
        solved[v.name] = Camera(make_K(140.0, (v.width, v.height)), R, t, size=(v.width, v.height))
    with pytest.raises(Exception, match="no view named 'cam9'"):
        vio.store_calibration(scene, {"cam9": solved["cam1"]})
    assert not any(v.calibrated for v in scene.mocap.views)
    vio.store_calibration(scene, solved, points={"wrist_l": (0.3, 0.0, 0.9)}, view_errors={"cam1": 1.0, "cam2": 1.6},
                          landmark_errors={"cam1": {"chin": 0.7}}, focal_estimated=True)
    st = scene.mocap
    assert all(v.calibrated for v in st.views) and st.calibration_error_px == pytest.approx(1.3)
    assert _lm(st.views[0], "chin").error_px == pytest.approx(0.7)
    got = cams.camera_from_blender(st.views[1].camera)
    assert np.allclose(got.R, solved["cam2"].R, atol=1e-6) and got.size == (120, 160)
    assert st.views[1].camera["mocap_view"] == "cam2"
    bpy.ops.mocap.predict_landmarks()
    exp = solved["cam2"].project(np.array([[0.3, 0.0, 0.9]]))[0]
    w = _lm(st.views[1], "wrist_l")
    assert w.state == 'PREDICTED' and (w.x, w.y) == pytest.approx(tuple(exp), abs=1e-3)
