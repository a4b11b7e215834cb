"""GPU puppet renderer and criterion (issue 7): projection of rendered landmarks, depth order with one
arm in front of the other, batched == single == thesis-faithful, and E(u) minimal at the true pose
on images rendered by Cycles (not by this renderer)."""
import os
import tempfile

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mocap_addon.camera import Camera, look_at, make_K  # noqa: E402
from mocap_addon.rig import PARTS, load_sample_rig  # noqa: E402
from mocap_addon.skeleton import axis_angle, identity_pose, skin, world_to_local_rotation  # noqa: E402
from mocap_addon.texture import rasterize, vertex_visibility  # noqa: E402


@pytest.fixture(scope="module")
def rig():
    return load_sample_rig()


def _cam(center, target, size, f, name):
    R, t = look_at(center, target)
    return Camera(make_K(f, size), R, t, size, name=name)


def _front_pair(size):
    """Two cameras 1.8 m apart in front of the body, both aimed at the left shoulder region."""
    return [_cam([0.8, -3.0, 1.3], [0.25, 0.0, 1.15], size, 300.0, "a"),
            _cam([-1.0, -2.8, 1.6], [0.25, 0.0, 1.15], size, 300.0, "b")]


def _noise_images(rng, cams):
    """view name -> uniform RGB noise image of the camera's size (uint8)."""
    return {c.name: (rng.random((c.size[1], c.size[0], 3)) * 255).astype(np.uint8) for c in cams}


def _set_a_scene(rig, seed, size=(200, 150)):
    """A GPU renderer on :func:`_front_pair` with a noise texture set A learned at the rest pose, and the
    real frame: set A's puppet over a plain grey background.

    Returns (renderer, cameras, rng, pose, set A, frame images, label images)."""
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    cams = _front_pair(size)
    rng = np.random.default_rng(seed)
    pose = identity_pose(rig)
    r = GPUPartRenderer(rig, cams, rigid=True)
    ts_a = r.learn_textures(_noise_images(rng, cams), pose)
    frame, labels = {}, []
    for v, c in enumerate(cams):
        img, lab, _ = r.render(pose, v)
        frame[c.name] = np.where(lab[..., None] > 0, img, np.uint8(100))
        labels.append(lab)
    return r, cams, rng, pose, ts_a, frame, labels


def _arm_forward(rig, pose, side):
    """Pose with the upper arm ``side`` ('L'/'R') pointing forward (-Y), forearm straight."""
    pose = pose.copy()
    b = rig.bone_index(f"upperarm01.{side}")
    d = rig.bone_tails[b] - rig.bone_heads[b]
    d /= np.linalg.norm(d)
    target = np.array([0.0, -1.0, -0.05])
    target /= np.linalg.norm(target)
    ax = np.cross(d, target)
    Rw = axis_angle(ax, np.arccos(np.clip(d @ target, -1, 1)))
    pose[b] = world_to_local_rotation(rig, pose, b, Rw)
    return pose


def test_rendered_landmarks_land_on_engine_projection(rig):
    """Texture = bright dots at the landmarks' projections; the rendered dots' centroids must be
    within 0.5 px of Camera.project (texture coordinates and GL projection share the convention).
    The textures are learned without the depth test (``tol`` huge) so every front-facing triangle
    takes its own camera's texture: re-rendering the same pose is then an identity warp."""
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    size = (320, 240)
    cams = [_cam([0.6, -3.0, 1.3], [0.0, 0.0, 1.2], size, 560.0, "front"),
            _cam([-2.2, -1.8, 1.5], [0.0, 0.0, 1.2], size, 520.0, "left")]
    pose = identity_pose(rig)
    r = GPUPartRenderer(rig, cams, rigid=True, lod_cell=0.0)
    V = skin(rig, pose, rigid=True)
    names = list(rig.landmarks)
    X = rig.landmark_positions(names, V)
    imgs, checked, errs = {}, 0, []
    yy, xx = np.mgrid[0:size[1], 0:size[0]]
    for cam in cams:
        uv, vis = vertex_visibility(cam, V, r.faces[r.face_lod == 0])
        img = np.full((size[1], size[0], 3), 40.0)
        luv = cam.project(X)
        lvis = vis[[rig.landmarks[n] for n in names]]
        for (u, v), ok in zip(luv, lvis):
            if ok:
                img += 200.0 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 1.2 ** 2))[..., None]
        imgs[cam.name] = np.clip(img, 0, 255).astype(np.uint8)
    r.learn_textures(imgs, pose, tol=1e9)
    for v, cam in enumerate(cams):
        img, lab, _ = r.render(pose, v)
        luv = cam.project(X)
        _, vis = vertex_visibility(cam, V, r.faces[r.face_lod == 0])
        for n, (u, vv) in zip(names, luv):
            if not vis[rig.landmarks[n]]:
                continue
            x0, y0 = int(round(u)) - 4, int(round(vv)) - 4
            if x0 < 0 or y0 < 0 or x0 + 9 > size[0] or y0 + 9 > size[1]:
                continue
            if np.any(lab[y0:y0 + 9, x0:x0 + 9] == 0):  # dot straddles the silhouette: skip
                continue
            w = img[y0:y0 + 9, x0:x0 + 9].mean(axis=2) - 40.0
            w = np.clip(w, 0, None)
            if w.sum() < 300:  # the dot's texels were not visible enough (grazing surface)
                continue
            cu = (w * xx[y0:y0 + 9, x0:x0 + 9]).sum() / w.sum()
            cv = (w * yy[y0:y0 + 9, x0:x0 + 9]).sum() / w.sum()
            others = np.delete(luv, names.index(n), axis=0)
            if np.any(np.hypot(*(others - (u, vv)).T) < 9):  # another dot inside the window
                continue
            errs.append(np.hypot(cu - u, cv - vv))
            checked += 1
    errs = np.array(errs)
    print("landmark errors px", errs.round(3))
    assert checked >= 6, (checked, errs)
    assert np.median(errs) < 0.1 and errs.max() < 0.5, errs.round(3)


