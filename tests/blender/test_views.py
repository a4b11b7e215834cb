"""Views operators through bpy: add/rename/reorder/remove, video, capture.json exchange, coordinates."""
import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mocap_ui_util as U  # noqa: E402

bpy = pytest.importorskip("bpy")


def _png(path, w=160, h=120, value=0):
    import cv2
    os.makedirs(os.path.dirname(str(path)), exist_ok=True)
    img = np.full((h, w, 3), value, np.uint8)
    assert cv2.imwrite(str(path), img)
    return str(path)


@pytest.fixture()
def scene():
    U.addon()
    return U.fresh_scene()


def _snapshot(scene):
    st = scene.mocap
    return (len(bpy.data.objects), len(bpy.data.cameras),
            [(v.name, v.camera.name if v.camera else None,
              [(lm.name, lm.state, round(lm.x, 3), round(lm.y, 3)) for lm in v.landmarks]) for v in st.views])


def test_add_view_camera_background_resolution(scene, tmp_path):
    p = _png(tmp_path / "front.png", 160, 120)
    assert bpy.ops.mocap.add_view(filepath=p, focal_mode='PX', focal_px=200.0) == {'FINISHED'}
    st = scene.mocap
    assert len(st.views) == 1
    v = st.views[0]
    assert v.name == "front" and (v.width, v.height) == (160, 120)
    cam = v.camera
    assert cam.type == 'CAMERA' and cam["mocap_view"] == "front" and list(cam["mocap_size"]) == [160, 120]
    assert cam.name in bpy.data.collections["Mocap"].objects
    bg = cam.data.background_images[0]
    assert cam.data.show_background_images and os.path.samefile(bpy.path.abspath(bg.image.filepath), p)
    assert (scene.render.resolution_x, scene.render.resolution_y) == (160, 120) and scene.camera == cam
    cams = U.submodule("mocap_addon.blender.cameras")
    c = cams.camera_from_blender(cam)
    assert c.K[0, 0] == pytest.approx(200.0, rel=1e-5) and c.K[0, 2] == pytest.approx(79.5, abs=1e-4)
    assert len(v.landmarks) == 32 and all(lm.state == 'MISSING' for lm in v.landmarks)
    # portrait photo, mm focal
    p2 = _png(tmp_path / "side.png", 90, 160)
    assert bpy.ops.mocap.add_view(filepath=p2, name="side", focal_mode='MM', focal_mm=35.0,
                                  sensor_width_mm=36.0) == {'FINISHED'}
    c2 = cams.camera_from_blender(st.views[1].camera)
    assert c2.size == (90, 160) and c2.K[0, 0] == pytest.approx(35.0 / 36.0 * 90, rel=1e-5)
    assert (scene.render.resolution_x, scene.render.resolution_y) == (90, 160)


def test_add_view_bad_input_leaves_scene_unchanged(scene, tmp_path):
    p = _png(tmp_path / "a.png")
    bpy.ops.mocap.add_view(filepath=p)
    before = _snapshot(scene)
    with pytest.raises(RuntimeError, match="image file not found"):
        bpy.ops.mocap.add_view(filepath=str(tmp_path / "missing.png"))
    with pytest.raises(RuntimeError, match="already exists"):
        bpy.ops.mocap.add_view(filepath=p)
    (tmp_path / "junk.png").write_bytes(b"nope")
    with pytest.raises(RuntimeError, match="cannot read image"):
        bpy.ops.mocap.add_view(filepath=str(tmp_path / "junk.png"), name="junk")
    with pytest.raises(RuntimeError, match="mask"):
        bpy.ops.mocap.add_view(filepath=p, name="b", mask=_png(tmp_path / "m.png", 50, 50))
    assert _snapshot(scene) == before


def test_rename_reorder_remove(scene, tmp_path):
    for n in ("c1", "c2", "c3"):
        bpy.ops.mocap.add_view(filepath=_png(tmp_path / f"{n}.png"))
    st = scene.mocap
    assert bpy.ops.mocap.rename_view(view="c2", new_name="side") == {'FINISHED'}
    v = st.views[1]
    assert v.name == "side" and v.camera["mocap_view"] == "side" and v.camera.name == "side"
    with pytest.raises(RuntimeError, match="already exists"):
        bpy.ops.mocap.rename_view(view="side", new_name="c1")
    bpy.ops.mocap.move_view(view="c3", direction='UP')
    assert [v.name for v in st.views] == ["c1", "c3", "side"]
    cam = st.views[0].camera.name
    assert bpy.ops.mocap.remove_view(view="c1") == {'FINISHED'}
    assert [v.name for v in st.views] == ["c3", "side"] and cam not in bpy.data.objects
    with pytest.raises(RuntimeError, match="no view named 'zz'"):
        bpy.ops.mocap.remove_view(view="zz")


