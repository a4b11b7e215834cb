"""Camera bridge: Blender's own projection agrees with the engine's to <= 0.01 px."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Vector  # noqa: E402

from mocap_addon.blender import cameras  # noqa: E402
from mocap_addon.camera import Camera, look_at, make_K  # noqa: E402


def _blender_pixels(scene, obj, X):
    """World points (N,3) -> OpenCV pixels via world_to_camera_view (normalised, origin bottom-left
    image corner) -> (N, 2)."""
    w, h = scene.render.resolution_x, scene.render.resolution_y
    out = []
    for p in X:
        c = world_to_camera_view(scene, obj, Vector(p))
        out.append((c.x * w - 0.5, (1.0 - c.y) * h - 0.5))
    return np.array(out)


def _points(rng, cam, n=40):
    """Points spread over (and beyond) the image at depths 2..6 m."""
    w, h = cam.size
    uv = rng.uniform([-0.2 * w, -0.2 * h], [1.2 * w, 1.2 * h], size=(n, 2))
    o, d = cam.rays(uv)
    depth = rng.uniform(2.0, 6.0, n)
    return o + d * depth[:, None]


CASES = [
    ("landscape", (160, 120), 150.0, None),
    ("portrait", (90, 160), 140.0, None),
    ("landscape_shift", (200, 100), 180.0, (120.3, 37.8)),
    ("portrait_shift", (100, 180), 120.0, (41.2, 101.7)),
    ("square_shift", (128, 128), 99.0, (70.0, 50.0)),
]


@pytest.mark.parametrize("label,size,f,pp", CASES, ids=[c[0] for c in CASES])
def test_world_to_camera_view_matches_project(label, size, f, pp):
    rng = np.random.default_rng(3)
    R, t = look_at(center=[2.5, -3.5, 1.6], target=[0.1, 0.2, 1.0])
    cam = Camera(make_K(f, size, pp), R, t, size=size, name=label)
    scene = bpy.context.scene
    scene.render.resolution_percentage = 37  # must be reset by set_resolution
    obj = cameras.camera_to_blender(cam, label, scene=scene, set_resolution=True)
    assert (scene.render.resolution_x, scene.render.resolution_y) == size
    assert list(obj["mocap_size"]) == list(size) and obj["mocap_view"] == label
    X = _points(rng, cam)
    uv_engine = cam.project(X)
    uv_blender = _blender_pixels(scene, obj, X)
    err = np.abs(uv_blender - uv_engine).max()
    print(f"{label}: max |world_to_camera_view - Camera.project| = {err:.2e} px")
    assert err <= 0.01, f"{label}: max |blender - engine| = {err:.4f} px"
    # the camera looks along -Z: points in front have positive view depth in Blender
    assert all(world_to_camera_view(scene, obj, Vector(p)).z > 0 for p in X)


@pytest.mark.parametrize("fit", ["AUTO", "HORIZONTAL", "VERTICAL"])
@pytest.mark.parametrize("size", [(160, 100), (100, 160)])
def test_from_blender_any_sensor_fit(fit, size):
    """A user's camera with any sensor fit / shift reads back as the camera Blender renders."""
    scene = bpy.context.scene
    data = bpy.data.cameras.new("user")
    obj = bpy.data.objects.new("user", data)
    scene.collection.objects.link(obj)
    data.sensor_fit = fit
    data.sensor_width, data.sensor_height = 32.0, 21.0
    data.lens = 41.0
    data.shift_x, data.shift_y = 0.07, -0.04
    obj.location = (1.5, -4.0, 1.2)
    obj.rotation_euler = (1.35, 0.05, 0.3)
    obj.scale = (2.0, 2.0, 2.0)  # scale must not leak into R
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    bpy.context.view_layer.update()
    cam = cameras.camera_from_blender(obj, scene=scene)
    assert cam.size == size
    X = _points(np.random.default_rng(5), cam)
    err = np.abs(_blender_pixels(scene, obj, X) - cam.project(X)).max()
    assert err <= 0.01, f"{fit} {size}: {err:.4f} px"
    assert np.allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-6)


def test_round_trip_identical():
    R, t = look_at(center=[-3.0, -2.0, 2.2], target=[0.0, 0.0, 1.0])
    cam = Camera(make_K(1234.5, (1920, 1080), (970.25, 530.75)), R, t, size=(1920, 1080),
                 dist=[0.01, -0.002, 0, 0, 0], name="cam7")
    obj = cameras.camera_to_blender(cam, "cam7")
    back = cameras.camera_from_blender(obj)
    assert back.name == "cam7" and back.size == cam.size
    assert np.allclose(back.K, cam.K, atol=1e-3)  # float32 lens/shift storage
    assert np.allclose(back.R, cam.R, atol=1e-6) and np.allclose(back.t, cam.t, atol=1e-5)
    assert np.allclose(back.dist, cam.dist)
    # updating the same object in place (obj=) keeps it and its name
    cam2 = Camera(make_K(800.0, (1080, 1920)), R, t, size=(1080, 1920), name="cam7")  # no distortion
    obj2 = cameras.camera_to_blender(cam2, "cam7", obj=obj)
    assert obj2 == obj
    back2 = cameras.camera_from_blender(obj)
    assert back2.size == (1080, 1920) and np.allclose(back2.K, cam2.K, atol=1e-3)
    assert not np.any(back2.dist)


def test_use_view_resolution_switches_scene():
    scene = bpy.context.scene
    a = cameras.camera_to_blender(Camera(make_K(100, (64, 48)), size=(64, 48)), "va")
    b = cameras.camera_to_blender(Camera(make_K(100, (30, 50)), size=(30, 50)), "vb")
    assert cameras.use_view_resolution(scene, b, make_active=True) == (30, 50)
    assert scene.camera == b and (scene.render.resolution_x, scene.render.resolution_y) == (30, 50)
    cameras.use_view_resolution(scene, a)
    assert (scene.render.resolution_x, scene.render.resolution_y) == (64, 48)
    assert set(cameras.view_cameras(scene)) >= {"va", "vb"}


def test_not_a_camera_is_a_mocap_error():
    from mocap_addon.errors import MocapError
    ob = bpy.data.objects.new("empty_thing", None)
    with pytest.raises(MocapError, match="not a camera"):
        cameras.camera_from_blender(ob)
