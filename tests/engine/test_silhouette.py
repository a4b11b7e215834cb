"""Model silhouettes (thesis 5.2) and image silhouettes (5.3)."""
import numpy as np
import pytest
from scipy.ndimage import binary_fill_holes

from mocap_addon.camera import Camera, look_at, make_K
from mocap_addon.curves import curve_distance
from mocap_addon.rig import PARTS, load_sample_rig
from mocap_addon import segment, silhouette as S


@pytest.fixture(scope="module")
def rig():
    return load_sample_rig()


def _cam(az_deg, size=(480, 640), f=1000.0, height=1.2):
    a = np.radians(az_deg)
    c = np.array([3.4 * np.sin(a), -3.4 * np.cos(a), height])
    R, t = look_at(c, [0, 0, 0.88])
    return Camera(make_K(f, size), R, t, size, name=f"az{az_deg}")


def test_contour_edges_have_one_front_and_one_back_face(rig):
    topo = S.topology(rig.faces)
    cam = _cam(30)
    ce = S.contour_edges(rig.verts, topo, cam.center)
    ff = S.front_facing(rig.verts, rig.faces, cam.center)
    ef = topo.edge_faces[ce]
    assert np.all(ff[ef[:, 0]] != ff[ef[:, 1]])
    others = np.setdiff1d(np.arange(len(topo.edges)), ce)
    assert np.all(ff[topo.edge_faces[others, 0]] == ff[topo.edge_faces[others, 1]])
    assert 1000 < len(ce) < 0.2 * len(topo.edges)


def test_edge_point_at_pixel_eq_5_4():
    rng = np.random.default_rng(1)
    cam = _cam(40)
    W1 = rng.normal([0, 0, 1], 0.3, (50, 3))
    W2 = W1 + rng.normal(0, 0.05, (50, 3))
    lam_true = rng.uniform(0.05, 0.95, 50)
    uv = cam.project(W1 + lam_true[:, None] * (W2 - W1))
    lam, W = S.edge_point_at_pixel(W1, W2, uv, cam)
    assert np.allclose(lam, lam_true, atol=1e-9)
    assert np.allclose(cam.project(W), uv, atol=1e-9)


@pytest.mark.parametrize("az", [0, 75, 140])
def test_traced_outline_is_the_outer_boundary_of_the_projection(rig, az):
    cam = _cam(az)
    sil = S.model_silhouette(rig.verts, rig.faces, cam, rig.vertex_parts())
    assert S.signed_area(sil.uv) < 0                       # counter-clockwise on screen
    assert sil.n_crossings > 0                              # the mesh's projection self-overlaps
    raster = binary_fill_holes(S.rasterize(rig.verts, rig.faces, cam) > 0)
    poly = S.polygon_mask(sil.uv, cam.size)
    iou = (raster & poly).sum() / (raster | poly).sum()
    assert iou > 0.999
    # every point carries its 3D point on the surface: it projects onto the point
    assert np.abs(cam.project(sil.X) - sil.uv).max() < 1e-6
    e = sil.edge
    X_edge = rig.verts[e[:, 0]] + sil.lam[:, None] * (rig.verts[e[:, 1]] - rig.verts[e[:, 0]])
    assert np.abs(X_edge - sil.X).max() < 1e-9
    # crossing points come in pairs: same pixel, two different surface points (eq. 5.4)
    c = np.flatnonzero(sil.crossing)
    assert len(c) % 2 == 0 and np.all(sil.vertex[c] == -1)
    assert np.allclose(sil.uv[c[::2]], sil.uv[c[1::2]])
    assert np.all(np.linalg.norm(sil.X[c[::2]] - sil.X[c[1::2]], axis=1) > 0)
    # body parts: the limbs appear in a front view
    if az == 0:
        names = {PARTS[p] for p in np.unique(sil.part)}
        assert {"head", "hand_l", "hand_r", "foot_l", "foot_r", "forearm_l", "thigh_r"} <= names


