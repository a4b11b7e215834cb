"""Refinement against silhouettes (thesis 6.3) on synthetic ground truth with known subject."""
import numpy as np
import pytest

import refine_scene as RS
from mocap_addon import meshcheck as MC, refine as RF, segment, silhouette as S
from mocap_addon.rig import load_sample_rig


def test_incremental_rbf_equals_direct_solve():
    rng = np.random.default_rng(0)
    C = rng.normal(0, 1, (60, 3))
    Y = rng.normal(0, 0.1, (60, 3))
    Q = rng.normal(0, 1, (200, 3))
    rbf = RF.IncrementalRBF(C[:8], Y[:8], eval_points=Q, capacity=16)   # forces two growths
    for c, y in zip(C[8:], Y[8:]):
        rbf.add(c, y)
    # direct solve of the full saddle system
    n = len(C)
    M = np.zeros((n + 4, n + 4))
    P = np.c_[np.ones(n), C]
    M[:4, 4:], M[4:, :4] = P.T, P
    M[4:, 4:] = np.linalg.norm(C[:, None] - C[None], axis=2)
    sol = np.linalg.solve(M, np.vstack([np.zeros((4, 3)), Y]))
    direct = np.c_[np.ones(len(Q)), Q, np.linalg.norm(Q[:, None] - C[None], axis=2)] @ sol
    assert np.allclose(rbf.field(), direct, atol=1e-8)
    assert np.allclose(rbf(Q), direct, atol=1e-8)
    assert np.allclose(rbf(C), Y, atol=1e-8)                     # interpolates its centres


def test_deformation_vectors_ray_geometry():
    rng = np.random.default_rng(2)
    cam = RS.make_cameras()[1]
    W = rng.normal([0, 0, 1.0], 0.2, (40, 3))
    uv_i = cam.project(W) + rng.normal(0, 3.0, (40, 2))
    dv = RF.deformation_vectors(cam, W, uv_i)
    Wi = W + dv
    assert np.allclose(cam.project(Wi), uv_i, atol=1e-6)         # lands on the image ray
    _, rays = cam.rays(uv_i)
    assert np.abs(np.einsum("ij,ij->i", dv, rays)).max() < 1e-9  # perpendicular to it


@pytest.fixture(scope="module")
def scene():
    g = load_sample_rig()
    true = RS.make_true_subject(g)
    inter = RS.make_intermediate(g, true)
    cams = RS.make_cameras()
    masks = RS.make_masks(true, cams, supersample=2)
    curves = [segment.image_silhouette(c.name, mask=m).uv for c, m in zip(cams, masks)]
    truth = [S.model_silhouette(true.verts, true.faces, c).uv for c in cams]
    res = RF.refine(inter, cams, curves)
    return g, true, inter, cams, masks, curves, truth, res


def test_true_masks_silhouette_error_and_iou(scene):
    g, true, inter, cams, masks, curves, truth, res = scene
    before = RF.silhouette_errors(inter.verts, inter.faces, cams, truth)
    after = RF.silhouette_errors(res.rig.verts, res.rig.faces, cams, truth)
    for cam, m in zip(cams, masks):
        assert after[cam.name] <= 0.5, (cam.name, after[cam.name])
        assert before[cam.name] > after[cam.name] + 0.3
        final = S.rasterize(res.rig.verts, res.rig.faces, cam) > 0
        tm = m >= 128
        assert (final & tm).sum() / (final | tm).sum() >= 0.96
    assert max(res.view_error_px.values()) <= 0.5


def test_limb_surface_error_falls(scene):
    g, true, inter, cams, masks, curves, truth, res = scene
    di = MC.point_surface_distance(inter.verts, true.verts, true.faces)
    df = MC.point_surface_distance(res.rig.verts, true.verts, true.faces)
    p95 = {k: (np.percentile(di[ix], 95), np.percentile(df[ix], 95)) for k, ix in RS.group_vertices(g).items()}
    print({k: (round(1e3 * a, 1), round(1e3 * b, 1)) for k, (a, b) in p95.items()})
    for limb in ("arm_l", "arm_r", "leg_l", "leg_r"):
        a, b = p95[limb]
        assert b <= 0.6 * a, (limb, a, b)
    assert p95["torso"][1] < 0.8 * p95["torso"][0]
    assert p95["head"][1] < p95["head"][0] + 1e-3


