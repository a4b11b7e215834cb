"""Engine side of the renderer: numpy z-buffer, vertex visibility, texture learning (7.4) and its
refresh, the pooled criterion (7.6-7.8), batched skinning, LOD clustering. No bpy."""
import numpy as np
import pytest

from mocap_addon.camera import Camera, look_at, make_K
from mocap_addon.criterion import LOW_CONFIDENCE_V, batched_skinning, combine, subtree
from mocap_addon.errors import MocapError
from mocap_addon.mesh_lod import cluster_faces
from mocap_addon.skeleton import axis_angle, identity_pose, skinning_matrices
from mocap_addon.texture import (AnchorBank, TextureLearner, learn_textures, match_colours, rasterize,
                                 still_textures, vertex_visibility)


def _cam(center=(0.0, -3.0, 0.0), target=(0.0, 0.0, 0.0), size=(64, 48), f=60.0, name="c"):
    R, t = look_at(center, target)
    return Camera(make_K(f, size), R, t, size, name=name)


def _two_squares():
    """A near square (z=-0.5 towards the camera at y=-3) in front of a far, larger one."""
    q = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], float)
    near = q * 0.4 + [0.2, -1.0, 0.1]
    far = q * 1.0 + [0.0, 0.5, 0.0]
    verts = np.vstack([near, far])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return verts, faces


