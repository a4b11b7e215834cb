"""Calibration from the body (thesis 4.3, setups 1-3), bundle adjustment, and bad input."""
import warnings

import numpy as np
import pytest

from mocap_addon.bundle import bundle_adjust
from mocap_addon.calib_truth import make_truth, wide_cameras
from mocap_addon.calibrate import View, calibrate, similarity_fit
from mocap_addon.camera import Camera, rotation_angle_deg, rodrigues
from mocap_addon.errors import MocapError, MocapWarning


def _views(T, focal=True, cameras=None, fixed=False):
    out = []
    for k, (n, uv) in T.observations.items():
        out.append(View(k, (n, uv), T.cameras[k].size, focal_px=T.cameras[k].focal if focal else None,
                        camera=None if cameras is None else cameras[k], fixed=fixed))
    return out


def _model(T):
    g = T.generic
    return {n: g.verts[i] for n, i in g.landmarks.items()}


def _metrics(cams, pts, T):
    names = list(pts)
    X = np.array([pts[n] for n in names])
    Y = np.array([T.points[n] for n in names])
    s, Rs, Ts = similarity_fit(X, Y)
    lm = np.linalg.norm(s * X @ Rs.T + Ts - Y, axis=1).mean()
    rot = np.mean([rotation_angle_deg(cams[k].R @ Rs.T, T.cameras[k].R) for k in cams])
    return lm, rot


def _floor(T, res):
    L = list(res.points)
    names = list(T.observations)
    V = len(names)
    pix, mask = np.zeros((V, len(L), 2)), np.zeros((V, len(L)), bool)
    for j, v in enumerate(names):
        for n, p in zip(*T.observations[v]):
            if n in L:
                pix[j, L.index(n)], mask[j, L.index(n)] = p, True
    cams = [T.cameras[v] for v in names]
    R, t, K, P, _ = bundle_adjust(np.stack([c.R for c in cams]), np.stack([c.t for c in cams]),
                                  np.stack([c.K for c in cams]), np.array([T.points[n] for n in L]), pix, mask)
    fc = {v: Camera(K[j], R[j], t[j], cams[j].size) for j, v in enumerate(names)}
    return _metrics(fc, dict(zip(L, P)), T)


@pytest.fixture(scope="module")
def truth0():
    return make_truth(0.0, seed=1)


@pytest.fixture(scope="module")
def truth2():
    return make_truth(2.0, seed=1)


def test_setup3_noise_free(truth0):
    T = truth0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        r = calibrate(_views(T), _model(T), subject_height_m=T.subject.height(), model_height_m=T.generic.height())
    assert r.setup == 3 and not r.given["cameras_fixed"]
    assert r.mean_error <= 0.3
    lm, rot = _metrics(r.cameras, r.points, T)
    assert lm < 1e-3 and rot < 0.05
    # metric scale from the subject height, standing where the generic model stands
    assert 0.97 < np.ptp([p[2] for p in r.points.values()]) / np.ptp([p[2] for p in T.points.values()]) < 1.03
    # the history starts far off and decreases; the best iterate is kept
    h = [e["mean_px"] for e in r.history]
    assert h[0] > 3.0 and r.mean_error <= min(h) + 1e-6


def test_setup1_and_setup2(truth2):
    T = truth2
    r1 = calibrate(_views(T, cameras=T.cameras, fixed=True), _model(T))
    assert r1.setup == 1 and len(r1.history) == 1 and r1.given["cameras_fixed"]
    lm1, _ = _metrics(r1.cameras, r1.points, T)
    assert lm1 < 0.015
    for k in T.cameras:                                  # fixed cameras are returned unchanged
        assert np.allclose(r1.cameras[k].R, T.cameras[k].R)
    rng = np.random.default_rng(5)
    rough = {}
    for k, c in T.cameras.items():       # pre-positioned roughly: ~2 deg, ~0.2 m off
        R = rodrigues(rng.normal(0, np.radians(1.2), 3)) @ c.R
        rough[k] = c.copy(R=R, t=-R @ (c.center + rng.normal(0, 0.12, 3)))
    r2 = calibrate(_views(T, cameras=rough), _model(T))
    r3 = calibrate(_views(T), _model(T))
    assert r2.setup == 2 and r2.given["cameras_initial"]
    assert r2.converged and abs(r2.mean_error - r3.mean_error) < 0.05
    # setup 2 keeps the world of the initial cameras (no alignment needed to compare with the truth)
    assert max(rotation_angle_deg(r2.cameras[k].R, T.cameras[k].R) for k in T.cameras) < 2.5
    assert max(np.linalg.norm(r2.cameras[k].center - T.cameras[k].center) for k in T.cameras) < 0.6


