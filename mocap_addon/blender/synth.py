"""Synthetic captures with known answers: Cycles renders + ``capture.json`` / ``take.json`` /
``truth.json`` (ARCHITECTURE.md section 6, issue #3).

``generate(out_dir, ...)`` builds a subject of a different shape and size from the sample rig
(:mod:`mocap_addon.subject`), poses it, places the thesis's six still cameras (or a wide-angle ring,
:mod:`mocap_addon.camrigs`), renders stills with Cycles (textured body, lights, cluttered background),
renders a tracking sequence from two of the still cameras while the arms move through motions with
known anatomical angles (:mod:`mocap_addon.motions`), and writes

``DIR/capture.json``        stills, masks and visible (optionally noisy) landmark clicks per view
``DIR/take.json``           frame sequences ``camN/frame_%04d.png`` + first-frame landmark clicks
``DIR/truth.json``          cameras (section 6 format, keyed by view name), exact 2D/3D landmarks,
                            joint positions, per-frame joint angles; never read by the pipeline
``DIR/truth_mesh.npz``      subject rest mesh, posed still mesh, per-frame meshes and joints
``DIR/generic.blend``       a scene with the generic sample rig, for ``build-model --scene``
``DIR/synth_scene.blend``   the render scene itself (subject, cameras, keyframes), for inspection

Masks are exact: a second Cycles pass point-samples every pixel centre (filter width ~0, one sample)
with everything but the subject as holdout, so mask = "the subject is the first surface hit through
the pixel centre".  Landmarks are given only where visible: a ray from the camera centre to the
landmark vertex of the evaluated (deformed) mesh must hit the subject within 1 cm of it.

Outputs are cached: ``DIR/synth_params.json`` holds a hash of every parameter; a second call with the
same parameters returns at once.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np

from .. import camrigs, motions
from ..camera import Camera, undistort_pixels
from ..errors import MocapError
from ..rig import load_sample_rig
from ..subject import PRESETS, make_subject

VERSION = 4
"""Bump when the outputs for the same parameters change (invalidates caches)."""

DEFAULT_STILLS = dict(size=(720, 576), layout="thesis", n=8, fov_deg=60.0)
DEFAULT_VIDEO = dict(views=2, frames=120, scale=None, size=None, names=None, fps=25.0, motion="combined", bvh=None,
                     samples=3, bounces=1, masks=False)


def _log(msg):
    print(f"[synth] {msg}", file=sys.stderr, flush=True)


def _params(preset, seed, stills, video, samples, noise_px, dist, clothing_offset_m, still_angles, include_focal):
    st = dict(DEFAULT_STILLS, **(stills or {}))
    st["size"] = [int(x) for x in st["size"]]
    vd = None
    if video:
        vd = dict(DEFAULT_VIDEO, **(video if isinstance(video, dict) else {}))
        if vd["size"] is not None:
            vd["size"] = [int(x) for x in vd["size"]]
            vd["scale"] = vd["size"][0] / st["size"][0]
        elif vd["scale"] is None:  # tracking resolution: 640 px wide (never upscaled)
            vd["scale"] = min(1.0, 640.0 / st["size"][0])
        if vd["bvh"]:
            b = os.path.abspath(vd["bvh"])
            if not os.path.isfile(b):
                raise MocapError(f"video.bvh: no such file {b}")
            vd["bvh"] = b
            vd["bvh_size"] = os.path.getsize(b)
    return dict(version=VERSION, preset=preset, seed=int(seed), stills=st, video=vd, samples=int(samples),
                noise_px=float(noise_px), dist=None if dist is None else [float(x) for x in dist],
                clothing_offset_m=float(clothing_offset_m), still_angles=still_angles,
                include_focal=bool(include_focal))


def _hash(p):
    return hashlib.sha1(json.dumps(p, sort_keys=True, default=str).encode()).hexdigest()[:16]


def output_paths(out_dir, with_video=True) -> dict:
    """Paths :func:`generate` writes (``take`` only with a video)."""
    d = os.path.abspath(out_dir)
    p = dict(dir=d, capture=os.path.join(d, "capture.json"), truth=os.path.join(d, "truth.json"),
             mesh=os.path.join(d, "truth_mesh.npz"), generic_blend=os.path.join(d, "generic.blend"),
             scene_blend=os.path.join(d, "synth_scene.blend"), params=os.path.join(d, "synth_params.json"))
    if with_video:
        p["take"] = os.path.join(d, "take.json")
    return p


def generate(out_dir, preset="big_man", seed=0, stills=None, video=None, samples=12, noise_px=0.0, dist=None,
             cache=True, clothing_offset_m=0.0, still_angles=None, include_focal=True, save_blend=True,
             threads=None) -> dict:
    """Render a synthetic capture/take pair with its ground truth.

    Parameters
    ----------
    out_dir : str, output folder (created).
    preset : subject preset (:data:`mocap_addon.subject.PRESETS`: "big_man", "small_man", ...).
    seed : int, seeds the subject variation, cameras, appearance, clutter and click noise.
    stills : dict, ``size=(w, h)`` (default 720x576), ``layout="thesis"`` (6 cameras, Tables
        4.2/4.3) or ``"ring"`` (``n`` cameras, ``fov_deg`` horizontal field of view).
    video : dict or None/False (no take), ``views`` (2: the two nearest still cameras >= 45 deg
        apart, or ``names``), ``frames`` (120), ``scale`` (video px per still px; default 640 px
        wide, never upscaled) or ``size``,
        ``fps`` (25), ``motion`` (a :data:`mocap_addon.motions.MOTIONS` key, default "combined") or
        ``bvh`` (a .bvh clip retargeted to the arms, at most ``frames`` frames of it), ``samples``
        (Cycles samples per video frame, default 3, denoised), ``bounces`` (default 1) and ``masks``
        (also exact per-frame masks ``camN/mask_%04d.png``, default False).
    samples : Cycles samples per pixel of the stills (denoised with OpenImageDenoise when available).
    noise_px : Gaussian click noise sigma (px per axis) added to the landmarks in the job files
        (truth.json keeps the exact ones).
    dist : OpenCV ``[k1, k2, p1, p2, k3]`` lens distortion applied to every image (None: pinhole).
    cache : reuse ``out_dir`` when it holds outputs of the same parameters.
    clothing_offset_m, still_angles : subject options (clothing layer; arm angles of the still pose,
        ``{angle: deg}`` or ``{"l": {...}, "r": {...}}``; default :func:`mocap_addon.motions.still_pose`).
    include_focal : write ``focal_px`` per view into capture.json (else the pipeline estimates it).
    threads : Cycles CPU threads (default: all).

    Returns
    -------
    dict of absolute paths (see :func:`output_paths`) plus ``"cached": bool``.
    """
    params = _params(preset, seed, stills, video, samples, noise_px, dist, clothing_offset_m, still_angles,
                     include_focal)
    key = _hash(params)
    paths = output_paths(out_dir, with_video=bool(params["video"]))
    if cache and os.path.exists(paths["params"]):
        try:
            with open(paths["params"]) as fh:
                old = json.load(fh)
            if old.get("hash") == key and all(os.path.exists(p) for k, p in paths.items()
                                              if k not in ("dir", "scene_blend", "generic_blend") or save_blend):
                return dict(paths, cached=True)
        except (OSError, ValueError):
            pass
    if preset not in PRESETS:
        raise MocapError(f"unknown subject preset {preset!r}; choose one of {sorted(PRESETS)}")
    os.makedirs(paths["dir"], exist_ok=True)
    if os.path.exists(paths["params"]):
        os.remove(paths["params"])
    t0 = time.time()
    from . import synth_render

    timings = synth_render.render_all(paths, params, _log, threads=threads, save_blend=save_blend)
    with open(paths["params"], "w") as fh:
        json.dump(dict(hash=key, params=params, timings=timings, seconds=round(time.time() - t0, 2)), fh, indent=1)
    return dict(paths, cached=False, timings=timings)


def engine_setup(params):
    """Engine side of a synthetic capture: subject, cameras, still pose, motion (no bpy).

    Returns
    -------
    dict with ``generic`` (Rig), ``subject`` (Rig), ``info``, ``cams`` (list of Camera),
    ``vcams`` (list of Camera or []), ``still_pose`` (B, 3, 3), ``motion`` (Motion or None).
    """
    generic = load_sample_rig()
    subject, info = make_subject(generic, params["preset"], seed=params["seed"],
                                 clothing_offset_m=params["clothing_offset_m"])
    st = params["stills"]
    H = subject.height()
    if st["layout"] == "thesis":
        cams = camrigs.thesis_layout(size=tuple(st["size"]), subject_height=H, seed=params["seed"])
    elif st["layout"] == "ring":
        cams = camrigs.ring(int(st["n"]), fov_deg=float(st["fov_deg"]), size=tuple(st["size"]), subject_height=H,
                            seed=params["seed"])
    else:
        raise MocapError(f"unknown still camera layout {st['layout']!r}; use 'thesis' or 'ring'")
    if params["dist"] is not None:
        cams = [c.copy(dist=np.asarray(params["dist"], float)) for c in cams]
    still = motions.still_pose(subject, params["still_angles"])
    vcams, motion = [], None
    vd = params["video"]
    if vd:
        names = vd["names"]
        if names is None and int(vd["views"]) != 2:
            order = sorted(cams, key=lambda c: np.linalg.norm(c.center[:2]))
            names = [c.name for c in order[:int(vd["views"])]]
        vcams = camrigs.video_cameras(cams, names=names, scale=float(vd["scale"]))
        if vd.get("bvh"):
            from .synth_bvh import bvh_motion

            motion = bvh_motion(vd["bvh"], subject, max_frames=int(vd["frames"]))
        else:
            motion = motions.make_motion(subject, vd["motion"], frames=int(vd["frames"]))
    return dict(generic=generic, subject=subject, info=info, cams=cams, vcams=vcams, still_pose=still, motion=motion)


def add_click_noise(landmarks: dict, sigma, rng) -> dict:
    """``{name: [u, v]}`` + Gaussian noise (sigma px per axis), names in sorted order for determinism."""
    if not sigma:
        return {k: [float(v[0]), float(v[1])] for k, v in landmarks.items()}
    out = {}
    for k in sorted(landmarks):
        n = rng.normal(0.0, sigma, 2)
        out[k] = [float(landmarks[k][0] + n[0]), float(landmarks[k][1] + n[1])]
    return out


def distortion_maps(cam: Camera):
    """cv2.remap maps that turn an ideal-pinhole render into the distorted image of ``cam``.

    Returns
    -------
    map_x, map_y : (h, w) float32 ideal-image coordinates sampled by each distorted pixel.
    """
    w, h = cam.size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    ideal = undistort_pixels(np.stack([u.ravel(), v.ravel()], 1), cam.K, cam.dist)
    return ideal[:, 0].reshape(h, w).astype(np.float32), ideal[:, 1].reshape(h, w).astype(np.float32)


def joints_dict(rig, heads, tails) -> dict:
    return {b: {"head": np.round(heads[i], 7).tolist(), "tail": np.round(tails[i], 7).tolist()}
            for i, b in enumerate(rig.bone_names)}


# ---------------------------------------------------------------------- CLI
def _size(s):
    try:
        w, h = s.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 720x576, not {s!r}") from None


def build_parser():
    ap = argparse.ArgumentParser(prog="batch.py synth", description="Render a synthetic capture/take pair "
                                 "with known ground truth (truth.json beside them).")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--preset", default="big_man", choices=sorted(PRESETS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=_size, default=(720, 576), help="still size WxH (default 720x576)")
    ap.add_argument("--layout", default="thesis", choices=("thesis", "ring"))
    ap.add_argument("--ring-cameras", type=int, default=8)
    ap.add_argument("--fov", type=float, default=60.0, help="ring cameras' horizontal field of view (deg)")
    ap.add_argument("--frames", type=int, default=120, help="video frames (0: no take)")
    ap.add_argument("--views", type=int, default=2, help="video views")
    ap.add_argument("--video-scale", type=float, default=None,
                    help="video pixels per still pixel (default: 640 px wide, never upscaled)")
    ap.add_argument("--motion", default="combined", choices=sorted(motions.MOTIONS))
    ap.add_argument("--bvh", help="drive the arms with this BVH clip instead of --motion")
    ap.add_argument("--noise", type=float, default=0.0, help="click noise sigma, px per axis")
    ap.add_argument("--samples", type=int, default=12, help="Cycles samples per still pixel")
    ap.add_argument("--video-samples", type=int, default=3, help="Cycles samples per video pixel")
    ap.add_argument("--clothing", type=float, default=0.0, help="clothing offset (m)")
    ap.add_argument("--no-focal", action="store_true", help="leave focal lengths out of capture.json")
    ap.add_argument("--no-cache", action="store_true")
    return ap


def cli_main(args) -> int:
    """``batch.py synth ...``: returns the exit code (0 ok, 2 bad input, 1 internal failure)."""
    try:
        a = build_parser().parse_args(list(args))
    except SystemExit as e:
        return 0 if e.code == 0 else 2
    try:
        video = None
        if a.frames > 0:
            video = dict(views=a.views, frames=a.frames, scale=a.video_scale, motion=a.motion, bvh=a.bvh,
                         samples=a.video_samples)
        paths = generate(a.out, preset=a.preset, seed=a.seed, samples=a.samples, noise_px=a.noise,
                         stills=dict(size=a.size, layout=a.layout, n=a.ring_cameras, fov_deg=a.fov), video=video,
                         clothing_offset_m=a.clothing, include_focal=not a.no_focal, cache=not a.no_cache)
        _log(("reused " if paths.get("cached") else "wrote ") + paths["dir"])
        return 0
    except MocapError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Exception:  # noqa: BLE001 - the CLI reports, never raises
        import traceback

        traceback.print_exc()
        return 1