def test_rasterize_matches_brute_force_and_depth_order():
    cam = _cam()
    verts, faces = _two_squares()
    uv, z = cam.project(verts, with_depth=True)
    depth, face, bary = rasterize(uv, z, faces, cam.size)
    w, h = cam.size
    # brute force: every pixel centre against every triangle
    ys, xs = np.mgrid[0:h, 0:w]
    best = np.full((h, w), np.inf)
    for f in faces:
        a, b, c = uv[f]
        d = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        l1 = ((xs - a[0]) * (c[1] - a[1]) - (ys - a[1]) * (c[0] - a[0])) / d
        l2 = ((b[0] - a[0]) * (ys - a[1]) - (b[1] - a[1]) * (xs - a[0])) / d
        l0 = 1 - l1 - l2
        inside = (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
        zz = 1.0 / (l0 / z[f[0]] + l1 / z[f[1]] + l2 / z[f[2]])
        best = np.where(inside & (zz < best), zz, best)
    assert np.allclose(depth, best, equal_nan=False)
    # the near square wins where they overlap; depth equals the analytic plane depth
    near_px = np.isin(face, [0, 1])
    far_px = np.isin(face, [2, 3])
    assert near_px.sum() > 50 and far_px.sum() > 200
    assert np.allclose(depth[near_px], 2.0, atol=1e-9)
    assert np.allclose(depth[far_px], 3.5, atol=1e-9)
    # barycentrics reproduce the 3D point
    yy, xx = np.nonzero(near_px)
    f = faces[face[yy[0], xx[0]]]
    X = bary[yy[0], xx[0]] @ verts[f]
    assert np.allclose(cam.project(X[None])[0], [xx[0], yy[0]], atol=1e-9)



def test_cross_sources_take_another_camera_that_saw_the_triangle():
    """The cross-view term's sources (TextureSet.cross_sources): for each triangle the image of a camera
    other than the rendered view that saw it whole, the largest; -1 where only the view itself (or no
    camera) did. With several images per camera (``owner``) never another image of the view's own."""
    from dataclasses import replace

    from mocap_addon.texture import TextureSet

    vis = np.array([[1, 1, 1, 0, 0], [1, 0, 1, 1, 0], [1, 0, 0, 1, 0]], bool)     # 3 cameras x 5 triangles
    area = np.array([[9, 9, 9, 0, 0], [4, 0, 2, 5, 0], [6, 0, 0, 1, 0]], np.float32)
    ts = TextureSet(images=[np.zeros((4, 4, 3), np.uint8)] * 3, uv=np.zeros((3, 3, 2), np.float32),
                    face_visible=vis, face_area=area, part_color=np.zeros((1, 3), np.float32))
    assert ts.cross_sources(0).tolist() == [2, -1, 1, 1, -1]
    assert ts.cross_sources(1).tolist() == [0, 0, 0, 2, -1]
    assert ts.cross_sources(2).tolist() == [0, 0, 0, 1, -1]
    assert ts.sources(0).tolist() == [0, 0, 0, 1, -1]       # the own term's: the view's own image first
    ts2 = replace(ts, owner=np.array([0, 0, 1]))             # images 0 and 1 are camera 0's
    assert ts2.cross_sources(0).tolist() == [2, -1, -1, 2, -1]
    assert ts2.cross_sources(1).tolist() == [0, 0, 0, 1, -1]

def test_vertex_visibility_depth_test():
    cam = _cam()
    verts, faces = _two_squares()
    # a probe vertex on the far square right behind the near one, and one beside it
    behind = np.array([0.2, 0.5, 0.1])
    beside = np.array([-0.8, 0.5, -0.7])
    V = np.vstack([verts, behind, beside])
    _, vis = vertex_visibility(cam, V, faces)
    assert vis[:4].all()       # near square corners
    assert not vis[8] and vis[9]


def test_learn_textures_own_camera_first_and_fallback():
    verts, faces = _two_squares()
    cams = [_cam(name="front"), _cam(center=(0.0, 3.0, 0.0), name="back"),
            _cam(center=(-3.0, -1.0, 0.0), name="left")]
    imgs = [np.full((48, 64, 3), 60 * (i + 1), np.uint8) for i in range(3)]
    parts = np.zeros(len(verts), int)
    ts = learn_textures(cams, imgs, verts, faces, parts, n_parts=2)
    assert ts.uv.shape == (3, 8, 2) and ts.face_visible.shape == (3, 4)
    # front camera sees all four front faces; the back camera sees their back sides: not textured
    assert ts.face_visible[0].all() and not ts.face_visible[1].any()
    # rendering the back view uses the best other camera, rendering the front uses itself
    assert (ts.sources(0) == 0).all()
    assert set(ts.sources(1)) <= {0, 2}
    # texture coordinates are the engine projection
    assert np.allclose(ts.uv[0], cams[0].project(verts), atol=1e-4)
    assert np.all((ts.part_color[0] > 59 / 255) & (ts.part_color[0] < 181 / 255))  # mean of seen texels
    with pytest.raises(MocapError, match="frame is"):
        learn_textures(cams[:1], [np.zeros((10, 10, 3), np.uint8)], verts, faces)


def test_texture_learner_refreshes_every_n_frames():
    verts, faces = _two_squares()
    cams = [_cam(name="front")]
    L = TextureLearner(cams, faces, every=3)
    got = [L.update(f, verts, {"front": np.full((48, 64, 3), f, np.uint8)}) for f in range(8)]
    assert got == [True, False, False, True, False, False, True, False]
    assert L.textures.frame == 6 and L.textures.images[0][0, 0, 0] == 6
    assert L.update(7, verts, [np.zeros((48, 64, 3), np.uint8)], force=True)
    with pytest.raises(MocapError):
        TextureLearner(cams, faces, every=0)


def test_anchor_bank_anchors_new_surface_once_and_crops():
    """Frame 0 sees the near square only (the far one is out of the image); frame 1 sees both: the
    far square's triangles get frame 1's texture, the near square's keep frame 0's; frame 2 shows
    nothing new and is not kept; the cap holds."""
    verts, faces = _two_squares()
    cam = _cam(name="front")
    away = verts.copy()
    away[4:] += [10.0, 0.0, 0.0]
    sets = [learn_textures([cam], [np.full((48, 64, 3), 10 * (f + 1), np.uint8)], v, faces, frame=f)
            for f, v in enumerate([away, verts, verts])]
    assert sets[0].face_visible[0].tolist() == [True, True, False, False]
    assert sets[1].face_visible[0].all()
    bank = AnchorBank(faces, max_keyframes=3)
    assert [bank.update(ts) for ts in sets] == [True, True, False]
    assert bank.frames == [0, 1]
    ts = bank.texture_set()
    assert ts.owner.tolist() == [0, 0]
    assert ts.sources(0).tolist() == [0, 0, 1, 1]          # each triangle from the first set that saw it
    assert ts.face_visible.tolist() == [[True, True, False, False], [False, False, True, True]]
    # images are cropped around their triangles; the texture coordinates follow the crop
    h1, w1 = ts.images[1].shape[:2]
    assert h1 < 48 and w1 < 64 and np.all(ts.images[1] == 20) and np.all(ts.images[0] == 10)
    uv_full = sets[1].uv[0][4:]
    assert np.all(ts.uv[1][4:] >= 0) and np.all(ts.uv[1][4:, 0] < w1) and np.all(ts.uv[1][4:, 1] < h1)
    shift = uv_full - ts.uv[1][4:]
    assert np.allclose(shift, np.rint(shift[0]), atol=1e-4)
    # the interest mask: new triangles that do not count do not make a keyframe; the cap
    only_near = AnchorBank(faces, interest=np.array([True, True, False, False]))
    assert [only_near.update(t) for t in sets[:2]] == [True, False]
    capped = AnchorBank(faces, max_keyframes=1)
    assert [capped.update(t) for t in sets[:2]] == [True, False]
    with pytest.raises(MocapError, match="keyframe"):
        AnchorBank(faces, max_keyframes=0)


def test_still_textures_fill_the_anchor_where_no_keyframe_saw():
    """The stills' texture (two still cameras: one is tracking camera 0's, one of no tracking camera)
    fills the triangles the keyframes never saw ("fallback"), or comes first ("first"); the images
    are cropped and downscaled with their texture coordinates."""
    verts, faces = _two_squares()
    front = _cam(name="front")
    away = verts.copy()
    away[4:] += [10.0, 0.0, 0.0]                      # the tracking frame sees the near square only
    kf = learn_textures([front], [np.full((48, 64, 3), 10, np.uint8)], away, faces, frame=0)
    stills = [_cam(name="front", size=(128, 96), f=120.0), _cam(center=(-1.5, -3.0, 0.0), name="side")]
    imgs = [np.full((96, 128, 3), 200, np.uint8), np.full((48, 64, 3), 100, np.uint8)]
    st = still_textures(stills, imgs, verts, faces, owners=[0, -1], scales=[0.5, 1.0])
    assert st.owner.tolist() == [0, -1] and st.frame == -1
    assert st.images[0].shape[0] < 48 and st.images[0].shape[1] < 64 and np.all(st.images[0] == 200)
    # the downscaled still's uv are the half-size camera's projection, shifted by the crop
    shift = stills[0].scaled(0.5).project(verts) - st.uv[0]
    assert np.allclose(shift, np.rint(shift[0]), atol=1e-4)
    bank = AnchorBank(faces, base=st)
    assert bank.update(kf)
    ts = bank.texture_set()
    assert ts.owner.tolist() == [0, 0, -1] and ts.rank.tolist() == [0, 1, 1]
    assert ts.sources(0).tolist() == [0, 0, 1, 1]     # keyframe first, its own camera's still for the rest
    without = AnchorBank(faces)
    without.update(kf)
    assert without.texture_set().sources(0).tolist() == [0, 0, -1, -1]   # flat part colour
    assert ts.sources(1).tolist() == [0, 0, 1, 1]     # (a view of no still: the largest source per tier)
    first = AnchorBank(faces, base=st, base_first=True)
    assert first.update(kf)                           # the stills saw all: the keyframe holds no image
    ts = first.texture_set()
    assert ts.owner.tolist() == [0, -1] and ts.sources(0).tolist() == [0, 0, 0, 0]
    with pytest.raises(MocapError, match="stills"):
        still_textures(stills, imgs, verts, faces, interest=np.zeros(len(faces), bool))


def test_match_colours_scales_the_stills_to_the_video():
    """A photo 0.8 / 0.5 / 1.25 times as bright per channel as the video: the gains undo it (part
    colours least squares), clipped to 1/2..2; the input set is left as it was."""
    verts, faces = _two_squares()
    cam = _cam(name="front")
    rng = np.random.default_rng(3)
    video = (rng.random((48, 64, 3)) * 150 + 40).astype(np.uint8)
    photo = np.clip(video * np.array([0.8, 0.5, 1.25]), 0, 255).astype(np.uint8)
    parts = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    ref = learn_textures([cam], [video], verts, faces, parts, n_parts=2)
    st = still_textures([cam], [photo], verts, faces, parts, n_parts=2, owners=[0])
    out = match_colours(st, ref)
    assert np.allclose(out.part_color, ref.part_color, atol=0.01)
    ratio = out.images[0].reshape(-1, 3).mean(axis=0) / st.images[0].reshape(-1, 3).mean(axis=0)
    assert np.allclose(ratio, [1 / 0.8, 2.0, 0.8], rtol=0.03)
    assert np.allclose(st.part_color, learn_textures([cam], [photo], verts, faces, parts, n_parts=2).part_color)
    dark = still_textures([cam], [photo // 8], verts, faces, parts, n_parts=2, owners=[0])
    assert np.all(match_colours(dark, ref).images[0] <= 2 * dark.images[0].astype(int) + 1)   # gain clipped at 2


def test_criterion_pooling_penalty_and_confidence():
    # view sums: error 10 over 2 px and 20 over 3 px -> pooled mean 30 / 5 = 6 (not mean of means 6.67)
    r = combine([[10.0, 20.0]], [[2, 3]], [[2, 3]], occlusion_penalty=40.0)
    assert r.error[0] == pytest.approx(6.0) and r.E[0] == pytest.approx(6.0)
    # half the part hidden behind the static body: penalty 40 * (1 - 0.5)
    r = combine([[12.0, 0.0]], [[4, 0]], [[4, 4]], occlusion_penalty=40.0)
    assert r.occlusion_ratio[0] == pytest.approx(0.5) and r.E[0] == pytest.approx(3.0 + 20.0)
    # fully hidden: worst value, low confidence; 0.2 visible: low confidence
    r = combine([[0.0], [1.0]], [[0], [1]], [[5], [5]])
    assert r.E[0] >= 255 and np.isnan(r.error[0]) and r.low_confidence.all()
    assert r.occlusion_ratio[1] == pytest.approx(0.2) and r.occlusion_ratio[1] < LOW_CONFIDENCE_V


def test_batched_skinning_equals_per_pose_fk(sample_rig):
    rig = sample_rig
    pose = identity_pose(rig)
    ua = rig.role_bones("upper_arm_l")
    moving = subtree(rig.bone_parents, ua)
    assert moving[rig.bone_index("wrist.L")] and not moving[rig.bone_index("wrist.R")]
    rng = np.random.default_rng(0)
    P = np.repeat(pose[None], 5, 0)
    for k in range(5):
        for b in np.flatnonzero(moving):
            a = rng.normal(0, 0.3, 3)
            P[k, b] = axis_angle(a, np.linalg.norm(a))
    S = batched_skinning(rig, pose, P, moving)
    for k in range(5):
        assert np.allclose(S[k], skinning_matrices(rig, P[k]), atol=1e-12)


def test_skin_is_the_weighted_sum_of_the_bones_transforms(sample_rig):
    """``skin`` (linear blend) against its definition, vertex by vertex: sum over bones of weight x
    (skinning matrix applied to the rest vertex); rigid skinning: the dominant bone's transform alone."""
    from mocap_addon.skeleton import skin

    rig = sample_rig
    rng = np.random.default_rng(1)
    P = identity_pose(rig)
    for b in range(rig.n_bones):
        a = rng.normal(0, 0.3, 3)
        P[b] = axis_angle(a, np.linalg.norm(a))
    S = skinning_matrices(rig, P)
    vi = rng.choice(len(rig.verts), 200, replace=False)
    h = np.c_[rig.verts[vi], np.ones(len(vi))]
    want = np.einsum("vb,bvi->vi", rig.weights[vi].astype(np.float64), np.einsum("bij,vj->bvi", S[:, :3], h))
    assert np.allclose(skin(rig, P)[vi], want, atol=1e-12)
    d = rig.dominant_bone()[vi]
    assert np.allclose(skin(rig, P, rigid=True)[vi], np.einsum("vij,vj->vi", S[d, :3], h), atol=1e-12)
    assert np.abs(skin(rig, P)[vi] - skin(rig, P, rigid=True)[vi]).max() > 1e-3   # the two differ
    # a vertex subset (``ids``, with the caller's skinning matrices) poses those vertices only
    for rigid in (False, True):
        sub = skin(rig, P, rigid=rigid, ids=vi, S=S)
        assert sub.shape == (len(vi), 3)
        assert np.allclose(sub, skin(rig, P, rigid=rigid)[vi], atol=1e-12)


def test_cluster_faces_keeps_vertices_and_thins_hands(sample_rig):
    rig = sample_rig
    parts = rig.vertex_parts()
    f = cluster_faces(rig.verts, rig.faces, rig.dominant_bone(), 0.01, parts)
    assert len(f) < len(rig.faces) and f.max() < len(rig.verts)
    hand = 7  # PARTS index of hand_l
    n_full = np.sum(parts[rig.faces[:, 0]] == hand)
    n_lod = np.sum(parts[f[:, 0]] == hand)
    assert n_lod < 0.4 * n_full
    # a part kept at full detail is untouched; cell 0 is the identity
    k = cluster_faces(rig.verts, rig.faces, rig.dominant_bone(), 0.01, parts, keep_parts=[hand])
    assert np.sum(parts[k[:, 0]] == hand) >= 0.95 * n_full
    assert np.array_equal(cluster_faces(rig.verts, rig.faces, rig.dominant_bone(), 0.0), rig.faces)
    # clusters never merge across bones: a bone's vertices are only replaced by vertices of that bone
    dom = rig.dominant_bone()
    used = np.unique(f)
    assert set(np.unique(dom[used])) == set(np.unique(dom))