def test_sigma2_against_floor(truth2):
    T = truth2
    floor_lm, floor_rot = None, None
    r = calibrate(_views(T), _model(T), subject_height_m=T.subject.height(), model_height_m=T.generic.height())
    rb = calibrate(_views(T), _model(T), subject_height_m=T.subject.height(), model_height_m=T.generic.height(),
                   bundle=True)
    floor_lm, floor_rot = _floor(T, r)
    lm, rot = _metrics(r.cameras, r.points, T)
    lmb, rotb = _metrics(rb.cameras, rb.points, T)
    assert lm <= 2.0 * floor_lm and rot <= 2.0 * floor_rot
    assert lmb <= 1.3 * floor_lm and rotb <= 1.3 * floor_rot
    assert rb.given["bundle_adjustment"] and abs(rb.loop["mean_error_px"] - rb.mean_error) < 0.05
    assert r.converged and "relative change" in r.stop_reason


def test_sigma8_stops_by_rule_and_keeps_best():
    T = make_truth(8.0, seed=4)
    r = calibrate(_views(T), _model(T))
    assert r.converged and "relative change" in r.stop_reason
    assert r.mean_error <= min(e["mean_px"] for e in r.history) + 1e-9
    assert len(r.history) < 100 and 4 < r.mean_error < 12
    assert set(r.view_errors) == set(T.cameras) and all(np.isfinite(list(r.landmark_errors.values())))


def test_iteration_cap_is_reported(truth2):
    with pytest.warns(MocapWarning, match="did not meet its stopping rule"):
        r = calibrate(_views(truth2), _model(truth2), max_iter=3)
    assert not r.converged and r.stop_reason == "iteration cap" and len(r.history) == 3


def test_unknown_focal_wide_angle():
    T0 = make_truth(0.0, seed=3)
    cams = wide_cameras(np.mean(list(T0.points.values()), 0), fov_deg=(60, 65, 70, 75, 62, 68), fill=0.8,
                        subject_height=1.72)
    T = make_truth(1.0, seed=3, cameras=cams)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        r = calibrate(_views(T, focal=False), _model(T))
    err = np.array([r.cameras[k].focal / T.cameras[k].focal - 1 for k in T.cameras])
    assert np.mean(np.abs(err)) <= 0.03
    assert all(not r.given["focal_given"][k] for k in T.cameras) and r.given["bundle_adjustment"]
    assert set(r.focal_estimated) == set(T.cameras)
    views = [View(k, (n, uv), T.cameras[k].size, focal_mm=T.cameras[k].focal / 720 * 36 * 1.02, sensor_width_mm=36)
             for k, (n, uv) in T.observations.items()]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        rp = calibrate(views, _model(T))
    errp = np.array([rp.cameras[k].focal / T.cameras[k].focal - 1 for k in T.cameras])
    assert np.max(np.abs(errp)) <= 0.03


def test_focal_starts_rescue_a_wide_camera_ring():
    """Four 70 deg cameras around the subject, no focal length given: from the focal lengths fitted to
    the generic model alone the back camera slides towards an orthographic one (its focal ~24x the
    truth, 17 m away); the other starts (FOCAL_STARTS_DEG) find the calibration that reprojects
    best, with every camera within a few degrees and no focal length off by half."""
    from mocap_addon.calibrate import FOCAL_STARTS_DEG
    from mocap_addon.camrigs import ring

    cams = ring(n=4, fov_deg=70.0, size=(720, 576), subject_height=1.8, start_deg=45.0, seed=0)
    T = make_truth(1.5, seed=0, preset="big_man", cameras={c.name: c for c in cams})
    h = float(T.verts[:, 2].max() - T.verts[:, 2].min())
    kw = dict(subject_height_m=h, model_height_m=T.generic.height(), bundle=True)
    out = {}
    for key, starts in (("fitted", None), ("starts", FOCAL_STARTS_DEG)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MocapWarning)
            r = calibrate(_views(T, focal=False), _model(T), focal_starts_deg=starts, tie_focal=False, **kw)
        fe = max(abs(r.cameras[k].focal / T.cameras[k].focal - 1) for k in T.cameras)
        out[key] = (fe, _metrics(r.cameras, r.points, T)[1], r)
    assert out["fitted"][0] > 5.0                       # the slide (a 2313 % focal error when written)
    fe, rot, r = out["starts"]
    assert fe < 0.5 and rot < 5.0
    assert len(r.focal_starts) == 1 + len(FOCAL_STARTS_DEG)
    best = min(x["mean_error_px"] for x in r.focal_starts if x["mean_error_px"] is not None)
    assert r.mean_error == pytest.approx(best)
    assert any("reprojected best" in w for w in r.warnings)


