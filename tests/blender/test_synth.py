"""Synthetic ground truth (issue #3): the truth agrees with what Cycles rendered.

One small data set (6 stills at 180x144, 8 video frames at 160x128, 4 samples) is rendered once into
``artifacts/synth_test`` and reused (cache keyed by the parameters).
"""
import json
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mocap_addon import jobs  # noqa: E402
from mocap_addon.angles import pose_from_angles  # noqa: E402
from mocap_addon.camera import Camera  # noqa: E402
from mocap_addon.rig import load_sample_rig  # noqa: E402
from mocap_addon.skeleton import skin  # noqa: E402

STILL = (180, 144)
PARAMS = dict(preset="big_man", seed=0, stills=dict(size=STILL), video=dict(frames=8, scale=160 / 180, masks=True),
              samples=4, noise_px=0.0)


@pytest.fixture(scope="module")
def data(artifacts):
    from mocap_addon.blender import synth

    paths = synth.generate(os.path.join(artifacts, "synth_test"), **PARAMS)
    with open(paths["truth"]) as fh:
        truth = json.load(fh)
    npz = dict(np.load(paths["mesh"]))
    return paths, truth, npz


def _cams(truth, key="cameras"):
    return {n: Camera.from_dict(d, name=n) for n, d in truth[key].items()}


def _bvh(verts, faces):
    from mathutils.bvhtree import BVHTree

    return BVHTree.FromPolygons([tuple(v) for v in verts.astype(float)], [tuple(f) for f in faces.tolist()])


def _subject(npz):
    g = load_sample_rig()
    return g.copy(name="subject", verts=npz["rest_verts"].astype(float), bone_heads=npz["rest_heads"],
                  bone_tails=npz["rest_tails"])


def test_job_files_are_valid_and_consistent(data):
    paths, truth, npz = data
    cap = jobs.load_capture(paths["capture"])
    take = jobs.load_take(paths["take"])
    cams = _cams(truth)
    assert cap.view_names == [f"cam{i}" for i in range(1, 7)] and set(cams) == set(cap.view_names)
    for v in cap.views:
        assert v.size == STILL and os.path.exists(v.mask)
        assert v.focal_px == pytest.approx(cams[v.name].focal)
        assert 6 <= len(v.landmarks) and set(v.landmarks) == set(truth["still"]["landmarks_2d"][v.name])
    assert (take.frame_start, take.frame_end) == (1, 8)
    for tv in take.views:
        assert tv.name in cams and os.path.exists(tv.frame_path(8, 25.0))
        assert jobs.image_size(tv.frame_path(1, 25.0)) == (160, 128)
        assert len(tv.landmarks) >= 6
    assert npz["frame_verts"].shape == (8, 13380, 3)
    for tv in take.views:  # per-frame masks: the subject, and it moves
        m1, m4 = (jobs.image_size(tv.frames.replace("frame_", "mask_") % f) for f in (1, 4))
        assert m1 == (160, 128) and m4 == (160, 128)
    # the generic scene for build-model: the sample rig, untouched (not the subject)
    bpy.ops.wm.open_mainfile(filepath=paths["generic_blend"])
    arms = [o for o in bpy.data.objects if o.type == 'ARMATURE']
    assert len(arms) == 1 and not any(o.type == 'CAMERA' for o in bpy.data.objects)
    body = next(o for o in bpy.data.objects if o.type == 'MESH')
    co = np.empty(len(body.data.vertices) * 3)
    body.data.vertices.foreach_get("co", co)
    assert np.allclose(co.reshape(-1, 3), load_sample_rig().verts, atol=1e-5)


def test_hidden_landmarks_are_the_occluded_ones(data):
    _, truth, _ = data
    cams = _cams(truth)
    # the view most nearly from the front / behind the figure (it faces -Y)
    front = max(cams, key=lambda n: cams[n].axis @ [0, 1, 0])
    back = max(cams, key=lambda n: cams[n].axis @ [0, -1, 0])
    vis = truth["still"]["landmarks_2d"]
    assert "navel" in vis[front] and "nose_tip" in vis[front]
    assert "sacrum" not in vis[front] and "c7" not in vis[front]
    assert "sacrum" in vis[back] and "navel" not in vis[back] and "nose_tip" not in vis[back]