def test_rasterize_is_unbiased():
    # a flat square facing the camera: the coverage mask's area equals the projected area
    cam = Camera(make_K(500, (200, 200)), np.eye(3), np.zeros(3), (200, 200))
    z = 2.0
    sq = np.array([[-0.1, -0.1, z], [0.13, -0.1, z], [0.13, 0.117, z], [-0.1, 0.117, z]])
    faces = np.array([[0, 2, 1], [0, 3, 2]])  # facing the camera (normal towards -z)
    uv = cam.project(sq)
    area = abs(S.signed_area(uv))
    m = S.rasterize(sq, faces, cam, supersample=4)
    assert abs(m.sum() / 255.0 - area) < 0.01 * area


# ---------------------------------------------------------------------- image silhouettes
def _disc(size, c, r, ss=8):
    w, h = size
    yy, xx = np.mgrid[0:h * ss, 0:w * ss]
    xs = (xx + 0.5) / ss - 0.5
    ys = (yy + 0.5) / ss - 0.5
    inside = (xs - c[0]) ** 2 + (ys - c[1]) ** 2 <= r * r
    return (inside.reshape(h, ss, w, ss).mean(axis=(1, 3)) * 255).round().astype(np.uint8)


def test_mask_outline_is_subpixel():
    c, r = (80.3, 71.7), 41.37
    alpha = _disc((160, 140), c, r)
    sil = segment.image_silhouette("v", mask=alpha)
    err = np.abs(np.linalg.norm(sil.uv - c, axis=1) - r)
    assert err.mean() < 0.03 and err.max() < 0.1
    assert sil.spacing <= 0.5 + 1e-6 and S.signed_area(sil.uv) < 0
    # the pixel-centre outline of findContours is ~0.5 px inside; ours is not
    import cv2

    cs, _ = cv2.findContours((alpha >= 128).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    fc = np.abs(np.linalg.norm(cs[0][:, 0].astype(float) - c, axis=1) - r)
    assert fc.mean() > 5 * err.mean()
    # a binary mask still gives sub-pixel accuracy (the staircase is averaged)
    binary = np.where(alpha >= 128, 255, 0).astype(np.uint8)
    eb = np.abs(np.linalg.norm(segment.image_silhouette("v", mask=binary).uv - c, axis=1) - r)
    assert eb.mean() < 0.2


@pytest.fixture(scope="module")
def photo_scene():
    import refine_scene as RS

    g = load_sample_rig()
    true = RS.make_true_subject(g)
    inter = RS.make_intermediate(g, true)
    cams = RS.make_cameras(size=(300, 400))[:3]
    masks = RS.make_masks(true, cams, supersample=2)
    imgs, plates = RS.make_photos(masks, seed=3)
    truth = [S.model_silhouette(true.verts, true.faces, c).uv for c in cams]
    return g, true, inter, cams, masks, imgs, plates, truth


def test_mask_silhouette_matches_true_outline(photo_scene):
    g, true, inter, cams, masks, imgs, plates, truth = photo_scene
    for cam, m, tc in zip(cams, masks, truth):
        sil = segment.image_silhouette(cam.name, mask=m)
        ms = S.model_silhouette(true.verts, true.faces, cam)
        assert sil.spacing <= 0.5 * ms.mean_spacing            # at least twice as dense
        assert curve_distance(sil.uv, tc).mean() < 0.1


@pytest.mark.parametrize("mode", ["grabcut", "background"])
def test_automatic_segmentation(photo_scene, mode):
    g, true, inter, cams, masks, imgs, plates, truth = photo_scene
    errs = []
    for cam, img, plate, tc in zip(cams, imgs, plates, truth):
        mm = S.rasterize(inter.verts, inter.faces, cam)
        sil = segment.image_silhouette(cam.name, image=img, model_mask=mm,
                                       background=plate if mode == "background" else None)
        assert sil.source == mode
        d = curve_distance(sil.uv, tc)
        errs.append(np.median(d))
    # most of the outline is sub-pixel; gross failures are left to the reliable-region filter
    assert np.mean(errs) < 0.5