def test_a_poorly_determined_focal_length_is_tied_to_the_other_views():
    """Five 55 deg cameras around the subject, no focal length given: after the focal starts the back
    camera (cam4) is left 100 % too long (poorly determined: it shares few landmarks). Tied to the
    focal length the well-determined views agree on (TIE_FOCAL), every focal length is within 20 % and
    the cameras turn less; the report says which view was tied and to what, and a warning names it."""
    from mocap_addon.camrigs import ring

    cams = ring(n=5, fov_deg=55.0, size=(720, 576), subject_height=1.8, start_deg=0.0, seed=0)
    T = make_truth(1.5, seed=0, preset="big_man", cameras={c.name: c for c in cams})
    h = float(T.verts[:, 2].max() - T.verts[:, 2].min())
    kw = dict(subject_height_m=h, model_height_m=T.generic.height(), bundle=True)
    out = {}
    for tie in (False, True):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MocapWarning)
            r = calibrate(_views(T, focal=False), _model(T), tie_focal=tie, **kw)
        fe = {k: abs(r.cameras[k].focal / T.cameras[k].focal - 1) for k in T.cameras}
        out[tie] = (fe, _metrics(r.cameras, r.points, T)[1], r, [str(w.message) for w in caught])
    fe0, rot0, r0, _ = out[False]
    fe1, rot1, r1, said = out[True]
    assert fe0["cam4"] > 0.5 and r0.focal_estimated["cam4"]["poorly_determined"]
    assert max(fe1.values()) < 0.2 and rot1 < rot0
    tied = {k: v["tied_to_px"] for k, v in r1.focal_estimated.items() if v["tied_to_px"] is not None}
    assert list(tied) == ["cam4"]
    good = [k for k in T.cameras if k != "cam4"]   # the reference: the other views' focal lengths (untied run)
    f_good = [r0.focal_estimated[k]["focal_px"] for k in good]
    assert min(f_good) <= tied["cam4"] <= max(f_good)
    assert any(m.startswith("view cam4: its focal length, poorly determined") and "was tied" in m for m in said)
    assert r1.mean_error <= 1.1 * r0.mean_error + 0.3


def test_long_lens_unknown_focal_warns(truth2):
    with pytest.warns(MocapWarning, match="poorly determined"):
        r = calibrate(_views(truth2, focal=False), _model(truth2))
    assert r.focal_estimated["cam1"]["poorly_determined"]      # 17.9 m, ~10 deg FOV


# ------------------------------------------------------------------ bad input
def _edit(T, view, fn):
    vs = _views(T)
    for v in vs:
        if v.name == view:
            n, uv = v.landmarks
            v.landmarks = fn(list(n), np.array(uv))
    return vs


def test_bad_inputs_name_view_and_landmark(truth2):
    T, M = truth2, _model(truth2)
    with pytest.raises(MocapError, match="view cam3 has 4 landmarks"):
        calibrate(_edit(T, "cam3", lambda n, uv: (n[:4], uv[:4])), M)
    with pytest.raises(MocapError, match=r"view cam2: landmark \w+ has a non-finite pixel"):
        calibrate(_edit(T, "cam2", lambda n, uv: (n, np.where(np.arange(len(n))[:, None] == 3, np.nan, uv))), M)
    with pytest.raises(MocapError, match=r"view cam2: landmark \w+ at .* is outside the 720x576 image"):
        calibrate(_edit(T, "cam2", lambda n, uv: (n, uv + np.where(np.arange(len(n))[:, None] == 0, 900, 0))), M)
    with pytest.raises(MocapError, match=r"view cam4: landmark \w+ is given more than once"):
        calibrate(_edit(T, "cam4", lambda n, uv: (n + [n[0]], np.vstack([uv, uv[:1]]))), M)
    with pytest.raises(MocapError, match="view cam4: unknown landmark 'elbow_x'"):
        calibrate(_edit(T, "cam4", lambda n, uv: (n[:-1] + ["elbow_x"], uv)), M)


def test_single_view_landmark_skipped_with_warning(truth2):
    T = truth2
    vs = _views(T)
    only = [n for n in T.observations["cam1"][0] if sum(n in T.observations[k][0] for k in T.observations) > 1][0]
    for v in vs:
        if v.name != "cam1":
            n, uv = v.landmarks
            keep = [i for i, x in enumerate(n) if x != only]
            v.landmarks = ([n[i] for i in keep], uv[keep])
    with pytest.warns(MocapWarning, match=f"landmark {only} is marked in one view only"):
        r = calibrate(vs, _model(T))
    assert only not in r.points