def test_no_new_self_intersections_and_joints_inside(scene):
    g, true, inter, cams, masks, curves, truth, res = scene
    assert len(MC.self_intersections(res.rig.verts, res.rig.faces)) <= len(MC.self_intersections(inter.verts,
                                                                                                inter.faces))
    J_i = np.vstack([inter.bone_heads, inter.bone_tails])
    J_f = np.vstack([res.rig.bone_heads, res.rig.bone_tails])
    # joints that are inside the intermediate skin (not on it: the sample rig's root head coincides
    # with a skin vertex) stay inside
    inside_i = (MC.winding_number(J_i, inter.verts, inter.faces) > 0.5) & (
        MC.point_surface_distance(J_i, inter.verts, inter.faces) > 1e-3)
    inside_f = MC.winding_number(J_f, res.rig.verts, res.rig.faces) > 0.5
    assert inside_i.sum() >= 65 and np.all(inside_f[inside_i])
    # the skeleton follows the same field (6.3.3): girth changes leave the bone axes in place
    J_t = np.vstack([true.bone_heads, true.bone_tails])
    assert np.median(np.linalg.norm(J_f - J_t, axis=1)) < 0.005
    assert not np.allclose(J_f, J_i)


def test_limb_prior_completes_unseen_girth(scene):
    """The -20 % arm's front and back never reach the outer silhouette; the radial prior fills them."""
    g, true, inter, cams, masks, curves, truth, res = scene
    plain = RF.refine(inter, cams, curves, RF.RefineParams(limb_prior=False))
    ix = RS.group_vertices(g)["arm_r"]
    d_plain = MC.point_surface_distance(plain.rig.verts[ix], true.verts, true.faces)
    d_prior = MC.point_surface_distance(res.rig.verts[ix], true.verts, true.faces)
    assert np.percentile(d_prior, 95) < 0.85 * np.percentile(d_plain, 95)
    lm = list(g.landmarks.values())
    assert np.abs(res.rig.verts[lm] - inter.verts[lm]).max() < 1e-6      # landmarks are not moved


def test_greedy_selection_and_stopping_rule(scene):
    g, true, inter, cams, masks, curves, truth, res = scene
    h0 = [h for h in res.history if h["round"] == 0]
    assert h0[-1]["mean_px"] < 0.5 * h0[0]["mean_px"]
    assert h0[0]["centres"] == 0 and h0[-1]["centres"] == len(h0) - 1   # one centre per iteration
    assert len(h0) - 1 < RF.RefineParams().max_iterations                  # stopped by the rule
    # a tolerance above the initial error stops at once, leaving the model unchanged
    r2 = RF.refine(inter, cams, curves, RF.RefineParams(tol_px=50.0, rounds=1, limb_prior=False))
    assert len(r2.history) == 1 and np.allclose(r2.rig.verts, inter.verts)


def test_automatic_segmentation_refinement():
    g = load_sample_rig()
    true = RS.make_true_subject(g)
    inter = RS.make_intermediate(g, true)
    cams = RS.make_cameras(size=(360, 480))
    masks = RS.make_masks(true, cams, supersample=2)
    imgs, plates = RS.make_photos(masks, seed=5)
    truth = [S.model_silhouette(true.verts, true.faces, c).uv for c in cams]
    curves = [segment.image_silhouette(c.name, image=im, model_mask=S.rasterize(inter.verts, inter.faces, c),
                                       band_px=segment.seed_band_px(c, inter.verts))
              for c, im in zip(cams, imgs)]
    res = RF.refine(inter, cams, curves)
    err = RF.silhouette_errors(res.rig.verts, res.rig.faces, cams, truth)
    assert np.mean(list(err.values())) <= 1.0 and max(err.values()) <= 1.0, err


def test_visual_hull_check(scene):
    """Targets on the true surface pass the hull check; targets pushed out of it (a segmentation
    leak in one view would put them there) are caught by the other views."""
    g, true, inter, cams, masks, curves, truth, res = scene
    regions = RF.hull_regions(cams, curves, 3.0)
    rng = np.random.default_rng(4)
    idx = rng.choice(len(true.verts), 400, replace=False)
    X = true.verts[idx]
    assert RF.inside_hull(X, cams, regions).mean() > 0.99
    nrm = RS.vertex_normals(true.verts, true.faces)[idx]
    out = RF.inside_hull(X + 0.05 * nrm, cams, regions)
    assert out.mean() < 0.2
    # the view that produced a correspondence is not asked (its own outline is the target)
    only0 = RF.inside_hull(X + 0.05 * nrm, cams[:1], regions[:1], skip=np.zeros(len(X), int))
    assert only0.all()
