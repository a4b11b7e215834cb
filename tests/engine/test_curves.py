"""Curve matching (thesis 6.2) and reliable regions (6.3.2)."""
import numpy as np
import pytest

from mocap_addon import curves as CV, segment, silhouette as S
from mocap_addon.rig import load_sample_rig
from mocap_addon.silhouette import ModelSilhouette


def _fake_model(uv, part):
    n = len(uv)
    X = np.c_[uv, np.full(n, 3.0)]
    return ModelSilhouette(uv=uv, X=X, vertex=np.arange(n), edge=np.c_[np.arange(n), np.arange(n)],
                           lam=np.zeros(n), part=np.asarray(part), crossing=np.zeros(n, bool),
                           depth=np.full(n, 3.0), view="t")


def _circle(c, r, n, phase=0.0, ry=None):
    a = phase - np.linspace(0, 2 * np.pi, n, endpoint=False)   # decreasing angle: CCW on screen
    return np.c_[c[0] + r * np.cos(a), c[1] + (ry or r) * np.sin(a)]


def test_matching_keeps_order_and_finds_normal_correspondences():
    model = _circle((100, 100), 50, 120)
    parts = (np.arange(120) // 30) % 4
    img = _circle((100, 100), 53, 4000, phase=1.3, ry=55)   # a different start point and shape
    m = CV.match_silhouettes(_fake_model(model, parts), img)
    # forward order: image indices increase (cyclically) exactly once around
    d = np.diff(np.r_[m.image_index, m.image_index[0]]) % len(img)
    assert d.sum() == len(img)
    # matches are close to the nearest image point (no arc-length drift)
    nearest = CV.curve_distance(model, img)
    assert np.all(m.distance[m.reliable] <= nearest[m.reliable] + 0.1)
    assert m.reliable.mean() > 0.6
    # points next to a change of body part are not reliable
    change = np.flatnonzero(parts != np.roll(parts, 1))
    assert not m.reliable[change].any()


def test_direction_constraint_rejects_the_wrong_side():
    # a thin vertical bar, the image one shifted by 3 px: the nearest image point of the model's left
    # side lies on the image's right side, which travels in the opposite direction
    h = 200
    left = np.c_[np.full(h, 10.0), np.linspace(10, 210, h)]          # going down on the left side
    right = np.c_[np.full(h, 14.0), np.linspace(210, 10, h)]         # going up on the right side
    model = np.vstack([left, right])
    parts = np.r_[np.zeros(h, int), np.ones(h, int)]
    img_left = np.c_[np.full(4 * h, 7.0), np.linspace(10, 210, 4 * h)]
    img_right = np.c_[np.full(4 * h, 11.5), np.linspace(210, 10, 4 * h)]
    img = np.vstack([img_left, img_right])
    m = CV.match_silhouettes(_fake_model(model, parts), img, max_angle_deg=40, min_segment_px=5)
    # every left-side model point is matched on the left image side, every right one on the right
    # (the corners, where the travelling direction turns, excepted)
    L, Rr = slice(3, h - 3), slice(h + 3, 2 * h - 3)
    assert np.all(m.image_index[L] < 4 * h) and np.all(m.image_index[Rr] >= 4 * h)
    assert np.abs(m.image_uv[L, 0] - 7.0).max() < 1e-9
    # the plain nearest image point would be on the wrong side
    from scipy.spatial import cKDTree

    assert np.all(cKDTree(img).query(model[L])[1] >= 4 * h)


def test_short_foreshortened_segments_are_unreliable():
    model = _circle((100, 100), 50, 200)
    parts = np.zeros(200, int)
    parts[50:54] = 1                                      # a 4-point (~6 px) segment
    img = _circle((100, 100), 52, 4000)
    m = CV.match_silhouettes(_fake_model(model, parts), img, min_segment_px=15, near_px=0.1)
    assert not m.reliable[50:54].any()
    assert m.reliable[100:150].all()


@pytest.fixture(scope="module")
def body():
    import refine_scene as RS

    g = load_sample_rig()
    true = RS.make_true_subject(g)
    inter = RS.make_intermediate(g, true)
    cam = RS.make_cameras(size=(300, 400))[0]
    return g, true, inter, cam


def test_body_matching_marks_occlusion_junctions_unreliable(body):
    g, true, inter, cam = body
    ms = S.model_silhouette(inter.verts, inter.faces, cam, g.vertex_parts())
    mask = S.rasterize(true.verts, true.faces, cam, supersample=2)
    img = segment.image_silhouette(cam.name, mask=mask).uv
    m = CV.match_silhouettes(ms, img)
    assert not m.reliable[ms.crossing].any()
    sig = CV.significant_crossings(ms)
    assert 0 < sig.sum() < ms.crossing.sum()             # most crossings are mesh zig-zag
    # reliable matches agree with the true outline: their targets are on the image curve
    on = CV.curve_distance(m.target_uv[m.reliable], img)
    assert np.median(on) < 0.3
    d = np.diff(np.r_[m.image_index, m.image_index[0]]) % len(img)
    assert d.sum() == len(img)                           # topological order kept
    assert m.reliable.mean() > 0.3
