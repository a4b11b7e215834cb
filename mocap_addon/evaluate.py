"""Scoring results against ground truth (ARCHITECTURE.md section 10), for the demo and benches.

Never used by the pipeline itself. Alignment is a 7-DOF similarity on the 3D landmarks; camera
errors are reported as mean and worst camera; joint angles use the section 5 definitions.
"""
from __future__ import annotations

import numpy as np

from .calibrate import similarity_fit
from .camera import rotation_angle_deg


def calibration_errors(est_points: dict, true_points: dict, est_cams: dict, true_cams: dict) -> dict:
    """Landmark and camera errors after aligning the estimate onto the truth.

    Parameters
    ----------
    est_points, true_points : dict name -> (3,) metres (only common names are used).
    est_cams, true_cams : dict view -> Camera.

    Returns
    -------
    dict with ``scale`` (the fitted similarity scale), ``landmark_cm`` (mean, max),
    ``camera_position_m`` / ``camera_rotation_deg`` (mean, worst) and per-view values.
    """
    names = sorted(set(est_points) & set(true_points))
    if len(names) < 3:
        return {"error": "fewer than 3 common landmarks"}
    X = np.array([est_points[n] for n in names], float)
    Y = np.array([true_points[n] for n in names], float)
    s, R, T = similarity_fit(X, Y)
    d = np.linalg.norm(s * X @ R.T + T - Y, axis=1) * 100
    out = {"scale": s, "landmark_cm": {"mean": float(d.mean()), "max": float(d.max())},
           "landmark_cm_by_name": dict(zip(names, np.round(d, 3).tolist()))}
    pos, rot = {}, {}
    for v in sorted(set(est_cams) & set(true_cams)):
        e, g = est_cams[v], true_cams[v]
        c = s * R @ e.center + T
        pos[v] = float(np.linalg.norm(c - g.center))
        rot[v] = rotation_angle_deg(e.R @ R.T, g.R)
    if pos:
        out["camera_position_m"] = {"mean": float(np.mean(list(pos.values()))), "worst": float(max(pos.values())),
                                    "by_view": pos}
        out["camera_rotation_deg"] = {"mean": float(np.mean(list(rot.values()))), "worst": float(max(rot.values())),
                                      "by_view": rot}
    focal = {v: abs(est_cams[v].focal / true_cams[v].focal - 1) * 100 for v in pos}
    if focal:
        out["focal_error_pct"] = {"mean": float(np.mean(list(focal.values()))), "worst": float(max(focal.values()))}
    return out


def swing_direction(elevation_deg, plane_deg):
    """(…, 3) unit upper-arm direction from swing angles (elevation from hanging, plane azimuth)."""
    e, p = np.radians(elevation_deg), np.radians(plane_deg)
    return np.stack([np.sin(e) * np.cos(p), np.sin(e) * np.sin(p), -np.cos(e)], axis=-1)


def angle_errors(est: dict, true: dict, min_flexion_for_twist=30.0, diverge_deg=15.0, diverge_frames=3) -> dict:
    """Per-arm tracking errors from per-frame anatomical angles.

    Parameters
    ----------
    est, true : dict angle name -> (F,) degrees for one arm (``elbow_flexion``, ``shoulder_elevation``,
        ``shoulder_plane``, ``shoulder_rotation``, ``forearm_twist``), the same frames.

    Returns
    -------
    dict of mean/max errors in degrees: ``elbow``, ``shoulder_swing`` (geodesic angle between
    upper-arm directions), ``shoulder_rotation``, ``forearm_twist`` (frames with true elbow flexion
    >= ``min_flexion_for_twist``), and ``diverged`` (True if some angle error stayed above
    ``diverge_deg`` for more than ``diverge_frames`` consecutive frames).
    """
    g = {k: np.asarray(v, float) for k, v in true.items()}
    e = {k: np.asarray(v, float) for k, v in est.items()}
    wrap = lambda a: (a + 180.0) % 360.0 - 180.0  # noqa: E731
    elbow = np.abs(e["elbow_flexion"] - g["elbow_flexion"])
    ue = swing_direction(e["shoulder_elevation"], e["shoulder_plane"])
    ug = swing_direction(g["shoulder_elevation"], g["shoulder_plane"])
    swing = np.degrees(np.arccos(np.clip(np.sum(ue * ug, axis=-1), -1, 1)))
    rot = np.abs(wrap(e["shoulder_rotation"] - g["shoulder_rotation"]))
    twist = np.abs(wrap(e["forearm_twist"] - g["forearm_twist"]))
    obs = g["elbow_flexion"] >= min_flexion_for_twist
    worst = np.maximum.reduce([elbow, swing, np.where(obs, twist, 0.0)])
    run, longest = 0, 0
    for bad in worst > diverge_deg:
        run = run + 1 if bad else 0
        longest = max(longest, run)

    def stat(x):
        return {"mean": float(np.mean(x)) if len(x) else None, "max": float(np.max(x)) if len(x) else None}

    return {"elbow": stat(elbow), "shoulder_swing": stat(swing), "shoulder_rotation": stat(rot),
            "forearm_twist": stat(twist[obs]), "twist_frames": int(obs.sum()), "frames": int(len(elbow)),
            "longest_run_over_deg": longest, "diverged": bool(longest > diverge_frames)}