def test_attach_video(scene, tmp_path):
    import cv2
    bpy.ops.mocap.add_view(filepath=_png(tmp_path / "cam1.png", 160, 120))
    vid = str(tmp_path / "cam1.avi")
    vw = cv2.VideoWriter(vid, cv2.VideoWriter_fourcc(*"MJPG"), 24.0, (80, 60))
    for i in range(3):
        vw.write(np.full((60, 80, 3), 40 * i, np.uint8))
    vw.release()
    assert bpy.ops.mocap.attach_video(view="cam1", filepath=vid, time_offset_s=0.5) == {'FINISHED'}
    v = scene.mocap.views[0]
    assert v.clip is not None and tuple(v.clip.size) == (80, 60) and v.time_offset_s == 0.5
    bpy.ops.mocap.attach_video(view="cam1", frames="//cam1/frame_%04d.png")
    assert v.clip is None and v.frames_path == "//cam1/frame_%04d.png"
    with pytest.raises(RuntimeError, match="not a frame pattern"):
        bpy.ops.mocap.attach_video(view="cam1", frames="frame.png")
    with pytest.raises(RuntimeError, match="video file not found"):
        bpy.ops.mocap.attach_video(view="cam1", filepath=str(tmp_path / "none.mp4"))


def _capture(tmp_path):
    _png(tmp_path / "img" / "cam1.png", 160, 120)
    _png(tmp_path / "img" / "cam1_mask.png", 160, 120, 255)
    _png(tmp_path / "img" / "cam2.png", 120, 160)
    doc = {"format": "markerless-mocap/capture@1",
           "views": [{"name": "cam1", "image": "img/cam1.png", "mask": "img/cam1_mask.png", "focal_px": 1450.123456789,
                      "principal_point": [79.5, 59.25],
                      "landmarks": {"head_top": [80.123456789, 10.0], "elbow_l": [100.0, 60.5]}},
                     {"name": "cam2", "image": "img/cam2.png", "focal_mm": 35.0, "sensor_width_mm": 36.0,
                      "dist": [0.0123456789, -0.001, 0.0, 0.0],
                      "landmarks": {"nose_tip": [60.5, 30.75]},
                      "camera": {"K": [[120.5, 0.0, 59.5], [0.0, 120.5, 79.5], [0.0, 0.0, 1.0]],
                                 "R": [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
                                 "t": [0.1, 1.0, 4.123456789]}}],
           "model_landmarks": {"head_top": 5123},
           "subject_height_m": 1.7777777}
    p = tmp_path / "capture.json"
    p.write_text(json.dumps(doc))
    return str(p), doc


def test_capture_import_export_round_trip(scene, tmp_path):
    p, doc = _capture(tmp_path)
    assert bpy.ops.mocap.import_capture(filepath=p) == {'FINISHED'}
    st = scene.mocap
    assert [v.name for v in st.views] == ["cam1", "cam2"]
    v1, v2 = st.views
    assert v1.focal_mode == 'PX' and v1.mask_path and (v1.width, v1.height) == (160, 120)
    lm = [x for x in v1.landmarks if x.name == "head_top"][0]
    assert lm.state == 'PLACED' and lm.x == pytest.approx(80.1234567, abs=1e-4)
    assert v2.camera_given and st.subject_height_m == pytest.approx(1.7777777)
    cams = U.submodule("mocap_addon.blender.cameras")
    c2 = cams.camera_from_blender(v2.camera)
    assert c2.t[2] == pytest.approx(4.123456789, abs=1e-5) and c2.K[0, 0] == pytest.approx(120.5, abs=1e-3)
    out = str(tmp_path / "out.json")
    assert bpy.ops.mocap.export_capture(filepath=out) == {'FINISHED'}
    assert json.load(open(out)) == doc  # identical data, full double precision kept
    # a second import of the exported file into a fresh scene exports the same again
    U.fresh_scene()
    bpy.ops.mocap.import_capture(filepath=out)
    out2 = str(tmp_path / "out2.json")
    bpy.ops.mocap.export_capture(filepath=out2)
    assert json.load(open(out2)) == doc


def test_capture_edit_then_export(scene, tmp_path):
    p, doc = _capture(tmp_path)
    bpy.ops.mocap.import_capture(filepath=p)
    bpy.ops.mocap.place_landmark(view="cam1", landmark="head_top", pixel=(81.3, 11.7))
    bpy.ops.mocap.clear_landmark(view="cam1", landmark="elbow_l")
    out = str(tmp_path / "out.json")
    bpy.ops.mocap.export_capture(filepath=out)
    got = json.load(open(out))
    assert got["views"][0]["landmarks"] == {"head_top": [81.3, 11.7]}  # clean shortest floats


def test_capture_import_bad_leaves_scene_unchanged(scene, tmp_path):
    p, doc = _capture(tmp_path)
    bpy.ops.mocap.import_capture(filepath=p)
    before = _snapshot(scene)
    for mutate, msg in [
        (lambda d: d["views"][0]["landmarks"].update(elbow_x=[1.0, 1.0]), r"views\[0\].landmarks.elbow_x: unknown"),
        (lambda d: d["views"][1].update(image="img/missing.png"), r"views\[1\].image: image file not found"),
        (lambda d: d["views"][0]["landmarks"].update(chin=[500.0, 1.0]), "outside the 160x120 image"),
    ]:
        d = json.loads(json.dumps(doc))
        mutate(d)
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(d))
        with pytest.raises(RuntimeError, match=msg):
            bpy.ops.mocap.import_capture(filepath=str(bad))
        assert _snapshot(scene) == before


