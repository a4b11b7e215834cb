"""Criterion passes shared between processes (gpu_parallel, issue 7): a pass's tile shares add up to the
whole pass bit for bit, a renderer with a worker process gives the one-process values, and a worker
that cannot start leaves one process with a message."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mocap_addon.camera import Camera, look_at, make_K  # noqa: E402
from mocap_addon.rig import load_sample_rig  # noqa: E402
from mocap_addon.skeleton import axis_angle, identity_pose  # noqa: E402


@pytest.fixture(scope="module")
def rig():
    return load_sample_rig()


def _cams():
    size = (320, 240)
    cams = []
    for name, c in (("a", [0.9, -3.3, 1.3]), ("b", [-1.6, -2.9, 1.5])):
        R, t = look_at(c, [0.0, 0.0, 0.9])
        cams.append(Camera(make_K(320.0, size), R, t, size, name=name))
    return cams


def _scene(rig, renderer):
    """Noise textures learned at the rest pose, the frame: the puppet at another pose plus noise (so the
    edge term has outlines to score); the left upper-arm search begun. Returns (textures, frame,
    pose, hypotheses (70, B, 3, 3): shoulder and elbow rotations around the frame's pose)."""
    rng = np.random.default_rng(5)
    cams = renderer.cameras
    pose = identity_pose(rig)
    ua, fa = rig.role_bones("upper_arm_l"), rig.role_bones("forearm_l")
    true = pose.copy()
    true[ua[0]] = axis_angle([1, 0, 0], np.radians(20))
    true[fa[0]] = axis_angle([1, 0, 0], np.radians(30))
    ts = renderer.learn_textures({c.name: (rng.random((c.size[1], c.size[0], 3)) * 255).astype(np.uint8)
                                  for c in cams}, pose)
    frame = {}
    for v, c in enumerate(cams):
        img = renderer.render(true, v)[0].astype(np.int16) + rng.integers(-8, 9, (c.size[1], c.size[0], 3))
        frame[c.name] = np.clip(img, 0, 255).astype(np.uint8)
    renderer.set_frame(frame)
    renderer.begin_part(ua, pose)
    P = np.repeat(pose[None], 70, 0)
    for k in range(70):
        for b in (ua[0], fa[0]):
            a = rng.normal(0, 0.2, 3)
            P[k, b] = true[b] @ axis_angle(a, np.linalg.norm(a))
    return ts, frame, pose, P


def test_shares_of_a_pass_add_up_to_the_whole_pass_bit_for_bit(rig):
    """``view_sums(share=...)`` draws a contiguous share of each pass's tiles, laid out as the whole pass:
    shares that split (0, 1) add up to the whole pass's sums exactly (the values a worker process
    would return), with and without the edge term, for passes read back directly (a few hypotheses)
    and through the GPU reduction (64), and over two passes (70 > max_batch); a share's tiles outside
    it are 0."""
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    r = GPUPartRenderer(rig, _cams(), rigid=False)
    _, _, _, P = _scene(rig, r)
    for edges in (0.0, 0.5):
        r.set_edges(edges)
        for K in (1, 3, 64, 70):
            whole = r.view_sums(P[:K])
            assert whole.shape == (K, 2, 5 if edges else 3) and np.all(whole[..., 2] > 0)
            for f in (0.3, 0.5, 0.77):
                a, b = r.view_sums(P[:K], (0.0, f)), r.view_sums(P[:K], (f, 1.0))
                assert np.array_equal(a + b, whole), (edges, K, f)
            if K == 64:   # tiles v K + k: the first half of the tiles is view a's
                half = r.view_sums(P[:K], (0.0, 0.5))
                assert np.array_equal(half[:, 0], whole[:, 0]) and not half[:, 1].any()
    with pytest.raises(Exception, match="share"):
        r.view_sums(P[:2], (0.6, 0.2))


def test_parallel_renderer_gives_the_one_process_values(rig):
    """A :class:`ParallelPartRenderer` with a worker process: the forwarded calls keep the worker in step
    (frame, textures, part search, edge term), every evaluation equals a one-process renderer's bit for
    bit whether the pass is shared or drawn here, the shares move towards the processes' times, and
    after ``close`` this process draws every tile alone with the same values."""
    from mocap_addon.blender.gpu_parallel import ParallelPartRenderer
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    cams = _cams()
    one = GPUPartRenderer(rig, cams, rigid=False)
    pr = ParallelPartRenderer(rig, cams, workers=2, rigid=False)
    try:
        assert pr.n_processes == 2
        ts, frame, pose, P = _scene(rig, one)
        pr.set_textures(ts)
        pr.set_frame(frame)
        pr.begin_part(rig.role_bones("upper_arm_l"), pose)
        pr.min_parallel = 1
        for edges in (0.0, 0.5):
            one.set_edges(edges)
            pr.set_edges(edges)
            for K in (1, 2, 64):
                a, b = pr.evaluate(P[:K]), one.evaluate(P[:K])
                for field in ("E", "error", "visible"):
                    assert np.array_equal(getattr(a, field), getattr(b, field)), (edges, K, field)
        assert pr.passes == 6 and not np.allclose(pr.widths, 0.5) and np.isclose(pr.widths.sum(), 1.0)
        big = np.concatenate([P] * 5)   # 350 hypotheses: more than shared memory holds, sent on the pipe
        assert np.array_equal(pr.evaluate(big).E, one.evaluate(big).E) and pr.passes == 7
        pr.min_parallel = 8   # smaller passes drawn here alone
        assert np.array_equal(pr.evaluate(P[:3]).E, one.evaluate(P[:3]).E) and pr.passes == 7
        # a new part search reaches the worker too
        lb = rig.role_bones("forearm_l")
        one.begin_part(lb, P[0])
        pr.begin_part(lb, P[0])
        assert np.array_equal(pr.evaluate(P[:16]).E, one.evaluate(P[:16]).E) and pr.passes == 8
        pr.close()
        assert pr.n_processes == 1
        assert np.array_equal(pr.evaluate(P[:16]).E, one.evaluate(P[:16]).E)
    finally:
        pr.close()


def test_a_worker_that_dies_mid_search_leaves_this_process_drawing_alone(rig):
    """A worker killed during a part search: the next shared pass still returns the one-process values
    (drawn here), the renderer says why in ``failure``, and later calls go on in one process."""
    from mocap_addon.blender.gpu_parallel import ParallelPartRenderer
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    cams = _cams()
    one = GPUPartRenderer(rig, cams, rigid=False)
    pr = ParallelPartRenderer(rig, cams, workers=2, rigid=False)
    try:
        ts, frame, pose, P = _scene(rig, one)
        pr.set_textures(ts)
        pr.set_frame(frame)
        pr.begin_part(rig.role_bones("upper_arm_l"), pose)
        assert np.array_equal(pr.evaluate(P[:8]).E, one.evaluate(P[:8]).E) and pr.passes == 1
        proc = pr._workers[0].proc
        proc.kill()
        proc.join(timeout=10)
        assert np.array_equal(pr.evaluate(P[:8]).E, one.evaluate(P[:8]).E)
        assert pr.n_processes == 1 and "renderer worker 1 ended" in pr.failure
        pr.set_frame(frame)   # forwarded calls go on, here only
        pr.begin_part(rig.role_bones("upper_arm_l"), pose)
        assert np.array_equal(pr.evaluate(P[:8]).E, one.evaluate(P[:8]).E)
    finally:
        pr.close()


def test_a_worker_that_cannot_start_leaves_one_process_with_a_message(rig, monkeypatch):
    """When the worker process cannot start (here: its Python cannot import the add-on), make_parallel
    says why and returns a one-process renderer; one process asked for is a plain renderer."""
    from mocap_addon.blender import gpu_parallel
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    cams = _cams()
    assert type(gpu_parallel.make_parallel(rig, cams, workers=1)) is GPUPartRenderer
    monkeypatch.setattr(gpu_parallel, "_child_sys_path", lambda: [])
    said = []
    r = gpu_parallel.make_parallel(rig, cams, workers=2, log=said.append)
    assert type(r) is GPUPartRenderer
    assert len(said) == 1 and said[0].startswith("rendering in one process: renderer worker 1 ") and "exit code" in said[0]