def test_landmark_pixels_land_on_the_surface_point(data):
    """Ray through each truth pixel hits the posed mesh at the landmark (reprojected <= 0.5 px)."""
    _, truth, npz = data
    from mathutils import Vector

    from mocap_addon.blender.synth_render import VISIBLE_TOL_M

    bvh = _bvh(npz["still_verts"], npz["faces"])
    X3 = truth["still"]["landmarks_3d"]
    offsets = np.array([[0, 0], [0.25, 0], [-0.25, 0], [0, 0.25], [0, -0.25],
                        [0.5, 0], [-0.5, 0], [0, 0.5], [0, -0.5]])
    worst, n = 0.0, 0
    for name, cam in _cams(truth).items():
        for lm, uv in truth["still"]["landmarks_2d"][name].items():
            # silhouette landmarks (finger tips, head top) sit on a grazing edge: the exact ray may
            # just miss; take the nearest ray within 0.5 px that hits the surface at the landmark
            err = None
            for off in offsets:
                o, d = cam.rays(np.array([uv]) + off)
                hit = bvh.ray_cast(Vector(o.tolist()), Vector(d[0].tolist()))
                if hit[0] is not None and np.linalg.norm(np.array(hit[0]) - X3[lm]) < VISIBLE_TOL_M:
                    err = np.linalg.norm(cam.project(np.array([hit[0]]))[0] - cam.project(np.array([X3[lm]]))[0])
                    break
            assert err is not None, (name, lm)
            worst, n = max(worst, err), n + 1
    print(f"{n} visible landmarks: worst reprojection of the surface hit {worst:.3f} px")
    assert n > 50 and worst <= 0.5


def test_landmark_pixels_match_the_cycles_image(data, tmp_path):
    """Small emissive spheres at the 3D landmarks, rendered by Cycles through the view cameras of
    the saved scene (4x resolution): their centroids sit on the truth pixels (<= 0.5 px)."""
    paths, truth, _ = data
    import cv2

    bpy.ops.wm.open_mainfile(filepath=paths["scene_blend"])
    scene = bpy.context.scene
    scene.frame_set(0)
    for o in scene.objects:
        o.hide_render = True
    mat = bpy.data.materials.new("dot")
    mat.use_nodes = True
    pts = {}
    cams = _cams(truth)
    names = ["nose_tip", "wrist_l", "knee_r", "navel"]
    for n in names:
        bpy.ops.mesh.primitive_uv_sphere_add(radius=0.012, location=truth["still"]["landmarks_3d"][n],
                                             segments=24, ring_count=12)
        pts[n] = bpy.context.object
    scene.render.film_transparent = True
    scene.render.image_settings.color_mode = 'RGBA'
    scene.cycles.samples = 16
    scene.cycles.use_denoising = False
    worst = 0.0
    for view in ("cam3", "cam5"):
        cam_obj = next(o for o in scene.objects if o.get("mocap_view") == view and o.type == 'CAMERA')
        cam = cams[view].scaled(4.0)
        for n, sph in pts.items():
            for m, other in pts.items():
                other.hide_render = m != n
            from mocap_addon.blender.cameras import use_view_resolution
            use_view_resolution(scene, cam_obj, make_active=True)
            scene.render.resolution_percentage = 400
            out = str(tmp_path / f"{view}_{n}.png")
            scene.render.filepath = out
            bpy.ops.render.render(write_still=True)
            a = cv2.imread(out, cv2.IMREAD_UNCHANGED)[:, :, 3].astype(float)
            ys, xs = np.nonzero(a > 0)
            w = a[ys, xs]
            c4 = np.array([(xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()])
            want = cam.project(np.array([truth["still"]["landmarks_3d"][n]]))[0]
            worst = max(worst, np.linalg.norm(c4 - want) / 4.0)  # in still pixels
    print(f"sphere centroid vs truth pixel: worst {worst:.3f} px")
    assert worst <= 0.2, worst


def test_masks_are_the_subject_through_pixel_centres(data):
    """Mask pixel == (ray through the pixel centre hits the posed subject), checked by BVH ray casts."""
    paths, truth, npz = data
    import cv2
    from mathutils import Vector

    bvh = _bvh(npz["still_verts"], npz["faces"])
    rng = np.random.default_rng(0)
    for name, cam in _cams(truth).items():
        mask = cv2.imread(os.path.join(paths["dir"], f"{name}_mask.png"), cv2.IMREAD_GRAYSCALE) > 127
        assert mask.shape == STILL[::-1] and 0.03 < mask.mean() < 0.5
        edge = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3))) != cv2.erode(mask.astype(np.uint8), np.ones((3, 3)))
        ys, xs = np.nonzero(edge)
        pick = rng.choice(len(xs), min(300, len(xs)), replace=False)
        uv = np.concatenate([np.stack([xs[pick], ys[pick]], 1),
                             rng.integers(0, STILL, size=(700, 2))]).astype(float)
        o, d = cam.rays(uv)
        hits = np.array([bvh.ray_cast(Vector(o.tolist()), Vector(di.tolist()))[0] is not None for di in d])
        want = mask[uv[:, 1].astype(int), uv[:, 0].astype(int)]
        # boundary pixels whose centre lies within float noise of an edge may differ; allow 0.5 %
        print(f"{name}: mask vs ray cast {(hits != want).sum()} / {len(hits)} pixels differ")
        assert (hits != want).mean() <= 0.005, (name, (hits != want).sum())
        assert want.sum() > 100  # the sample really contains subject pixels


