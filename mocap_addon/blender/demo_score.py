"""Scoring, overlays and the summary of ``batch.py demo`` (reads truth.json; the pipeline never does)."""
from __future__ import annotations

import os

import numpy as np

from ..camera import Camera
from ..evaluate import angle_errors, calibration_errors

ANGLES = ("shoulder_elevation", "shoulder_plane", "shoulder_rotation", "elbow_flexion", "forearm_twist")


def _cams(d: dict) -> dict:
    return {k: Camera.from_dict(v, name=k) for k, v in d.items()}


def score(build_rep: dict, track_rep: dict, truth: dict, out: str, paths: dict) -> dict:
    res = {}
    cal = build_rep.get("calibration", {})
    est_pts = {k: np.asarray(v) for k, v in (cal.get("points") or build_rep.get("points3d") or {}).items()}
    true_pts = {k: np.asarray(v) for k, v in truth["still"]["landmarks_3d"].items()}
    if est_pts and cal.get("cameras"):
        res["calibration"] = calibration_errors(est_pts, true_pts, _cams(cal["cameras"]), _cams(truth["cameras"]))
        res["calibration"]["mean_reprojection_px"] = cal.get("mean_error_px")
    views = (build_rep.get("refine") or {}).get("views") or {}
    fin = [v["error_final_px"] for v in views.values() if v.get("error_final_px") is not None]
    ini = [v["error_intermediate_px"] for v in views.values() if v.get("error_intermediate_px") is not None]
    if fin:
        res["silhouettes"] = {"mean_error_intermediate_px": float(np.mean(ini)) if ini else None,
                              "mean_error_final_px": float(np.mean(fin)), "worst_view_final_px": float(max(fin)),
                              "source": sorted({v.get("source") for v in views.values()})}
    tr = track_rep.get("tracking", {})
    frames = tr.get("frames", [])
    if frames:
        tf = truth["frames"]
        f0 = tf["frame_start"]
        idx = [fr["frame"] - f0 for fr in frames]
        res["tracking"] = {}
        series = {}
        for side in tr.get("arms", ["l", "r"]):
            est = {a: [fr["angles_deg"][side][a] for fr in frames] for a in ANGLES}
            true = {a: [tf["angles"][side][a][i] for i in idx] for a in ANGLES}
            res["tracking"][side] = angle_errors(est, true)
            series[side] = (est, true)
        res["tracking"]["seconds_per_frame"] = tr.get("seconds_per_frame")
        res["tracking"]["evaluations_per_frame"] = tr.get("evaluations_per_frame")
        res["plot"] = plot_angles(series, [fr["frame"] for fr in frames], os.path.join(out, "angles.png"))
    return res


def plot_angles(series: dict, frames, path):
    """Tracked vs true angles per arm as a PNG at ``path``; None when matplotlib is not installed
    (Blender's own Python has no matplotlib; the project's .venv does)."""
    try:
        import matplotlib
    except ImportError:
        return None

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sides = list(series)
    fig, axes = plt.subplots(len(ANGLES), len(sides), figsize=(6 * len(sides), 2.2 * len(ANGLES)), squeeze=False,
                             sharex=True)
    for j, side in enumerate(sides):
        est, true = series[side]
        for i, a in enumerate(ANGLES):
            ax = axes[i, j]
            ax.plot(frames, true[a], "k-", lw=1.5, label="truth")
            ax.plot(frames, est[a], "r.-", lw=1, ms=3, label="tracked")
            ax.set_ylabel(f"{a.replace('_', ' ')}\n(deg)", fontsize=8)
            if i == 0:
                ax.set_title(f"{'left' if side == 'l' else 'right'} arm")
                ax.legend(fontsize=7)
        axes[-1, j].set_xlabel("frame")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _fmt(x, unit="", nd=2):
    return "n/a" if x is None else f"{x:.{nd}f}{unit}"


def summary(score: dict, outputs: dict, times: dict) -> str:
    lines = ["", "Markerless Mocap demo — errors against the synthetic ground truth", "=" * 66]
    c = score.get("calibration")
    if c and "landmark_cm" in c:
        lines.append(f"calibration: reprojection {_fmt(c.get('mean_reprojection_px'), ' px')}, "
                     f"landmarks {_fmt(c['landmark_cm']['mean'], ' cm')} mean / {_fmt(c['landmark_cm']['max'], ' cm')} max")
        if "camera_rotation_deg" in c:
            lines.append(f"cameras: position {_fmt(c['camera_position_m']['mean'], ' m', 3)} mean / "
                         f"{_fmt(c['camera_position_m']['worst'], ' m', 3)} worst; rotation "
                         f"{_fmt(c['camera_rotation_deg']['mean'], ' deg')} mean / {_fmt(c['camera_rotation_deg']['worst'], ' deg')} worst")
    s = score.get("silhouettes")
    if s:
        lines.append(f"silhouettes ({'/'.join(map(str, s['source']))}): mean back-projection error "
                     f"{_fmt(s['mean_error_intermediate_px'], ' px')} intermediate -> {_fmt(s['mean_error_final_px'], ' px')} "
                     f"final (worst view {_fmt(s['worst_view_final_px'], ' px')})")
    t = score.get("tracking")
    if t:
        for side in ("l", "r"):
            if side in t:
                e = t[side]
                lines.append(f"{'left ' if side == 'l' else 'right'} arm: elbow {_fmt(e['elbow']['mean'], ' deg')}, "
                             f"shoulder swing {_fmt(e['shoulder_swing']['mean'], ' deg')}, "
                             f"forearm twist {_fmt(e['forearm_twist']['mean'], ' deg')} (mean over {e['frames']} frames; "
                             f"{'DIVERGED' if e['diverged'] else 'no divergence'})")
        lines.append(f"tracking speed: {_fmt(t.get('seconds_per_frame'), ' s/frame')}, "
                     f"{_fmt(t.get('evaluations_per_frame'), ' evaluations/frame', 0)}")
    lines.append("timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in times.items()))
    lines.append("outputs:")
    for k, v in outputs.items():
        lines.append(f"  {k:14s} {v}")
    if score.get("plot"):
        lines.append(f"  {'angle plot':14s} {score['plot']}")
    return "\n".join(lines)