def test_depth_order_arm_in_front_of_arm(rig):
    """Side view from the subject's left with both arms forward: the left arm hides the right one,
    GPU labels agree with the numpy z-buffer, and the occlusion ratios say so."""
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    size = (200, 150)
    cam = _cam([3.0, -0.4, 1.35], [0.0, -0.4, 1.3], size, 260.0, "side")
    pose = _arm_forward(rig, _arm_forward(rig, identity_pose(rig), "L"), "R")
    r = GPUPartRenderer(rig, [cam], rigid=True, lod_cell=0.0)
    _, lab, depth = r.render(pose, 0)
    fl, fr = PARTS.index("forearm_l") + 1, PARTS.index("forearm_r") + 1
    _, lab_r, _ = r.render(pose, 0, faces_sel=r.part_faces(fr - 1), key="fr")
    _, lab_l, _ = r.render(pose, 0, faces_sel=r.part_faces(fl - 1), key="fl")
    both = (lab_r == fr) & (lab_l == fl)
    assert both.sum() > 50, both.sum()
    assert np.mean(lab[both] == fl) > 0.99
    # reference z-buffer (numpy) of the same triangles and skinning
    V = skin(rig, pose, rigid=True)
    uv, z = cam.project(V, with_depth=True)
    d_ref, f_ref, _ = rasterize(uv, z, r.faces, size, face_subset=r.face_lod == 0)
    lab_ref = np.where(f_ref >= 0, r.face_label[np.maximum(f_ref, 0)] + 1, 0)
    body = (lab > 0) | (lab_ref > 0)
    assert np.mean(lab[body] == lab_ref[body]) > 0.98
    fin = np.isfinite(d_ref) & np.isfinite(depth)
    assert np.median(np.abs(depth[fin] - d_ref[fin])) < 1e-3
    V_l, V_r = r.occlusion_ratios(pose, [fl - 1, fr - 1])
    assert V_l > 0.95 and V_r < 0.5, (V_l, V_r)


def test_gpu_depth_maps_give_the_same_texture_visibility(rig):
    """Texture learning's visibility test on the renderer's z-buffers (what the tracker uses) agrees
    with the numpy z-buffer: same depths, and the same triangles usable as texture sources."""
    from mocap_addon.blender.gpu_render import GPUPartRenderer
    from mocap_addon.texture import learn_textures

    size = (200, 150)
    cams = [_cam([0.8, -3.0, 1.35], [0.0, 0.0, 1.1], size, 240.0, "front"),
            _cam([3.0, -0.4, 1.35], [0.0, -0.4, 1.3], size, 260.0, "side")]
    pose = _arm_forward(rig, identity_pose(rig), "L")
    r = GPUPartRenderer(rig, cams, rigid=True)
    V = skin(rig, pose, rigid=True)
    gpu_z = r.depth_maps(pose)
    imgs = [np.full((size[1], size[0], 3), 128, np.uint8)] * 2
    t_cpu = learn_textures(cams, imgs, V, r.faces)
    t_gpu = learn_textures(cams, imgs, V, r.faces, depth=gpu_z)
    for c, cam in enumerate(cams):
        uv, z = cam.project(V, with_depth=True)
        d_ref = rasterize(uv, z, r.faces, size, face_subset=r.face_lod == 0)[0]
        fin = np.isfinite(d_ref) & np.isfinite(gpu_z[c])
        assert np.mean(np.isfinite(d_ref) == np.isfinite(gpu_z[c])) > 0.99
        assert np.median(np.abs(gpu_z[c][fin] - d_ref[fin])) < 1e-3
        assert t_cpu.face_visible[c].sum() > 1000
        assert np.mean(t_cpu.face_visible[c] == t_gpu.face_visible[c]) > 0.99


