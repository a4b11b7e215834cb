"""Camera rigs with exact calibration for synthetic captures (engine, no bpy).

* :func:`thesis_layout` — the thesis's wide-baseline still setup (section 4.5, Tables 4.2/4.3): six
  cameras at 5.4–17.9 m from the subject, optical axes 37.7°–176.9° apart, 720×576 images, focal
  lengths such that the standing subject fills 60–80 % of the image height.
* :func:`ring` — N cameras on a circle with wide-angle lenses (≥ 30° field of view), the case where
  the focal length can be estimated from the clicks.
* :func:`video_cameras` — tracking cameras: the same physical cameras as some stills, with a uniform
  image downscale (``Camera.scaled``).

All cameras look at the subject's centre; engine convention (OpenCV, ``x_cam = R X + t``).
"""
from __future__ import annotations

import numpy as np

from .camera import Camera, look_at, make_K
from .errors import MocapError

THESIS_DISTANCES_M = (17.92, 7.92, 5.36, 7.89, 5.59, 6.16)
"""Table 4.2: distance of each camera to the centroid of the 3D model (metres)."""

THESIS_AXIS_ANGLES_DEG = np.array([
    [0.0, 89.6, 176.9, 137.2, 89.7, 37.74],
    [89.6, 0.0, 91.3, 133.2, 173.1, 124.08],
    [176.9, 91.3, 0.0, 41.97, 89.04, 142.46],
    [137.2, 133.2, 41.97, 0.0, 47.9, 101.31],
    [89.7, 173.1, 89.04, 47.9, 0.0, 57.45],
    [37.74, 124.08, 142.46, 101.31, 57.45, 0.0]])
"""Table 4.3: angles between the optical axes of the six cameras (setup 1), degrees."""

_FIT = {}


def _dirs(az, el):
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def thesis_directions():
    """(6, 3) unit directions subject -> camera whose pairwise angles fit Table 4.3 best.

    Least squares over azimuths and elevations (camera 1 at azimuth 0, in front of the subject: the
    figure faces -Y, so azimuth 0 is -Y here), elevations kept small and positive (cameras at or
    a little above the subject's centre).  Returns the directions and the RMS angle misfit (deg).
    """
    if "d" in _FIT:
        return _FIT["d"], _FIT["rms"]
    from scipy.optimize import least_squares

    A = np.radians(THESIS_AXIS_ANGLES_DEG)
    iu = np.triu_indices(6, 1)

    def resid(x):
        az = np.concatenate([[0.0], x[:5]])
        el = x[5:]
        d = _dirs(az, el)
        ang = np.arccos(np.clip(d @ d.T, -1, 1))
        return np.concatenate([np.degrees(ang[iu] - A[iu]), 0.3 * np.degrees(el - np.radians(4.0))])

    x0 = np.concatenate([np.radians([90, 180, 223, 270, 323]), np.radians([4.0] * 6)])
    r = least_squares(resid, x0)
    az = np.concatenate([[0.0], r.x[:5]])
    el = r.x[5:]
    d = _dirs(az - np.pi / 2, el)  # azimuth 0 -> -Y (in front of the figure)
    rms = float(np.sqrt(np.mean(r.fun[:15] ** 2)))
    _FIT.update(d=d, rms=rms)
    return d, rms


def _focal_for_fill(distance, subject_height, image_height, fill):
    return fill * image_height * distance / subject_height