def test_region_pixel_conversion_matches_blender_projection(scene, tmp_path):
    """World point -> Blender's own camera-view projection in a region -> photo pixel == engine projection."""
    from mathutils import Matrix, Vector
    from bpy_extras.view3d_utils import location_3d_to_region_2d
    from types import SimpleNamespace

    cams = U.submodule("mocap_addon.blender.cameras")
    vio = U.submodule("mocap_addon.blender.views_io")
    from mocap_addon.camera import Camera, look_at, make_K
    from mocap_addon.viewcoords import region_to_pixel, pixel_to_region

    rng = np.random.default_rng(3)
    for size, pp in (((160, 120), (70.25, 66.0)), ((90, 160), None)):
        R, t = look_at((0.5, -4.0, 1.3), (0.0, 0.0, 1.0))
        cam = Camera(make_K(130.0, size, pp), R, t, size=size)
        obj = cams.camera_to_blender(cam, name=f"v{size[0]}", set_resolution=True, scene=scene)
        bpy.context.view_layer.update()
        # a region larger than the camera frame, with the frame centred and zoomed out
        rw, rh = 400, 300
        dg = bpy.context.evaluated_depsgraph_get()
        P = obj.calc_matrix_camera(dg, x=size[0], y=size[1])
        # fit the frame inside the region (like camera view at some zoom), offset by a few px
        s = 0.8 * min(rw / size[0], rh / size[1])
        fw, fh = s * size[0], s * size[1]
        ox, oy = 13.0, -7.0
        win = Matrix(((fw / rw, 0, 0, 2 * ox / rw), (0, fh / rh, 0, 2 * oy / rh), (0, 0, 1, 0), (0, 0, 0, 1))) @ P
        rv3d = SimpleNamespace(perspective_matrix=win @ obj.matrix_world.inverted())
        region = SimpleNamespace(width=rw, height=rh)
        frame = vio.camera_frame_in_region(scene, obj, region, rv3d)
        assert frame[2] - frame[0] == pytest.approx(fw, abs=1e-3) and frame[3] - frame[1] == pytest.approx(fh, abs=1e-3)
        X = np.array([0.0, 0.0, 1.0]) + rng.normal(scale=0.4, size=(20, 3))
        reg = np.array([tuple(location_3d_to_region_2d(region, rv3d, Vector(x))) for x in X])
        uv = region_to_pixel(reg, frame, size)
        assert np.abs(uv - cam.project(X)).max() < 0.01
        assert np.abs(pixel_to_region(uv, frame, size) - reg).max() < 1e-9


def test_ui_rename_keeps_names_unique(scene, tmp_path):
    for n in ("c1", "c2"):
        bpy.ops.mocap.add_view(filepath=_png(tmp_path / f"{n}.png"))
    v = scene.mocap.views[1]
    v.name = "c1"  # what typing in the list does
    assert v.name == "c1.001" and v.camera["mocap_view"] == "c1.001"
    assert scene.mocap.views[0].name == "c1"