def _two_view_scene(rig, **renderer_kw):
    """A renderer over two 240x180 views of the rest pose with random textures, whose frame is its own
    render (so the rest pose scores 0), and the random generator after the textures."""
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    size = (240, 180)
    cams = [_cam([0.8, -3.0, 1.3], [0.2, 0.0, 1.1], size, 280.0, "a"),
            _cam([-1.2, -2.8, 1.6], [0.2, 0.0, 1.1], size, 280.0, "b")]
    rng = np.random.default_rng(3)
    pose = identity_pose(rig)
    r = GPUPartRenderer(rig, cams, rigid=True, **renderer_kw)
    tex = {c.name: (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8) for c in cams}
    r.learn_textures(tex, pose)
    r.set_frame({c.name: r.render(pose, v)[0] for v, c in enumerate(cams)})
    return r, rng


@pytest.mark.parametrize("occluder_cell, occluder_px", [(0.0, None), (0.03, None), (0.0, 0.5)])
def test_batched_single_and_faithful_agree(rig, occluder_cell, occluder_px):
    """The fast path (static body once, part tiles, GPU reduction) computes the thesis's criterion:
    the same pixel counts as the full-frame CPU path (up to edge pixels whose centre lies within the
    rasteriser's 1/256 px snapping of an edge, which can flip with the tile position) when the
    occluders are at image detail, within a few percent when the moving occluders (forearm, hand)
    use the coarse LOD or are simplified to half a pixel (fewer triangles than at image detail);
    batched equals single the same way."""
    r, rng = _two_view_scene(rig, occluder_cell=occluder_cell, occluder_px=occluder_px)
    pose = identity_pose(rig)
    ub = rig.role_bones("upper_arm_l")
    r.begin_part(ub, pose)
    if occluder_px:
        full, _ = _two_view_scene(rig)
        full.begin_part(ub, pose)
        assert r._part["n_moving_faces"] < 0.8 * full._part["n_moving_faces"]
        assert 0 < r.occluder_tol <= 0.5 / 280.0 * 3.5   # half a pixel at ~3.5 m
    P = np.repeat(pose[None], 12, 0)
    for k in range(1, 12):
        a = rng.normal(0, 0.25, 3)
        P[k, ub[0]] = axis_angle(a, np.linalg.norm(a))
    batch = r.evaluate(P)
    single = [r.evaluate(P[k]) for k in range(12)]
    assert np.abs(batch.visible - np.concatenate([s.visible for s in single])).max() <= 2
    assert np.allclose(batch.E, [s.E[0] for s in single], rtol=0.01, atol=0.5)
    faithful = r.evaluate_faithful(P, [PARTS.index("upper_arm_l")])
    if occluder_cell == 0.0 and not occluder_px:
        assert np.abs(batch.visible - faithful.visible).max() <= 2
        assert np.nanmax(np.abs(batch.error - faithful.error)) < 0.6  # float vs 8-bit rounding
    else:
        assert np.max(np.abs(batch.visible - faithful.visible) / np.maximum(faithful.visible, 1)) < 0.05
        assert np.nanmax(np.abs(batch.error - faithful.error)) < 3.0
    assert batch.E[0] == batch.E.min() and batch.error[0] < 1.0


def test_moving_occluders_hide_the_searched_part(rig):
    """The forearm and hand move with the searched upper arm but are not scored: they are drawn first
    into depth only (their own cheap shader), so where the folded forearm covers the upper arm its
    pixels are not visible. The fast path's counts equal the full-frame path's, and the fold hides
    the pixels it should (a lost occluder draw, or one at the wrong depth, would not)."""
    r, _ = _two_view_scene(rig)
    pose = identity_pose(rig)
    ub, fb = rig.role_bones("upper_arm_l"), rig.role_bones("forearm_l")
    r.begin_part(ub, pose)
    P = np.repeat(pose[None], 3, 0)
    P[:, ub[0]] = axis_angle([1, 0, 0], 0.6)
    P[1, fb[0]] = axis_angle([1, 0, 0], 1.5)    # folded across the upper arm
    P[2, fb[0]] = axis_angle([1, 0, 0], -1.5)   # folded away from the cameras
    fast = r.evaluate(P)
    faithful = r.evaluate_faithful(P, [PARTS.index("upper_arm_l")])
    assert np.abs(fast.visible - faithful.visible).max() <= 2, (fast.visible, faithful.visible)
    assert np.nanmax(np.abs(fast.error - faithful.error)) < 0.6
    straight, folded, away = fast.visible.sum(axis=1)
    assert folded < 0.75 * straight and away > 0.9 * straight, fast.visible


def test_part_batches_keep_every_triangle_in_cache_friendly_order():
    """The part-search batches' reordering (:func:`gpu_render._local_order`) keeps every triangle with
    its winding, sorted by lowest vertex, and numbers the vertices in order of first use (so the
    indices a draw walks through grow steadily instead of jumping across the mesh)."""
    from mocap_addon.blender.gpu_render import _local_order

    rng = np.random.default_rng(0)
    tri = np.array([rng.choice(500, 3, replace=False) for _ in range(300)])
    vid, idx = _local_order(tri)
    back = vid[idx]   # original vertex ids, new order
    key = lambda t: sorted(tuple(np.roll(r, -int(np.argmin(r)))) for r in t)  # noqa: E731  (winding kept)
    assert key(back) == key(tri)
    assert np.all(np.diff(back.min(axis=1)) >= 0)
    first = np.unique(idx.ravel(), return_index=True)[1]
    assert np.all(np.diff(first) > 0) and idx.max() == len(vid) - 1 == len(np.unique(tri)) - 1