def test_coplanar_view_and_non_convergence(truth2):
    T, M = truth2, _model(truth2)
    flat = {k: np.array([v[0], 0.0, v[2]]) for k, v in M.items()}     # a flat generic model
    with pytest.raises(MocapError, match="view cam1: the landmarks .* coplanar"):
        calibrate(_views(T), flat)
    rng = np.random.default_rng(0)
    scrambled = _views(T)
    for v in scrambled:
        n, uv = v.landmarks
        v.landmarks = (n, uv[rng.permutation(len(n))])               # clicks on the wrong landmarks
    with pytest.raises(MocapError, match="did not converge.*worst view cam"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MocapWarning)
            calibrate(scrambled, M, fail_px=10.0)


def test_setup1_refuses_parallel_rays(truth2):
    T = truth2
    c1 = T.cameras["cam1"]
    twin = c1.copy(t=c1.t + np.array([0.001, 0.0, 0.0]))            # 1 mm baseline at 18 m: parallel rays
    obs = T.observations["cam1"]
    vs = [View("a", obs, c1.size, camera=c1, fixed=True), View("b", obs, c1.size, camera=twin, fixed=True)]
    with pytest.raises(MocapError, match="could be triangulated"):
        calibrate(vs, _model(T))


def _weak_view(T, weak, keep=8):
    """Observations where view ``weak`` sees only ``keep`` landmarks, each also seen by one other view
    only (a side view of the demo: its pose can turn with the points it triangulates)."""
    obs = {k: (list(v[0]), np.asarray(v[1])) for k, v in T.observations.items()}
    n, uv = obs[weak]
    obs[weak] = (n[:keep], uv[:keep])
    for lm in n[:keep]:
        for k in [k for k in obs if k != weak and lm in obs[k][0]][1:]:
            i = obs[k][0].index(lm)
            obs[k] = (obs[k][0][:i] + obs[k][0][i + 1:], np.delete(obs[k][1], i, axis=0))
    return obs


def test_shape_prior_pins_a_weakly_observed_view():
    from types import SimpleNamespace

    T = make_truth(1.0, seed=1)
    T2 = SimpleNamespace(observations=_weak_view(T, "cam2"), cameras=T.cameras)
    kw = dict(subject_height_m=T.subject.height(), model_height_m=T.generic.height(), bundle=True)
    err = {}
    for sp in (None, 0.02):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MocapWarning)
            r = calibrate(_views(T2), _model(T), shape_prior_m=sp, **kw)
        names = list(r.points)
        s, Rs, Ts = similarity_fit(np.array([r.points[n] for n in names]), np.array([T.points[n] for n in names]))
        err[sp] = rotation_angle_deg(r.cameras["cam2"].R @ Rs.T, T.cameras["cam2"].R)
        assert any("loose prior" in m for m in r.warnings) == (sp is not None), r.warnings
    assert err[0.02] < 6.0 and err[0.02] < 0.5 * err[None], err


def test_single_view_trunk_landmarks_help_the_bundle_but_are_not_reconstructed():
    """Head/trunk landmarks marked in one view only (a camera ring: the navel seen from the front
    camera alone) join the bundle adjustment at the generic model's layout, with the shape prior:
    the report says so, and they are still not returned as reconstructed points."""
    from mocap_addon.calibrate import SHAPE_PRIOR_LANDMARKS
    from mocap_addon.camrigs import ring

    cams = ring(n=4, fov_deg=70.0, size=(720, 576), subject_height=1.8, seed=1)
    T = make_truth(1.5, seed=1, preset="big_man", cameras={c.name: c for c in cams})
    seen = {}
    for k, (names, _) in T.observations.items():
        for n in names:
            seen.setdefault(n, []).append(k)
    single = sorted(n for n, v in seen.items() if len(v) == 1 and n in SHAPE_PRIOR_LANDMARKS)
    assert single   # the ring leaves some trunk landmarks to one camera
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        r = calibrate(_views(T, focal=False), _model(T), subject_height_m=1.8, model_height_m=T.generic.height(),
                      bundle=True, focal_starts_deg=None)
    note = [w for w in r.warnings if "marked in one view only, helped place their cameras" in w]
    assert len(note) == 1 and all(n in note[0] for n in single)
    assert not set(single) & set(r.points)
