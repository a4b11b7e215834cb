"""POSIT (thesis 4.1.3) and the focal-length layer (4.1.2)."""
import warnings

import numpy as np
import pytest

from mocap_addon.camera import Camera, look_at, make_K, rotation_angle_deg
from mocap_addon.errors import MocapError, MocapWarning
from mocap_addon.posit import estimate_focal, estimate_focal_batch, posit, posit_batch, refine_pose
from mocap_addon.rig import load_sample_rig


@pytest.fixture(scope="module")
def landmarks():
    r = load_sample_rig()
    return r.landmark_positions()


def _cam(center, f=1200.0, size=(720, 576)):
    R, t = look_at(center, [0, 0, 0.9])
    return Camera(make_K(f, size), R, t, size)


def test_posit_exact_pose_noise_free(landmarks):
    for c in ([3, -6, 1.5], [-8, 2, 2.5], [0.5, 5, 1.0]):
        cam = _cam(c)
        R, t = posit(landmarks, cam.project(landmarks), cam.K)
        assert rotation_angle_deg(R, cam.R) < 1e-4
        assert np.allclose(t, cam.t, atol=1e-6)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-10) and np.linalg.det(R) > 0


def test_posit_matches_opencv_under_noise(landmarks):
    import cv2

    cam = _cam([3, -6, 1.5])
    rng = np.random.default_rng(0)
    uv = cam.project(landmarks) + rng.normal(0, 2.0, (len(landmarks), 2))
    R, t = posit(landmarks, uv, cam.K)
    ok, rv, tv = cv2.solvePnP(landmarks, uv, cam.K, None, flags=cv2.SOLVEPNP_SQPNP)
    rv, tv = cv2.solvePnPRefineLM(landmarks, uv, cam.K, None, rv, tv)     # the reprojection minimiser
    Rcv = cv2.Rodrigues(rv)[0]
    # plain POSIT is close to the optimum; polished it matches the library's minimiser
    assert rotation_angle_deg(R, cam.R) < 3.0
    m = np.ones((1, len(uv)), bool)
    R2, t2, _, _ = refine_pose(landmarks[None], uv[None], m, cam.K[None], R[None], t[None])
    assert rotation_angle_deg(R2[0], Rcv) < 0.01
    assert np.allclose(t2[0], tv.ravel(), atol=1e-3)


def test_posit_batch_masks_views(landmarks):
    cams = [_cam([3, -6, 1.5]), _cam([-5, -5, 2.0], f=900)]
    obj = np.stack([landmarks, landmarks])
    img = np.stack([c.project(landmarks) for c in cams])
    mask = np.ones((2, len(landmarks)), bool)
    mask[1, ::3] = False
    img[1, ~mask[1]] = 1e6           # garbage where masked must be ignored
    R, t, _ = posit_batch(obj, img, mask, np.stack([c.K for c in cams]))
    for j, c in enumerate(cams):
        assert rotation_angle_deg(R[j], c.R) < 1e-4


def test_coplanar_and_collinear_raise(landmarks):
    cam = _cam([3, -6, 1.5])
    flat = landmarks.copy()
    flat[:, 1] = 0.0
    with pytest.raises(MocapError, match="view cam7.*coplanar"):
        posit(flat, cam.project(flat), cam.K, view="cam7")
    line = np.outer(np.linspace(0, 1, 8), [0.1, 0.2, 1.0])
    with pytest.raises(MocapError, match="collinear"):
        posit(line, cam.project(line), cam.K, view="cam2")


def test_focal_search_wide_angle(landmarks):
    cam = _cam([1.5, -3, 1.5], f=500.0)          # 72 deg horizontal FOV
    rng = np.random.default_rng(1)
    uv = cam.project(landmarks) + rng.normal(0, 0.5, (len(landmarks), 2))
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapWarning)
        f, R, t, info = estimate_focal(landmarks, uv, cam.size)
    assert abs(f / 500.0 - 1) < 0.03
    assert not info["poorly_determined"]
    assert rotation_angle_deg(R, cam.R) < 1.0
    fb, _, _, _ = estimate_focal_batch(landmarks[None], uv[None], np.ones((1, len(uv)), bool), [cam.size])
    assert abs(fb[0] / 500.0 - 1) < 0.03


def test_focal_prior_and_long_lens_warning(landmarks):
    cam = _cam([4, -16, 1.5], f=6000.0)          # 7 deg FOV: perspective barely visible
    rng = np.random.default_rng(2)
    uv = cam.project(landmarks) + rng.normal(0, 1.0, (len(landmarks), 2))
    with pytest.warns(MocapWarning, match="poorly determined"):
        f, _, _, info = estimate_focal(landmarks, uv, cam.size)
    assert info["poorly_determined"]
    # a prior (e.g. EXIF focal_mm + sensor width) pins it
    f2, _, _, info2 = estimate_focal(landmarks, uv, cam.size, prior_mm=6000 / 720 * 36 * 1.01,
                                     sensor_width_mm=36.0)
    assert abs(f2 / 6000 - 1) < 0.03
    with pytest.raises(MocapError, match="sensor_width_mm"):
        estimate_focal(landmarks, uv, cam.size, prior_mm=50.0)