def test_gpu_matches_numpy_reference(rig):
    """Same triangles, textures and hypotheses: the GPU criterion equals the CPU reference renderer's
    (up to rasterisation tie rules on shared edges)."""
    from mocap_addon.blender.gpu_render import GPUPartRenderer
    from mocap_addon.reference_render import NumpyPartRenderer

    size = (160, 120)
    cams = _front_pair(size)
    rng = np.random.default_rng(5)
    pose = identity_pose(rig)
    g = GPUPartRenderer(rig, cams, rigid=True, occluder_cell=0.0, cull_back=False, mipmaps=False)
    n = NumpyPartRenderer(rig, cams, rigid=True, faces=g.faces)
    tex = {c.name: (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8) for c in cams}
    ts = g.learn_textures(tex, pose)
    n.set_textures(ts)
    true = pose.copy()
    ua = rig.role_bones("upper_arm_l")
    true[ua[0]] = axis_angle([1, 0, 0], 0.25)
    frame = {c.name: n.render(true, v)[0] for v, c in enumerate(cams)}
    img_g = g.render(true, 0)[0].astype(int)
    body = n.render(true, 0)[1] > 0
    assert np.median(np.abs(img_g - frame["a"])[body]) <= 1  # same image, pixel for pixel
    for r in (g, n):
        r.set_frame(frame)
        r.begin_part(ua, pose)
    P = np.repeat(pose[None], 6, 0)
    for k in range(6):
        a = rng.normal(0, 0.2, 3) + [0.25, 0, 0]
        P[k, ua[0]] = axis_angle(a, np.linalg.norm(a))
    eg, en = g.evaluate(P), n.evaluate(P)
    rel = np.abs(eg.visible - en.visible) / np.maximum(en.visible, 1)
    assert rel.max() < 0.03, (eg.visible, en.visible)
    assert np.nanmax(np.abs(eg.error - en.error)) < 2.0, (eg.error, en.error)
    assert np.argmin(eg.E) == np.argmin(en.E)


# ------------------------------------------------------------------ Cycles ground truth
def _cycles_frames(rig, cams, poses, tmp):
    """Render each pose from each camera with Cycles (S's procedural subject material)."""
    from mocap_addon.blender import synth_scene as ss

    scene = bpy.data.scenes.new("g_cycles")
    col = scene.collection
    region, limb = ss.limb_attributes(rig)
    mat = ss.body_material(seed=1)
    ss.build_lights(col, seed=2, subject_height=rig.height())
    ss.setup_world(scene)
    ss.setup_cycles(scene, samples=16, denoise=False, threads=2)
    scene.render.resolution_percentage = 100
    out = []
    me = bpy.data.meshes.new("g_subject")
    obj = bpy.data.objects.new("g_subject", me)
    col.objects.link(obj)
    cam_objs = []
    from mocap_addon.blender import cameras as bcams

    for c in cams:
        cam_objs.append(bcams.camera_to_blender(c, name=f"g_{c.name}", collection=col))
    import cv2

    for i, pose in enumerate(poses):
        V = skin(rig, pose, rigid=False)
        me.clear_geometry()
        me.from_pydata(V.tolist(), [], rig.faces.tolist())
        me.materials.clear()
        me.materials.append(mat)
        ss.set_point_attribute(me, "synth_region", region)
        ss.set_point_attribute(me, "synth_limb", limb)
        me.update()
        frame = {}
        for c, co in zip(cams, cam_objs):
            scene.camera = co
            scene.render.resolution_x, scene.render.resolution_y = c.size
            path = os.path.join(tmp, f"f{i}_{c.name}.png")
            scene.render.filepath = path
            bpy.ops.render.render(write_still=True, scene=scene.name)
            frame[c.name] = cv2.imread(path, cv2.IMREAD_COLOR)[..., ::-1].copy()
        out.append(frame)
    return out