def thesis_layout(size=(720, 576), subject_height=1.8, seed=0, center=None, fill=(0.6, 0.8),
                  jitter_deg=1.0, names=None) -> list:
    """The thesis's six-camera wide-baseline layout.

    Parameters
    ----------
    size : (w, h) image size of every camera (pixels).
    subject_height : float, metres (the subject is centred at half its height unless ``center``).
    seed : int — seeds the fill fraction per camera (uniform in ``fill``), +-``jitter_deg`` on each
        direction and +-3 % on the distances.
    center : (3,) look-at point (default ``(0, 0, subject_height / 2)``).
    fill : (lo, hi) fraction of the image height the standing subject fills.

    Returns
    -------
    list of 6 Camera named ``cam1`` … ``cam6`` (Table 4.2 order).
    """
    rng = np.random.default_rng(seed)
    d, _ = thesis_directions()
    c = np.array([0.0, 0.0, subject_height / 2.0]) if center is None else np.asarray(center, float)
    names = names or [f"cam{i + 1}" for i in range(6)]
    cams = []
    for i in range(6):
        di = d[i] + np.radians(jitter_deg) * rng.uniform(-1, 1, 3)
        di /= np.linalg.norm(di)
        dist = THESIS_DISTANCES_M[i] * (1 + rng.uniform(-0.03, 0.03))
        f = _focal_for_fill(dist, subject_height, size[1], rng.uniform(*fill))
        R, t = look_at(c + dist * di, c)
        cams.append(Camera(make_K(f, size), R, t, size=size, name=names[i]))
    return cams


def ring(n=8, fov_deg=60.0, size=(640, 480), distance=None, subject_height=1.8, height=None,
         center=None, fill=0.7, start_deg=0.0, seed=None) -> list:
    """N cameras evenly spaced on a horizontal circle around the subject, wide-angle lenses.

    Parameters
    ----------
    n : int (>= 2)
    fov_deg : float, horizontal field of view (>= 30 deg for focal-length estimation).
    size : (w, h) pixels.
    distance : float, metres from the centre (default: the subject fills ``fill`` of the height).
    height : camera height in metres (default the subject's centre height, 1.0 x centre).
    start_deg : azimuth of the first camera (0 = in front of the figure, -Y).
    seed : optional int — +-3 deg azimuth and +-3 % distance jitter.

    Returns
    -------
    list of n Camera named ``cam1`` … ``camN``.
    """
    if n < 2:
        raise MocapError(f"a camera ring needs at least 2 cameras, not {n}")
    w, h = size
    f = (w / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    c = np.array([0.0, 0.0, subject_height / 2.0]) if center is None else np.asarray(center, float)
    if distance is None:
        distance = f * subject_height / (fill * h)
    rng = np.random.default_rng(seed) if seed is not None else None
    cams = []
    for i in range(n):
        az = np.radians(start_deg + 360.0 * i / n) - np.pi / 2
        dist = distance
        if rng is not None:
            az += np.radians(rng.uniform(-3, 3))
            dist *= 1 + rng.uniform(-0.03, 0.03)
        pos = c + dist * np.array([np.cos(az), np.sin(az), 0.0])
        if height is not None:
            pos[2] = height
        R, t = look_at(pos, c)
        cams.append(Camera(make_K(f, size), R, t, size=size, name=f"cam{i + 1}"))
    return cams


def video_cameras(cams, names=None, scale=1.0) -> list:
    """Tracking cameras: copies of the named still cameras with the image scaled by ``scale``.

    Parameters
    ----------
    cams : list of Camera (stills).
    names : view names to film with (default the two nearest cameras whose axes are >= 45 deg apart).
    scale : video pixels per still pixel (uniform; K scales with it, see ``Camera.scaled``).

    Returns
    -------
    list of Camera (same names as the stills).
    """
    by = {c.name: c for c in cams}
    if names is None:
        order = sorted(cams, key=lambda c: np.linalg.norm(c.center[:2]))
        first = order[0]
        second = next((c for c in order[1:] if np.degrees(np.arccos(np.clip(first.axis @ c.axis, -1, 1))) >= 45),
                      order[1])
        names = [first.name, second.name]
    missing = [n for n in names if n not in by]
    if missing:
        raise MocapError(f"video camera(s) {missing} are not among the stills {list(by)}")
    return [by[n].scaled(scale) if scale != 1.0 else by[n].copy() for n in names]
