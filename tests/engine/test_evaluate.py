"""Scoring helpers used by the demo and benches (closed-form cases)."""
import numpy as np

from mocap_addon.camera import Camera, look_at, make_K
from mocap_addon.evaluate import angle_errors, calibration_errors, swing_direction


def _cam(center, name):
    R, t = look_at(center, [0, 0, 1.0])
    return Camera(make_K(800, (640, 480)), R, t, (640, 480), name=name)


def test_calibration_errors_invariant_to_a_similarity():
    rng = np.random.default_rng(0)
    pts = {f"p{i}": rng.normal(size=3) for i in range(10)}
    cams = {"a": _cam([5, 0, 1.5], "a"), "b": _cam([0, -6, 2.0], "b")}
    # the estimate lives in another frame: X' = s Q X + T  (cameras transformed consistently)
    s, ang, T = 0.7, 0.4, np.array([1.0, -2.0, 0.5])
    Q = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    est_pts = {k: s * Q @ v + T for k, v in pts.items()}
    est_cams = {}
    for k, c in cams.items():
        C = s * Q @ c.center + T
        R = c.R @ Q.T
        est_cams[k] = Camera(c.K, R, -R @ C, c.size, name=k)
    e = calibration_errors(est_pts, pts, est_cams, cams)
    assert abs(e["scale"] - 1 / s) < 1e-9
    assert e["landmark_cm"]["max"] < 1e-6
    assert e["camera_position_m"]["worst"] < 1e-6 and e["camera_rotation_deg"]["worst"] < 1e-5
    # a 2 cm error on one point shows up
    est_pts["p3"] = est_pts["p3"] + s * np.array([0.02, 0, 0])
    assert 1.0 < calibration_errors(est_pts, pts, est_cams, cams)["landmark_cm"]["max"] < 2.1


def test_angle_errors_closed_form_and_divergence():
    F = 10
    true = {"elbow_flexion": np.full(F, 90.0), "shoulder_elevation": np.full(F, 30.0),
            "shoulder_plane": np.zeros(F), "shoulder_rotation": np.zeros(F), "forearm_twist": np.full(F, 170.0)}
    est = {k: v.copy() for k, v in true.items()}
    est["elbow_flexion"] += 2.0
    est["shoulder_elevation"] += 3.0          # swing error = 3 deg (same plane)
    est["forearm_twist"] = np.full(F, -170.0)  # wraps: 20 deg
    e = angle_errors(est, true)
    assert abs(e["elbow"]["mean"] - 2.0) < 1e-9
    assert abs(e["shoulder_swing"]["mean"] - 3.0) < 1e-6
    assert abs(e["forearm_twist"]["mean"] - 20.0) < 1e-9
    assert e["diverged"]                       # twist 20 deg off for 10 frames
    est["forearm_twist"] = true["forearm_twist"].copy()
    est["forearm_twist"][2:5] += 30            # 3 frames only: not a divergence
    assert not angle_errors(est, true)["diverged"]
    # twist is scored only where the elbow is bent enough to see it
    true["elbow_flexion"][:] = 10.0
    est["elbow_flexion"][:] = 12.0
    assert angle_errors(est, true)["twist_frames"] == 0


def test_swing_direction_is_unit_and_hangs_down_at_zero():
    d = swing_direction(np.array([0.0, 90.0]), np.array([0.0, 0.0]))
    assert np.allclose(d[0], [0, 0, -1]) and np.allclose(np.linalg.norm(d, axis=1), 1)