def test_criterion_minimal_at_true_pose_on_cycles_images(rig, artifacts):
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    size = (200, 150)
    cams = [_cam([1.4, -2.0, 1.5], [0.35, 0.0, 1.15], size, 400.0, "c1"),
            _cam([-0.4, -2.3, 1.8], [0.35, 0.0, 1.15], size, 400.0, "c2")]
    ua, fa = rig.role_bones("upper_arm_l"), rig.role_bones("forearm_l")
    pose0 = identity_pose(rig)
    true = {"ua": np.radians(25.0), "fa": np.radians(35.0)}

    def posed(a_ua, a_fa):
        p = pose0.copy()
        p[ua[0]] = axis_angle([1, 0, 0], a_ua)  # hinge-plane swing of the upper arm
        p[fa[0]] = axis_angle([1, 0, 0], a_fa)  # elbow flexion about the hinge axis
        return p

    pose1 = posed(true["ua"], true["fa"])
    with tempfile.TemporaryDirectory() as tmp:
        f0, f1 = _cycles_frames(rig, cams, [pose0, pose1], tmp)
    import cv2

    for name, img in f1.items():
        cv2.imwrite(os.path.join(artifacts, f"renderer_cycles_{name}.png"), img[..., ::-1])
    r = GPUPartRenderer(rig, cams, rigid=False)
    r.learn_textures(f0, pose0, frame=0)  # the pre-positioned model in the first frame
    r.set_frame(f1)
    offs = np.radians(np.arange(-20, 21, 5.0))
    # upper arm sweep (forearm at its true relative angle)
    r.begin_part(ua, posed(0.0, true["fa"]))
    res = r.evaluate(np.stack([posed(true["ua"] + o, true["fa"]) for o in offs]))
    assert np.argmin(res.E) == len(offs) // 2, res.E.round(2)
    assert not res.low_confidence[len(offs) // 2]
    # elbow sweep with the upper arm at truth
    r.begin_part(fa, posed(true["ua"], 0.0))
    res = r.evaluate(np.stack([posed(true["ua"], true["fa"] + o) for o in offs]))
    assert np.argmin(res.E) == len(offs) // 2, res.E.round(2)
    assert res.E[len(offs) // 2] < 0.8 * np.median(res.E)


def test_background_term_charges_part_pixels_that_look_like_known_background(rig):
    """The background term (opt-in) adds ``weight`` per searched-part pixel whose real colour matches a
    known plate pixel: E(weight) - E(0) = weight * (such pixels) / (visible part pixels), counted here on
    the CPU from full-frame label images; near the true silhouette (plate unknown) nothing is added."""
    from mocap_addon.background import BackgroundPlates
    from mocap_addon.blender.gpu_render import BACKGROUND_MATCH, GPUPartRenderer

    size = (200, 150)
    cams = _front_pair(size)
    rng = np.random.default_rng(6)
    ua = rig.role_bones("upper_arm_l")
    part = PARTS.index("upper_arm_l")
    pose = identity_pose(rig)
    r = GPUPartRenderer(rig, cams, rigid=True)
    r.learn_textures({c.name: (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8) for c in cams}, pose)
    grey = np.array([90, 110, 130], np.uint8)
    frame = {}
    for v, c in enumerate(cams):   # the puppet at the true pose over a plain background
        img, lab, _ = r.render(pose, v)
        frame[c.name] = np.where(lab[..., None] > 0, img, grey)
    plates = BackgroundPlates(cams, margin_px=3)
    plates.update(frame, r.depth_maps(pose))
    r.set_frame(frame)
    P = np.repeat(pose[None], 6, 0)
    for k in range(1, 6):  # the arm swung off its silhouette by growing amounts
        P[k, ua[0]] = axis_angle([0, 0, 1], 0.12 * k)
    weight = 30.0
    E = {}
    for w in (0.0, weight):
        r.set_background(plates.plates if w else None, w)
        r.begin_part(ua, pose)
        E[w] = r.evaluate(P)
        r.end_part()
    expect = np.zeros(len(P))
    for k in range(len(P)):
        n_bg = 0
        for v, c in enumerate(cams):
            _, lab, _ = r.render(P[k], v)
            known = plates.plates[c.name][..., 3] > 0.5
            diff = np.abs(frame[c.name].astype(float) - grey).mean(axis=2)
            n_bg += np.count_nonzero((lab == part + 1) & known & (diff <= BACKGROUND_MATCH[0]))
        expect[k] = weight * n_bg / E[0.0].visible[k].sum()
    got = E[weight].E - E[0.0].E
    assert got[0] == pytest.approx(0.0, abs=0.05)           # at the true pose no part pixel is background
    assert expect[-1] > 5.0                                  # the swung arm does cover known background
    assert np.allclose(got, expect, atol=0.03 * weight), (got.round(2), expect.round(2))
    with pytest.raises(Exception, match="background plate for view 'a'"):
        r.set_background({"a": np.zeros((2, 2, 4), np.float32)}, weight)


def test_anchor_texture_mixes_the_two_texture_errors(rig):
    """The anchor term (opt-in) compares each part pixel with a second, fixed texture set too:
    the error becomes (1 - w) |synt - real| + w |synt_anchor - real|, so at w = 1 the criterion is
    the anchor set's own criterion and at w = 0.5 the mean of the two, hypothesis by hypothesis."""
    r, cams, rng, pose, ts_a, frame, _ = _set_a_scene(rig, seed=7)
    ua = rig.role_bones("upper_arm_l")
    ts_b = r.learn_textures(_noise_images(rng, cams), pose)   # the "recent" set: unrelated colours
    r.set_frame(frame)
    P = np.repeat(pose[None], 4, 0)
    for k in range(1, 4):
        P[k, ua[0]] = axis_angle([0, 0, 1], 0.1 * k)

    def crit(textures, anchor=None, w=0.0):
        r.set_textures(textures)
        r.set_anchor(anchor, w)
        r.begin_part(ua, pose)
        res = r.evaluate(P)
        r.end_part()
        return res

    ea, eb = crit(ts_a).error, crit(ts_b).error
    assert ea[0] < 2.0 and eb[0] > 30.0                      # A is the frame's texture, B is not
    assert np.allclose(crit(ts_b, ts_a, 1.0).error, ea, atol=0.05)
    assert np.allclose(crit(ts_b, ts_a, 0.5).error, 0.5 * (ea + eb), atol=0.05)
    assert np.allclose(crit(ts_b, None, 0.5).error, eb, atol=1e-6)   # no anchor set: off
    with pytest.raises(Exception, match="anchor weight"):
        r.set_anchor(ts_a, 1.5)
    # an anchor bank's set (cropped images, several per camera): set A in the bank renders as set A;
    # with B added as a later keyframe, the triangles A already showed keep A's texture
    from mocap_addon.texture import AnchorBank

    bank = AnchorBank(r.faces, max_keyframes=2, min_new=0.0)
    assert bank.update(ts_a)
    assert np.allclose(crit(ts_b, bank.texture_set(), 1.0).error, ea, atol=0.05)
    assert bank.update(ts_b)   # min_new 0: a keyframe even without new triangles (none are new)
    assert np.allclose(crit(ts_b, bank.texture_set(), 1.0).error, ea, atol=0.05)



def test_cross_view_term_mixes_in_the_other_cameras_texture(rig):
    """The cross-view term (opt-in): each part pixel's error against its view's own texture mixes in
    the error against the texture the other camera painted the triangle with, (1 - w) |own - real| +
    w |other - real|. Each camera's texture here is its own noise and the frame its own render, so at
    the rest pose the own error is 0 and the other camera's texture unrelated: the criterion is linear
    in w, hypothesis by hypothesis, and w = 0 is the thesis's criterion again."""
    r, _ = _two_view_scene(rig)
    ua = rig.role_bones("upper_arm_l")
    pose = identity_pose(rig)
    P = np.repeat(pose[None], 4, 0)
    for k in range(1, 4):
        P[k, ua[0]] = axis_angle([0, 0, 1], 0.05 * k)

    def crit(w):
        r.set_cross(w)
        r.begin_part(ua, pose)
        res = r.evaluate(P)
        r.end_part()
        return res.error

    e0 = crit(0.0)
    e1, eh = crit(1.0), crit(0.5)
    assert e0[0] < 1.0 and e1[0] > 20.0       # the own texture is the frame's, the other camera's is not
    assert np.allclose(eh, 0.5 * (e0 + e1), atol=0.05)
    assert np.allclose(crit(0.0), e0, atol=1e-6)
    with pytest.raises(Exception, match="cross-view weight"):
        r.set_cross(1.5)

def test_anchor_detail_term_ignores_a_brightness_change(rig):
    """The anchor's detail term (beyond the thesis) compares high-pass grey images: a frame made 60 units
    brighter everywhere leaves it unchanged (the high-pass of a constant is 0), while the colour error
    grows by about 60; it still shows a misplaced arm, and it mixes linearly with the colour error."""
    from mocap_addon.blender import gpu_render

    r, cams, rng, pose, ts_a, frame, _ = _set_a_scene(rig, seed=13)
    dark = {k: v // 2 for k, v in _noise_images(rng, cams).items()}   # 0..127: +60 does not clip
    ts_a = r.learn_textures(dark, pose)
    frame = {}
    for v, c in enumerate(cams):
        img, lab, _ = r.render(pose, v)
        frame[c.name] = np.where(lab[..., None] > 0, img, np.uint8(60))
    bright = {k: v + np.uint8(60) for k, v in frame.items()}
    ua = rig.role_bones("upper_arm_l")
    P = np.repeat(pose[None], 3, 0)
    for k in range(1, 3):
        P[k, ua[0]] = axis_angle([0, 0, 1], 0.1 * k)

    def crit(images, detail):
        r.set_frame(images)
        r.set_anchor(ts_a, 1.0, detail=detail)
        r.begin_part(ua, pose)
        res = r.evaluate(P)
        r.end_part()
        return res.error

    e0, e1 = crit(frame, 0.0), crit(frame, 1.0)
    b0, b1 = crit(bright, 0.0), crit(bright, 1.0)
    assert np.allclose(b0[0] - e0[0], 60.0, atol=3.0)                 # the colour error sees the change
    assert np.allclose(b1, e1, atol=0.05)                             # the detail term does not
    assert e1[0] < 0.6 * e1[2]                                        # and still sees a misplaced arm
    assert np.allclose(crit(frame, 0.5), 0.5 * (e0 + e1), atol=0.05)
    hp = gpu_render.highpass(np.full((20, 30, 3), 77, np.uint8), 3.0)
    assert hp.shape == (20, 30) and np.abs(hp).max() < 1e-6
    with pytest.raises(Exception, match="detail weight"):
        r.set_anchor(ts_a, 1.0, detail=1.5)


def test_region_term_compares_part_pixels_with_the_part_colour(rig):
    """The region term (beyond the thesis) mixes in |part colour - real| per part pixel, the part colour
    being the part's mean texture colour (the anchor set's when there is one): at weight 1 the error is
    that mean over the searched part's visible pixels (checked on the CPU from a label render), and it
    mixes linearly with the texture and anchor errors."""
    r, cams, rng, pose, ts_a, frame, labels = _set_a_scene(rig, seed=11)
    ua = rig.role_bones("upper_arm_l")
    part = PARTS.index("upper_arm_l")
    ts_b = r.learn_textures({k: v // 2 for k, v in _noise_images(rng, cams).items()}, pose)   # darker part colours
    r.set_frame(frame)

    def crit(textures, anchor=None, w=0.0, region=0.0):
        r.set_textures(textures)
        r.set_anchor(anchor, w)
        r.set_region(region)
        r.begin_part(ua, pose)
        res = r.evaluate(pose[None])
        r.end_part()
        return float(res.error[0])

    # CPU: the part's pixels in the label renders, compared with set B's flat part colour
    num = den = 0.0
    for v, c in enumerate(cams):
        m = labels[v] == part + 1
        d = np.abs(frame[c.name][m].astype(np.float64) - 255.0 * ts_b.part_color[part]).mean(axis=1)
        num, den = num + d.sum(), den + m.sum()
    assert den > 200
    e_region_b = crit(ts_b, region=1.0)
    assert abs(e_region_b - num / den) < 0.02 * num / den + 0.5
    ea, eb = crit(ts_a), crit(ts_b)
    assert crit(ts_b, region=0.0) == pytest.approx(eb, abs=1e-6)        # 0 = off
    assert crit(ts_b, region=0.5) == pytest.approx(0.5 * eb + 0.5 * e_region_b, abs=0.05)
    # with an anchor set the part colour is the anchor's (set A's), whatever the per-frame set
    e_region_a = crit(ts_a, region=1.0)
    assert abs(e_region_a - e_region_b) > 1.0
    assert crit(ts_b, ts_a, 0.5, region=0.25) == pytest.approx(0.75 * 0.5 * (ea + eb) + 0.25 * e_region_a,
                                                               abs=0.05)
    with pytest.raises(Exception, match="region weight"):
        r.set_region(1.5)


def test_simplified_lod_keeps_the_silhouettes_and_evaluates_like_the_full_mesh(rig):
    """``lod_px`` (quadric simplification) renders each arm part's label silhouette within a sliver of
    the full mesh's, with far fewer triangles, and batched == single evaluations on it."""
    from mocap_addon.blender.gpu_render import GPUPartRenderer

    size = (320, 240)
    cams = _front_pair(size)
    pose = _arm_forward(rig, identity_pose(rig), "L")
    full = GPUPartRenderer(rig, cams, rigid=True, lod_cell=0.0)
    lod = GPUPartRenderer(rig, cams, rigid=True, lod_px=0.3)
    assert 0.0 < lod.lod_tol <= 0.01 and lod.n_faces < 0.5 * full.n_faces
    for v in range(len(cams)):
        lab_f, lab_s = full.render(pose, v)[1], lod.render(pose, v)[1]
        for p in ("upper_arm_l", "forearm_l", "hand_l"):
            a, b = lab_f == PARTS.index(p) + 1, lab_s == PARTS.index(p) + 1
            assert a.sum() > 50
            assert np.count_nonzero(a & b) / np.count_nonzero(a | b) > 0.93, (p, v)   # 1 cm: 0.86 on the hand
    rng = np.random.default_rng(5)
    lod.learn_textures(_noise_images(rng, cams), pose)
    lod.set_frame({c.name: lod.render(pose, v)[0] for v, c in enumerate(cams)})
    fb = rig.role_bones("forearm_l")
    lod.begin_part(fb, pose)
    P = np.repeat(pose[None], 6, 0)
    for k in range(1, 6):
        P[k, fb[0]] = pose[fb[0]] @ axis_angle([1, 0, 0], np.radians(6 * k))
    batched = lod.evaluate(P)
    single = np.array([lod.evaluate(P[k]).E[0] for k in range(6)])
    assert np.allclose(batched.E, single, atol=1e-3)
    assert np.argmin(batched.E) == 0          # the frame's own pose scores best


def test_edge_term_rewards_outlines_on_real_edges(rig):
    """The edge term (beyond the thesis) subtracts weight x the mean |grad I . n| over the searched
    part's outline pixels, pooled over the views: checked against a CPU computation from label renders,
    linear in the weight, the same batched and single, and larger at the pose whose outline lies on the
    real frame's edges than with the arm turned away from it."""
    import cv2

    from mocap_addon.blender.gpu_render import EDGE_SIGMA_PX

    r, cams, rng, pose, ts_a, _, labels = _set_a_scene(rig, seed=12)
    part = PARTS.index("upper_arm_l")
    ua = rig.role_bones("upper_arm_l")
    # a flat body over a dark background: the frame's only edges are the body's outline
    frame = {c.name: np.repeat(np.where(labels[v] > 0, 200, 40).astype(np.uint8)[..., None], 3, axis=2)
             for v, c in enumerate(cams)}
    r.set_textures(ts_a)
    r.set_frame(frame)
    num = den = 0.0
    for v, c in enumerate(cams):
        m = (labels[v] == part + 1).astype(np.float32)
        cover = np.ones(m.shape, bool)
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            cover &= np.roll(np.roll(m, dy, 0), dx, 1) > 0.5
        ys, xs = np.nonzero((m > 0.5) & ~cover)
        ms = cv2.GaussianBlur(m, (0, 0), 1.0)
        nx, ny = cv2.Sobel(ms, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(ms, cv2.CV_32F, 0, 1, ksize=3)
        g = cv2.GaussianBlur(frame[c.name][..., 0].astype(np.float32), (0, 0), EDGE_SIGMA_PX)
        gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8, cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8
        a = np.abs(gx * nx + gy * ny)[ys, xs] / (np.hypot(nx, ny)[ys, xs] + 1e-6)
        num, den = num + a.sum(), den + len(a)
    assert den > 50

    b = rig.bone_index("upperarm01.L")
    turned = pose.copy()
    turned[b] = turned[b] @ axis_angle([0.0, 0.0, 1.0], np.radians(15.0))
    P = np.stack([pose, turned, pose])

    def crit(w, poses=P):
        r.set_edges(w)
        r.begin_part(ua, pose)
        res = r.evaluate(poses)
        r.end_part()
        return res.E

    e0, e1, e2 = crit(0.0), crit(1.0), crit(2.0)
    edge = e0 - e1
    assert edge[0] == pytest.approx(num / den, rel=0.03)
    assert e0 - e2 == pytest.approx(2.0 * edge, rel=1e-6)
    assert edge[0] > 1.3 * edge[1]                   # the outline off the real edges scores less
    assert edge[2] == pytest.approx(edge[0], abs=1e-6)
    assert crit(1.0, pose[None])[0] == pytest.approx(e1[0], abs=1e-4)   # single == batched
    with pytest.raises(Exception, match="edge weight"):
        r.set_edges(-1.0)
    r.set_edges(0.0)


def test_tile_sums_match_the_per_axis_float64_sums_bit_for_bit():
    """``_tile_sums`` (rows summed straight into float64, all four channels) gives exactly the sums of
    the float64 copy summed rows then columns (what it replaced: the tracker's results did not change),
    and the per-tile totals of channels 0-2 to rounding."""
    from mocap_addon.blender.gpu_render import _tile_sums

    rng = np.random.default_rng(4)
    for nrows, th, ncols, tw in ((1, 48, 2, 32), (3, 16, 5, 64), (2, 80, 1, 16)):
        img = rng.random((nrows * th, ncols * tw, 4)).astype(np.float32) * 255
        img[rng.random(img.shape[:2]) < 0.6] = 0.0   # mostly empty, as a pass is
        ref = img[..., :3].astype(np.float64).reshape(nrows, th, ncols, tw, 3).sum(axis=1).sum(axis=2).reshape(-1, 3)
        got = _tile_sums(img, nrows, th, ncols, tw)
        assert got.shape == (nrows * ncols, 3) and got.dtype == np.float64
        assert np.array_equal(got, ref)
        tot = img[..., :3].astype(np.float64).reshape(nrows, th, ncols, tw, 3).sum(axis=(1, 3)).reshape(-1, 3)
        assert np.allclose(got, tot, rtol=1e-12)


def test_part_search_static_depth_equals_the_full_shader_s(rig):
    """``begin_part`` draws the static body with the depth/label-only shader (no texture sampling, no
    discard); its z and labels are exactly those of the full static shader on the same triangles."""
    from mocap_addon.skeleton import skinning_matrices

    r, cams, rng, pose, _, frame, _ = _set_a_scene(rig, 5)
    r.set_frame(frame)
    pose = _arm_forward(rig, pose, "L")
    ua = rig.role_bones("upper_arm_l")
    r.begin_part(ua, pose)
    sel = r._selection(tuple(ua), (PARTS.index("upper_arm_l"),))
    S0 = skinning_matrices(rig, pose)
    for v in range(len(cams)):
        roi = r._part["views"][v]["roi"]
        w, h = roi[2] - roi[0], roi[3] - roi[1]
        zl = r._part["views"][v]["zl"]
        got = np.array(zl.read().to_list(), np.float32).reshape(h, w, 4)   # (np.array(Buffer) misreads it)
        full = r._render_static(S0, sel["stat_faces"], "check", v, roi).read(0)
        assert np.count_nonzero(full[..., 1] > 0) > 100   # the static body covers part of the ROI
        assert np.array_equal(got[..., :2], full[..., :2])
    r.end_part()