def test_true_angles_reproduce_the_rendered_pose(data):
    """Per-frame true joint angles -> engine pose -> skin == Blender's evaluated (rendered) mesh."""
    _, truth, npz = data
    subj = _subject(npz)
    ang = truth["frames"]["angles"]
    for i in range(0, 8, 3):
        pose = pose_from_angles(subj, {s: {k: v[i] for k, v in a.items()} for s, a in ang.items()})
        V = skin(subj, pose)
        assert np.abs(V - npz["frame_verts"][i]).max() < 1e-4  # 0.1 mm (measured ~3 um)
    V = skin(subj, pose_from_angles(subj, truth["still"]["angles"]))
    assert np.abs(V - npz["still_verts"]).max() < 1e-4
    # the arms really move over the take
    assert np.ptp(ang["l"]["elbow_flexion"]) > 20
    assert np.abs(npz["frame_verts"][0] - npz["frame_verts"][3]).max() > 0.05


def test_video_cameras_are_scaled_still_cameras(data):
    _, truth, _ = data
    stills, vids = _cams(truth), _cams(truth, "video_cameras")
    assert len(vids) == 2
    X = np.array([[0.1, -0.1, 1.2], [0.0, 0.2, 0.3]])
    for n, v in vids.items():
        s = v.size[0] / stills[n].size[0]
        assert np.allclose((stills[n].project(X) + 0.5) * s - 0.5, v.project(X))
        assert np.allclose(v.R, stills[n].R) and np.allclose(v.t, stills[n].t)
        # the standing subject fills >= 60 % of the video image height
        top, bottom = v.project(np.array([[0, 0, truth["rest"]["height_m"]], [0, 0, 0.0]]))
        assert 0.6 <= (bottom[1] - top[1]) / v.size[1] <= 0.85


def test_cache_and_cli(data, tmp_path):
    from mocap_addon.blender import synth

    paths = synth.generate(data[0]["dir"], **PARAMS)
    assert paths["cached"]
    assert synth.cli_main(["--out", str(tmp_path / "x"), "--preset", "giant"]) == 2
    assert synth.cli_main(["--out", str(tmp_path / "x"), "--size", "big"]) == 2


def test_click_noise_and_distortion_maps():
    from mocap_addon.blender import synth
    from mocap_addon.camera import make_K

    lm = {"a": [10.0, 20.0], "b": [30.0, 40.0]}
    n1 = synth.add_click_noise(lm, 1.0, np.random.default_rng(1))
    n2 = synth.add_click_noise(lm, 1.0, np.random.default_rng(1))
    assert n1 == n2 and n1 != lm
    cam = Camera(make_K(150.0, (160, 120)), size=(160, 120), dist=[-0.2, 0.05, 0.001, 0.0, 0.0])
    mx, my = synth.distortion_maps(cam)
    # distorted pixel (x, y) shows the ideal pixel (mx, my): projecting that ideal ray with
    # distortion lands back on (x, y)
    ys, xs = np.mgrid[10:110:20, 10:150:20]
    ideal = np.stack([mx[ys, xs].ravel(), my[ys, xs].ravel()], 1)
    o, d = cam.rays(ideal)
    back = cam.project(o + d, distort=True)
    assert np.abs(back - np.stack([xs.ravel(), ys.ravel()], 1)).max() < 1e-3


BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Neck
    {
      OFFSET 0 45 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 15 0
      }
    }
    JOINT LeftArm
    {
      OFFSET 18 40 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftForeArm
      {
        OFFSET 28 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT LeftHand
        {
          OFFSET 25 0 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          End Site
          {
            OFFSET 8 0 0
          }
        }
      }
    }
    JOINT RightArm
    {
      OFFSET -18 40 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightForeArm
      {
        OFFSET -28 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT RightHand
        {
          OFFSET -25 0 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          End Site
          {
            OFFSET -8 0 0
          }
        }
      }
    }
  }
}
MOTION
Frames: 5
Frame Time: 0.04
"""


def test_bvh_clip_retargeted_to_the_arms(tmp_path):
    """A T-pose clip (figure facing +Z, Y up) whose left elbow bends forward 0..120 deg and whose right
    arm comes down by 0..60 deg: the retargeted subject shows those anatomical angles."""
    from mocap_addon.angles import all_arm_angles
    from mocap_addon.blender.synth_bvh import bvh_motion

    rows = []
    for i in range(5):
        flex, down = 30.0 * i, 15.0 * i
        # left forearm: rotation about +Y by -flex swings +X towards +Z (forward)
        left = [0, 0, 0, 0, 0, -flex, 0, 0, 0]
        # right arm: about +Z by -down lowers the -X arm (rotation of -X about +Z by -down points down)
        right = [down, 0, 0, 0, 0, 0, 0, 0, 0]
        rows.append(" ".join(str(v) for v in [0, 90, 0, 0, 0, 0] + [0, 0, 0] * 2 + left + right))
    path = tmp_path / "clip.bvh"
    path.write_text(BVH + "\n".join(rows) + "\n")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    rig = load_sample_rig()
    m = bvh_motion(str(path), rig)
    assert len(m.frames) == 5
    assert np.allclose(m.angles["l"]["elbow_flexion"], [0, 30, 60, 90, 120], atol=0.01)
    assert np.allclose(m.angles["l"]["shoulder_elevation"], 90.0, atol=0.01)
    assert np.allclose(m.angles["l"]["shoulder_plane"], 0.0, atol=0.01)
    assert np.allclose(m.angles["l"]["shoulder_rotation"][1:], 0.0, atol=0.01)  # flexing forward: no rotation
    assert np.allclose(m.angles["r"]["shoulder_elevation"], [90, 75, 60, 45, 30], atol=0.01)
    meas = all_arm_angles(rig, m.poses[4])
    assert meas["l"]["elbow_flexion"] == pytest.approx(120.0, abs=1e-4)
    assert meas["r"]["shoulder_elevation"] == pytest.approx(30.0, abs=1e-4)


def test_video_masks_follow_the_moving_subject(data):
    """Per-frame masks == ray casts against that frame's evaluated mesh (not the still's)."""
    paths, truth, npz = data
    import cv2
    from mathutils import Vector

    rng = np.random.default_rng(1)
    for name, cam in _cams(truth, "video_cameras").items():
        for i in (0, 4):
            bvh = _bvh(npz["frame_verts"][i], npz["faces"])
            mask = cv2.imread(os.path.join(paths["dir"], name, f"mask_{i + 1:04d}.png"), cv2.IMREAD_GRAYSCALE) > 127
            ys, xs = np.nonzero(cv2.dilate(mask.astype(np.uint8), np.ones((7, 7))))
            pick = rng.choice(len(xs), 400, replace=False)
            uv = np.stack([xs[pick], ys[pick]], 1).astype(float)
            o, d = cam.rays(uv)
            hits = np.array([bvh.ray_cast(Vector(o.tolist()), Vector(di.tolist()))[0] is not None for di in d])
            assert (hits != mask[ys[pick], xs[pick]]).mean() <= 0.005, (name, i)


def test_lens_distortion_applied_to_images_masks_and_landmarks(artifacts):
    """With OpenCV distortion, the distorted mask pixel p shows the ideal ray through
    round(undistort(p)), and landmark pixels are the distorted projections."""
    import cv2
    from mathutils import Vector

    from mocap_addon.blender import synth
    from mocap_addon.camera import undistort_pixels

    dist = [-0.12, 0.03, 0.0005, -0.0005, 0.0]
    paths = synth.generate(os.path.join(artifacts, "synth_test_dist"), preset="small_man", seed=2,
                           stills=dict(size=(120, 96), layout="ring", n=4, fov_deg=70.0), video=None, samples=2,
                           dist=dist, save_blend=False)
    with open(paths["truth"]) as fh:
        truth = json.load(fh)
    npz = dict(np.load(paths["mesh"]))
    bvh = _bvh(npz["still_verts"], npz["faces"])
    cap = jobs.load_capture(paths["capture"])
    shift = 0.0
    for v in cap.views[:3]:
        cam = Camera.from_dict(truth["cameras"][v.name], name=v.name)
        assert np.allclose(cam.dist, dist) and np.allclose(v.dist, dist)
        for lm, uv in v.landmarks.items():
            X = np.array([truth["still"]["landmarks_3d"][lm]])
            assert np.allclose(uv, cam.project(X, distort=True)[0], atol=1e-6)
            shift = max(shift, float(np.abs(np.subtract(uv, cam.project(X)[0])).max()))
        mask = cv2.imread(v.mask, cv2.IMREAD_GRAYSCALE) > 127
        ys, xs = np.nonzero(cv2.dilate(mask.astype(np.uint8), np.ones((5, 5))))
        p = np.stack([xs, ys], 1).astype(float)
        ideal = np.round(undistort_pixels(p, cam.K, cam.dist))
        inside = (ideal[:, 0] >= 0) & (ideal[:, 0] < 120) & (ideal[:, 1] >= 0) & (ideal[:, 1] < 96)
        o, d = cam.rays(ideal[inside])
        hits = np.array([bvh.ray_cast(Vector(o.tolist()), Vector(di.tolist()))[0] is not None for di in d])
        assert (hits != mask[ys[inside], xs[inside]]).mean() <= 0.01, v.name
    assert shift > 0.5  # the distortion really moves the landmarks (wide-angle ring)
