"""Headless GPU (issue 2 item 6): init_gpu, the Buffer stride trap, and an offscreen render of a known
textured, depth-tested scene checked against the engine's projection (orientation, depth order,
colours, disc centroids within 0.1 px)."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mocap_addon.blender.gpu_util import buffer_to_numpy, float_texture, init_gpu, view_projection  # noqa: E402
from mocap_addon.camera import Camera, look_at, make_K  # noqa: E402

W, H = 160, 120


@pytest.fixture(scope="module")
def gpu_ready():
    name = init_gpu()
    assert name  # e.g. "llvmpipe (LLVM 15.0.6, 256 bits)"
    assert init_gpu() == name  # idempotent
    import gpu
    return gpu


def test_init_leaves_no_scene_behind(gpu_ready):
    assert "mocap_gpu_init" not in bpy.data.scenes
    assert "mocap_gpu_init" not in bpy.data.objects


def test_buffer_stride_trap(gpu_ready):
    gpu = gpu_ready
    truth = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4)
    buf = gpu.types.Buffer("FLOAT", (2, 3, 4), truth.tolist())
    assert buf[0][1][2] == truth[0, 1, 2]
    naive = np.asarray(buf)
    assert naive.shape == truth.shape and not np.array_equal(naive, truth)  # the trap is real
    assert np.array_equal(buffer_to_numpy(buf), truth)
    b2 = gpu.types.Buffer("FLOAT", (2, 3), [[0, 1, 2], [3, 4, 5]])
    assert np.array_equal(buffer_to_numpy(b2), [[0, 1, 2], [3, 4, 5]])


def _camera():
    R, t = look_at([0.7, -4.0, 1.6], [0.1, 0.0, 1.1])
    return Camera(make_K(150.0, (W, H), principal_point=(83.3, 57.7)), R, t, (W, H), name="gpu_test")


def _disc(cam, centre_cam, radius, n=96):
    """Triangle list (n, 3, 3) world of a disc parallel to the image plane at camera-frame ``centre_cam``."""
    a = np.linspace(0, 2 * np.pi, n + 1)
    ring = np.c_[np.cos(a), np.sin(a), np.zeros_like(a)] * radius + centre_cam
    c = np.asarray(centre_cam, float)
    tris_cam = np.stack([np.repeat(c[None], n, 0), ring[:-1], ring[1:]], axis=1)
    world = (tris_cam.reshape(-1, 3) - cam.t) @ cam.R  # R^T (x - t)
    return world.reshape(-1, 3, 3)


def _draw(gpu, cam, matrix, scene):
    """Render ``scene`` = list of (tris (n,3,3) world, rgba, uv or None) into a W x H offscreen."""
    from mathutils import Matrix

    from mocap_addon.blender import gpu_shaders

    sh = gpu_shaders.get("flat")
    tex_rgb = np.array([[[1, 0, 0], [0, 1, 0]], [[0, 0, 1], [1, 1, 0]]], np.float32)  # engine rows: top first
    tex = float_texture(np.concatenate([tex_rgb[::-1], np.ones((2, 2, 1), np.float32)], axis=2))
    off = gpu.types.GPUOffScreen(W, H, format="RGBA32F")
    with off.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        gpu.state.depth_test_set("LESS")
        gpu.state.depth_mask_set(True)
        for tris, rgba, uv in scene:
            n = len(tris) * 3
            col = np.tile(np.asarray(rgba, np.float32), (n, 1))
            uvs = np.zeros((n, 2), np.float32) if uv is None else np.asarray(uv, np.float32).reshape(n, 2)
            from gpu_extras.batch import batch_for_shader

            batch = batch_for_shader(sh, "TRIS", {"pos": tris.reshape(-1, 3).astype(np.float32), "col": col,
                                                  "uv": uvs})
            sh.uniform_float("viewproj", Matrix(np.asarray(matrix).tolist()))
            sh.uniform_int("use_tex", int(uv is not None))
            sh.uniform_sampler("tex", tex)
            batch.draw(sh)
        gpu.state.depth_test_set("NONE")
        buf = fb.read_color(0, 0, W, H, 4, 0, "FLOAT")
    off.free()
    img = buffer_to_numpy(buf)  # (H, W, 4), row 0 = image bottom
    return img[::-1]           # engine orientation: row 0 = top


def _scene(cam):
    discs = {  # name: (camera-frame centre, radius, rgba)
        "a": ((-0.35, -0.20, 2.0), 0.17, (1.0, 0.0, 1.0, 1.0)),
        "b": ((0.40, 0.15, 2.6), 0.2, (0.0, 1.0, 1.0, 1.0)),
        "c": ((-0.2, 0.40, 1.7), 0.12, (1.0, 1.0, 1.0, 1.0)),
        # near/far overlapping pair: 'near' drawn FIRST, so only the depth test keeps it on top
        "near": ((0.25, -0.45, 1.8), 0.08, (1.0, 0.5, 0.0, 1.0)),
        "far": ((0.30, -0.50, 2.4), 0.12, (0.5, 0.0, 1.0, 1.0)),
    }
    # textured back plane covering the view at z = 5 (camera frame), uv (0,0) at the image top-left
    z = 5.0
    corners_px = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]])
    _, d = cam.rays(corners_px)
    dc = d @ cam.R.T
    pc = dc / dc[:, 2:3] * z
    pw = (pc - cam.t) @ cam.R
    quad = np.array([[pw[0], pw[1], pw[2]], [pw[0], pw[2], pw[3]]])
    uvq = np.array([[[0, 1], [1, 1], [1, 0]], [[0, 1], [1, 0], [0, 0]]], float)  # GL v: 1 = top row
    scene = [(quad, (0, 0, 0, 1), uvq)]
    for name in ("a", "b", "c", "near", "far"):
        centre, r, rgba = discs[name]
        scene.append((_disc(cam, centre, r), rgba, None))
    return scene, discs


@pytest.mark.parametrize("source", ["engine", "blender_camera"])
def test_offscreen_render_matches_engine_projection(gpu_ready, source):
    gpu = gpu_ready
    cam = _camera()
    if source == "engine":
        M = view_projection(cam, near=0.1, far=20.0)
    else:  # through a Blender camera object made by the camera bridge
        from mocap_addon.blender import cameras

        obj = cameras.camera_to_blender(cam, name="gpu_test_cam")
        dg = bpy.context.evaluated_depsgraph_get()
        P = np.array(obj.calc_matrix_camera(dg, x=W, y=H, scale_x=1.0, scale_y=1.0))
        M = P @ np.array(obj.matrix_world.inverted())
        bpy.data.objects.remove(obj)
    scene, discs = _scene(cam)
    img = _draw(gpu, cam, M, scene)
    rgb = img[..., :3]

    # orientation + texture colours: quadrant centres of the back plane (engine rows: top first)
    expect = {(0.25, 0.25): (1, 0, 0), (0.75, 0.25): (0, 1, 0), (0.25, 0.75): (0, 0, 1), (0.75, 0.75): (1, 1, 0)}
    for (fx, fy), c in expect.items():
        x, y = int(fx * W), int(fy * H)
        assert np.allclose(rgb[y, x], c, atol=1e-3), ((fx, fy), rgb[y, x])

    # disc centroids vs engine projection of the centres
    for name in ("a", "b", "c"):
        centre, r, rgba = discs[name]
        m = np.all(np.abs(rgb - rgba[:3]) < 1e-3, axis=2)
        ys, xs = np.nonzero(m)
        assert len(xs) > 20
        uv = cam.project(((np.array(centre) - cam.t) @ cam.R)[None])[0]
        err = np.hypot(xs.mean() - uv[0], ys.mean() - uv[1])
        assert err < 0.1, (name, source, err, (xs.mean(), ys.mean()), uv)

    # depth order: the overlap of 'near' and 'far' shows 'near' even though it was drawn first
    cn, rn, coln = discs["near"]
    uvn = cam.project(((np.array(cn) - cam.t) @ cam.R)[None])[0]
    uvf = cam.project(((np.array(discs["far"][0]) - cam.t) @ cam.R)[None])[0]
    mid = np.rint(0.5 * (uvn + uvf)).astype(int)
    assert np.allclose(rgb[mid[1], mid[0]], coln[:3], atol=1e-3)
    far_px = np.all(np.abs(rgb - discs["far"][2][:3]) < 1e-3, axis=2).sum()
    assert far_px > 20  # the far disc is there, only hidden where they overlap


def test_half_pixel_error_is_caught(gpu_ready):
    """A projection with the classic half-pixel error fails the 0.1 px centroid bar."""
    gpu = gpu_ready
    cam = _camera()
    bad = cam.copy()
    bad.K[0, 2] += 0.5
    bad.K[1, 2] += 0.5
    scene, discs = _scene(cam)
    img = _draw(gpu, cam, view_projection(bad, near=0.1, far=20.0), scene)
    centre, r, rgba = discs["a"]
    ys, xs = np.nonzero(np.all(np.abs(img[..., :3] - rgba[:3]) < 1e-3, axis=2))
    uv = cam.project(((np.array(centre) - cam.t) @ cam.R)[None])[0]
    assert np.hypot(xs.mean() - uv[0], ys.mean() - uv[1]) > 0.3


@pytest.mark.parametrize("given", [None, "2"])
def test_init_sets_llvmpipe_threads_unless_given(given):
    """Background init makes llvmpipe rasterise on the calling thread (``LP_NUM_THREADS=0``) before the
    GPU context exists, and leaves a value the environment gives alone (fresh processes: the variable
    is read once, when Mesa creates its screen)."""
    import os
    import subprocess
    import sys

    from mocap_addon.blender.gpu_util import LLVMPIPE_THREADS

    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    if given is not None:
        env["LP_NUM_THREADS"] = given
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    code = ("import os, bpy; from mocap_addon.blender.gpu_util import init_gpu; init_gpu(); "
            "print('LP=' + os.environ.get('LP_NUM_THREADS', 'unset'))")
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"LP={LLVMPIPE_THREADS if given is None else given}" in out.stdout
