"""Tracker bench (issue 8): accuracy and speed of simplex annealing, Nelder-Mead and CMA-ES.

Pipeline, all in one run::

    Cycles footage (bench/tracker_footage.py: textured subject, clutter, moving props, 2 of the
    thesis's 6 cameras)  ->  cameras from the calibration step (C's ``calibrate`` on noisy, visible-only
    landmark clicks on the 6 stills, registered to the model like build-model does; never the true
    cameras)  ->  pre-positioning on noisy first-frame clicks (never the true pose)  ->  tracking with
    the GPU renderer (``gpu_render.GPUPartRenderer``)  ->  errors against the true anatomical angles.

Errors (ARCHITECTURE.md section 5): elbow flexion; shoulder swing = angle between the true and the
tracked upper-arm direction; forearm twist on frames with elbow flexion >= 30 deg; divergence = a run
of more than 3 consecutive frames with any of those errors above 15 deg.

    .venv/bin/python bench/tracker.py                    # 120 frames 640x480, all methods, 2 + 1 views
    .venv/bin/python bench/tracker.py --frames 24 --methods nm --evals 40
    .venv/bin/python bench/tracker.py --methods sa --one-view none --seeds 0,1,2,3   # spread over seeds
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "bench")]

BARS = {"elbow": 2.0, "swing": 3.0, "twist": 6.0}


def calibrated_cameras(rig, stills, video_names, sigma=1.0, seed=0, log=print, with_stills=False):
    """Cameras from C's calibration on clicks of the stills, registered to the model frame.

    Returns (list of video Cameras in the model frame, dict of calibration figures), and with
    ``with_stills`` a third item: the calibrated still cameras (same order as ``stills``).
    """
    from mocap_addon.calib_truth import visible
    from mocap_addon.calibrate import View, calibrate, similarity_fit
    from mocap_addon.motions import still_pose
    from mocap_addon.prepose import landmark_positions
    from mocap_addon.skeleton import skin

    rng = np.random.default_rng(seed)
    pose = still_pose(rig)
    names = list(rig.landmarks)
    X = landmark_positions(rig, pose, names)
    verts = skin(rig, pose)
    vid = np.array([rig.landmarks[n] for n in names])
    views = []
    for c in stills:
        vis = visible(verts, rig.faces, c.center, X, skip_vertices=vid)
        uv = c.project(X) + rng.normal(0, sigma, (len(names), 2))
        lm = {n: uv[i] for i, n in enumerate(names) if vis[i] and c.in_image(uv[i:i + 1])[0]}
        views.append(View(name=c.name, landmarks=lm, size=c.size, focal_px=float(c.K[0, 0])))
    model = dict(zip(names, rig.landmark_positions(names)))
    res = calibrate(views, model, subject_height_m=rig.height(), bundle=True)  # as build-model does
    # register the model to the reconstruction (what build-model's warp does): similarity from the
    # reconstructed landmarks to the model's landmarks in its still pose
    common = [n for n in names if n in res.points]
    s, Rs, T = similarity_fit(np.array([res.points[n] for n in common]), X[[names.index(n) for n in common]])
    by = {c.name: c for c in stills}
    rot_err, pos_err = [], []

    def registered(n):
        c = res.cameras[n]
        R = c.R @ Rs.T
        return c.copy(R=R, t=s * c.t - R @ T, name=n)

    out = [registered(n) for n in video_names]
    for cam in out:
        n = cam.name
        tc = by[n]
        rot_err.append(np.degrees(np.arccos(np.clip((np.trace(tc.R.T @ cam.R) - 1) / 2, -1, 1))))
        pos_err.append(np.linalg.norm(tc.center - cam.center))
    info = {"mean_reprojection_px": res.mean_error, "video_cam_rot_err_deg": rot_err,
            "video_cam_pos_err_m": pos_err, "focal_err_pct": [100 * (c.K[0, 0] / by[c.name].K[0, 0] - 1) for c in out]}
    log(f"calibration: mean reprojection {res.mean_error:.2f} px; video cameras: rotation error "
        f"{', '.join(f'{e:.2f}' for e in rot_err)} deg, position error {', '.join(f'{1000 * e:.0f}' for e in pos_err)} mm")
    if with_stills:
        return out, info, [registered(c.name) for c in stills]
    return out, info


def stills_texture(rig, renderer, still_cams, fx, arms="lr", scale=1.0):
    """The anchor's still texture (``tracker.track(still_textures=...)``): the 6 Cycles stills of the
    subject in the capture stance, back-projected through the calibrated still cameras."""
    import cv2

    from mocap_addon.motions import still_pose
    from mocap_addon.skeleton import skin
    from mocap_addon.texture import still_textures
    from mocap_addon.tracker import arm_interest

    imgs = [cv2.cvtColor(cv2.imread(fx["still_images"][c.name]), cv2.COLOR_BGR2RGB) for c in still_cams]
    names = [c.name for c in renderer.cameras]
    owners = [names.index(c.name) if c.name in names else -1 for c in still_cams]
    V = skin(rig, still_pose(rig), rigid=renderer.rigid)
    return still_textures(still_cams, imgs, V, renderer.faces, rig.vertex_parts(), owners=owners,
                          interest=arm_interest(renderer.faces, rig.vertex_parts(), arms),
                          scales=[scale] * len(still_cams))


def first_frame_clicks(rig, cams, pose, sigma=1.0, seed=1):
    """Noisy, visible-only first-frame clicks of the arm and torso landmarks (video pixels)."""
    from mocap_addon.calib_truth import visible
    from mocap_addon.prepose import ARM_LANDMARKS, TORSO_LANDMARKS, landmark_positions
    from mocap_addon.skeleton import skin

    rng = np.random.default_rng(seed)
    names = [f"{b}_{s}" for s in "lr" for b in ARM_LANDMARKS] + list(TORSO_LANDMARKS)
    X = landmark_positions(rig, pose, names)
    verts = skin(rig, pose)
    vid = np.array([rig.landmarks[n] for n in names])
    out = {}
    for c in cams:
        vis = visible(verts, rig.faces, c.center, X, skip_vertices=vid)
        uv = c.project(X) + rng.normal(0, sigma, (len(names), 2))
        out[c.name] = {n: tuple(uv[i]) for i, n in enumerate(names) if vis[i]}
    return out


def arm_vectors(rig, pose, side):
    """(upper-arm direction, elbow flexion deg, forearm twist deg, shoulder rotation deg) from S's angle
    definitions."""
    from mocap_addon.angles import arm_angles
    from mocap_addon.skeleton import posed_joints

    a = arm_angles(rig, pose, side)
    h, _ = posed_joints(rig, pose)
    up = rig.role_bones(f"upper_arm_{side}")
    fo = rig.role_bones(f"forearm_{side}")
    u = h[fo[0]] - h[up[0]]
    return u / np.linalg.norm(u), a["elbow_flexion"], a["forearm_twist"], a["shoulder_rotation"]


def score(rig, true_poses, poses, sides):
    """Per-frame errors and the summary of one run."""
    rows = {}
    for s in sides:
        el, sw, tw, flex, rot = [], [], [], [], []
        angles = {"true_twist": [], "tracked_twist": [], "tracked_flexion": []}
        for P, Q in zip(true_poses, poses):
            ut, et, tt, rot_t = arm_vectors(rig, P, s)
            ue, ee, te, rot_e = arm_vectors(rig, Q, s)
            for k, x in zip(angles, (tt, te, ee)):
                angles[k].append(round(float(x), 1))
            rot.append(abs(rot_e - rot_t))
            el.append(abs(ee - et))
            sw.append(np.degrees(np.arccos(np.clip(ut @ ue, -1, 1))))
            tw.append(abs((te - tt + 180) % 360 - 180))
            flex.append(et)
        el, sw, tw, flex = map(np.array, (el, sw, tw, flex))
        obs = flex >= 30
        worst = np.maximum(np.maximum(el, sw), np.where(obs, tw, 0))
        bad = worst > 15
        run = longest = 0
        for b in bad:
            run = run + 1 if b else 0
            longest = max(longest, run)
        rows[s] = {"elbow": float(el.mean()), "swing": float(sw.mean()),
                   "twist": float(tw[obs].mean()) if obs.any() else float("nan"),
                   "elbow_max": float(el.max()), "swing_max": float(sw.max()),
                   "twist_max": float(tw[obs].max()) if obs.any() else float("nan"),
                   "longest_off_run": int(longest), "diverged": bool(longest > 3),
                   "first_off_frame": int(np.argmax(bad)) + 1 if bad.any() else None,
                   "per_frame_worst": np.round(worst, 1).tolist(),
                   "per_frame": {"elbow": np.round(el, 1).tolist(), "swing": np.round(sw, 1).tolist(),
                                 "twist": np.round(tw, 1).tolist(), "true_flexion": np.round(flex, 1).tolist(),
                                 "shoulder_rotation": np.round(rot, 1).tolist(), **angles}}
    return rows


class OracleTextures:
    """Diagnostic (``--oracle-textures``): a TextureLearner that learns every texture at the frame's TRUE
    pose instead of the tracked one, so a run shows what the search does with drift-free textures."""

    def __init__(self, learner, rig, truth, frames, rigid):
        from mocap_addon.skeleton import skin

        self.learner, self._skin = learner, lambda f: skin(rig, truth[frames.index(f)], rigid=rigid)

    def due(self, frame):
        return self.learner.due(frame)

    def update(self, frame, verts, images, force=False, depth=None):
        return self.learner.update(frame, self._skin(frame), images, force=force)  # CPU visibility at the truth

    def __getattr__(self, name):   # textures, faces, vertex_parts, ...: the wrapped learner's
        return getattr(self.learner, name)


def run_method(rig, cams, fx, pose0, method, evals, args, log=print, truth=None):
    import cv2

    from mocap_addon.anneal import AnnealOptions
    from mocap_addon.texture import TextureLearner
    from mocap_addon.progress import drive
    from mocap_addon.tracker import TrackOptions, track

    if args.scale != 1.0:   # track on downscaled frames (K scales with them)
        cams = [c.scaled(args.scale) for c in cams]
    from mocap_addon.blender.track_io import OCCLUSION_PENALTY

    penalty = OCCLUSION_PENALTY if args.penalty is None else args.penalty
    rigid = args.skinning == "rigid"
    from mocap_addon.blender.gpu_parallel import make_parallel

    renderer = make_parallel(rig, cams, workers=args.workers, log=log, rigid=rigid, occlusion_penalty=penalty,
                             lod_px=args.lod_px, occluder_px=args.occluder_px)
    learner = TextureLearner(cams, renderer.faces, rig.vertex_parts(), every=args.texture_every)
    stills = None
    if args.stills != "off":
        stills = stills_texture(rig, renderer, args.still_cams, fx, scale=args.scale)
    frames = [int(f) for f in fx["frames"][:args.frames]]
    if args.oracle_textures:
        learner = OracleTextures(learner, rig, truth, frames, rigid)

    def images():
        for f in frames:
            imgs = {}
            for c in cams:
                img = cv2.cvtColor(cv2.imread(fx["pattern"][c.name] % f), cv2.COLOR_BGR2RGB)
                if args.scale != 1.0:
                    img = cv2.resize(img, tuple(c.size), interpolation=cv2.INTER_AREA)
                imgs[c.name] = img
            yield f, imgs

    extra = dict(kv.split("=") for kv in args.sa.split(",")) if (method == "sa" and args.sa) else {}
    extra = {k: (int(v) if k in ("n_temps", "iters_per_temp") else float(v)) for k, v in extra.items()}
    opt = TrackOptions(search=AnnealOptions(method=method, max_evals=evals, seed=args.seed,
                                            speculative=args.speculative, **extra),
                       predict=not args.no_predict, torso_check_every=10, polish_evals=args.polish,
                       step_scale=args.step_scale, score_children=args.score_children,
                       twist_in_forearm=args.twist_in_forearm, scan=args.scan, background=args.background,
                       smooth=args.smooth, anchor=args.anchor, anchor_keyframes=args.anchor_keyframes,
                       region=args.region, edges=args.edges, forearm_edge_gain=args.forearm_edge_gain,
                       edge_visibility=args.edge_visibility, stills=args.stills, anchor_detail=args.anchor_detail,
                       alt_starts=args.alt_starts, cross_view=args.cross_view, skinning=args.skinning,
                       prior_velocity=args.prior_velocity, rescue=args.rescue)
    t0 = time.perf_counter()
    res = drive(track(renderer, rig, images(), pose0, opt, n_frames=len(frames), textures=learner, rigid=rigid,
                      still_textures=stills),
                (lambda p: log("  " + p.message)) if args.verbose else None)
    wall = time.perf_counter() - t0
    if hasattr(renderer, "close"):   # a ParallelPartRenderer's workers
        renderer.close()
    fr = res.frames
    n_ev = np.array([f.n_evals for f in fr])
    sec = np.array([f.seconds for f in fr])
    poses = np.array([f.pose for f in fr])
    return {"poses": poses, "evals_per_frame": float(n_ev.mean()), "s_per_frame": float(sec.mean()),
            "evals_per_s": float(n_ev.sum() / sec.sum()), "wall_s": wall, "warnings": res.warnings,
            "low_conf_frames": int(sum(any(f.low_confidence.values()) for f in fr)),
            "anchor_frames": [int(f) for f in res.anchor_frames],
            "rescued_frames": {s: [int(f.frame) for f in fr if s in f.rescued] for s in "lr"}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=120, help="frames tracked (from the first)")
    ap.add_argument("--sequence-frames", type=int, default=120,
                    help="length of the rendered motion: the same combined motion over more frames is slower "
                         "per frame (240 = half the speed)")
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--samples", type=int, default=6)
    ap.add_argument("--methods", default="sa,nm,cmaes")
    ap.add_argument("--views", default="cam2,cam6", help="the two tracking cameras of the thesis layout")
    ap.add_argument("--evals", default="sa:60,nm:60,cmaes:60", help="per-part budget, e.g. sa:60,nm:40")
    ap.add_argument("--click-seed", type=int, default=1,
                    help="noise draw of the simulated first-frame clicks that pre-position the start pose (another "
                         "draw tests a deterministic search, e.g. Nelder-Mead, from another start)")
    ap.add_argument("--one-view", default="best", help="method for the 1-view run ('best', a method, or 'none')")
    ap.add_argument("--texture-every", type=int, default=1)
    ap.add_argument("--only-one-view", action="store_true", help="skip the 2-view runs")
    ap.add_argument("--speculative", action="store_true")
    ap.add_argument("--score-children", action="store_true",
                    help="the upper-arm search also scores the forearm and hand (they show its twist)")
    ap.add_argument("--scan", action=argparse.BooleanOptionalAction, default=None,
                    help="coarse start grid before each forearm search (TrackOptions.scan; default the tracker's "
                         "DEFAULT_SCAN)")
    ap.add_argument("--twist-in-forearm", action=argparse.BooleanOptionalAction, default=None,
                    help="the forearm search re-searches the shoulder twist too (TrackOptions.twist_in_forearm; "
                         "default the tracker's DEFAULT_TWIST_IN_FOREARM)")
    ap.add_argument("--step-scale", type=float, default=1.0, help="multiplies the initial simplex steps")
    ap.add_argument("--polish", type=int, default=0, help="joint 5-DOF polish evaluations per arm and frame")
    ap.add_argument("--sa", default="t_scale=0.15,n_temps=2,iters_per_temp=8",
                    help="annealing schedule options, e.g. t_scale=0.15,n_temps=2,iters_per_temp=8")
    ap.add_argument("--penalty", type=float, default=None,
                    help="renderer occlusion penalty (intensity units for a fully hidden part; default "
                         "track_io.OCCLUSION_PENALTY, what the CLI and the operator use)")
    ap.add_argument("--scale", type=float, default=1.0, help="track on frames downscaled by this factor")
    ap.add_argument("--no-predict", action="store_true")
    ap.add_argument("--background", type=float, default=0.0,
                    help="background term weight (TrackOptions.background; 0 = off, the thesis's criterion)")
    ap.add_argument("--cross-view", type=float, default=None,
                    help="weight 0..1 of the cross-view term (TrackOptions.cross_view; default the tracker's "
                         "DEFAULT_CROSS_VIEW; 0 = off)")
    ap.add_argument("--smooth", type=float, default=None,
                    help="temporal prior weight (TrackOptions.smooth; default the tracker's DEFAULT_SMOOTH; 0 = off)")
    ap.add_argument("--prior-velocity", type=float, default=None,
                    help="fraction 0..1 of the predicted change at which the twists' temporal prior is centred "
                         "(TrackOptions.prior_velocity; default the tracker's DEFAULT_PRIOR_VELOCITY; 1 = the "
                         "prediction, the version before's)")
    ap.add_argument("--rescue", type=float, default=None,
                    help="rise of the whole-arm criterion over its recent median (intensity units) that triggers "
                         "the joint rescue search (TrackOptions.rescue; default the tracker's DEFAULT_RESCUE; 0 = off, "
                         "the version before's)")
    ap.add_argument("--anchor", type=float, default=None,
                    help="weight 0..1 of the anchor texture (first frame + keyframes) in the criterion "
                         "(TrackOptions.anchor; default "
                         "the tracker's DEFAULT_ANCHOR; 0 = off, the thesis's criterion)")
    ap.add_argument("--anchor-keyframes", type=int, default=None,
                    help="texture sets the anchor may hold (TrackOptions.anchor_keyframes; default the tracker's "
                         "DEFAULT_ANCHOR_KEYFRAMES; 1 = the first frame's only)")
    ap.add_argument("--region", type=float, default=None,
                    help="weight 0..1 of the region term (TrackOptions.region; default the tracker's DEFAULT_REGION; "
                         "0 = off)")
    ap.add_argument("--lod-px", type=float, default=None,
                    help="renderer mesh simplified to this RMS deviation in pixels (GPUPartRenderer lod_px)")
    ap.add_argument("--occluder-px", type=float, default=None,
                    help="moving occluders simplified to this RMS deviation in pixels (GPUPartRenderer occluder_px)")
    ap.add_argument("--edges", type=float, default=None,
                    help="weight of the edge term (TrackOptions.edges; default the tracker's DEFAULT_EDGES; 0 = off)")
    ap.add_argument("--forearm-edge-gain", type=float, default=None,
                    help="gain of the edge term in the forearm searches (TrackOptions.forearm_edge_gain; default "
                         "the tracker's DEFAULT_FOREARM_EDGE_GAIN; 1 = the same weight as the upper arm's)")
    ap.add_argument("--edge-visibility", action=argparse.BooleanOptionalAction, default=None,
                    help="weigh the edge term by the searched part's visible share (TrackOptions.edge_visibility; "
                         "default the tracker's)")
    ap.add_argument("--stills", default=None, choices=("fallback", "first", "off"),
                    help="how the anchor uses the capture stills' texture (TrackOptions.stills; default the "
                         "tracker's DEFAULT_STILLS; 'off' = keyframes and flat part colours only)")
    ap.add_argument("--anchor-detail", type=float, default=None,
                    help="weight 0..1 of the anchor's detail (high-pass) term (TrackOptions.anchor_detail; default "
                         "the tracker's DEFAULT_ANCHOR_DETAIL; 0 = off)")
    ap.add_argument("--alt-starts", default=None,
                    help="comma-separated fractions of the predicted change for the other starts scored before each "
                         "part search (TrackOptions.alt_starts; default the tracker's DEFAULT_ALT_STARTS; 'none' = off)")
    ap.add_argument("--skinning", choices=("linear", "rigid"), default=None,
                    help="the puppet's skinning in the renderer and texture learning (TrackOptions.skinning; "
                         "default the tracker's DEFAULT_SKINNING): linear blend or rigid (the thesis's)")
    ap.add_argument("--lbs", action="store_true", help="the same as --skinning linear (older command lines)")
    ap.add_argument("--oracle-textures", action="store_true",
                    help="diagnostic: learn the textures at the TRUE pose of each frame (drift-free appearance)")
    ap.add_argument("--true-cameras", action="store_true",
                    help="diagnostic: track through the true cameras instead of the calibrated ones")
    ap.add_argument("--workers", type=int, default=1,
                    help="processes sharing each criterion pass (gpu_parallel; 0 = one per CPU core, 1 = this one only)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", default="", help="comma-separated annealing seeds: each method runs once per seed and "
                    "the mean is printed (the tracker is chaotic; one seed can mislead)")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)
    log = lambda m: print(m, flush=True)  # noqa: E731
    from tracker_footage import footage
    from mocap_addon.prepose import prepose
    from mocap_addon.skeleton import identity_pose

    w, h = (int(x) for x in args.size.split("x"))
    import mocap_addon.tracker as T
    # options left unset take the tracker's defaults (what the CLI and the operator use)
    for opt, default in (("region", T.DEFAULT_REGION), ("anchor", T.DEFAULT_ANCHOR),
                         ("anchor_keyframes", T.DEFAULT_ANCHOR_KEYFRAMES), ("smooth", T.DEFAULT_SMOOTH),
                         ("prior_velocity", T.DEFAULT_PRIOR_VELOCITY), ("rescue", T.DEFAULT_RESCUE),
                         ("twist_in_forearm", T.DEFAULT_TWIST_IN_FOREARM), ("anchor_detail", T.DEFAULT_ANCHOR_DETAIL),
                         ("stills", T.DEFAULT_STILLS), ("alt_starts", T.DEFAULT_ALT_STARTS), ("edges", T.DEFAULT_EDGES),
                         ("forearm_edge_gain", T.DEFAULT_FOREARM_EDGE_GAIN), ("scan", T.DEFAULT_SCAN),
                         ("edge_visibility", T.DEFAULT_EDGE_VISIBILITY), ("cross_view", T.DEFAULT_CROSS_VIEW),
                         ("skinning", "linear" if args.lbs else T.DEFAULT_SKINNING)):
        if getattr(args, opt) is None:
            setattr(args, opt, default)
    if isinstance(args.alt_starts, str):
        args.alt_starts = () if args.alt_starts == "none" else tuple(float(w) for w in args.alt_starts.split(","))
    log(f"criterion: anchor texture weight {args.anchor}, background "
        f"term {args.background}, smooth prior {args.smooth} (centred at {args.prior_velocity} of the "
        f"predicted change), twist in forearm {args.twist_in_forearm}, "
        f"anchor keyframes {args.anchor_keyframes}, region term {args.region}, edge term {args.edges} "
        f"(x {args.forearm_edge_gain} in the forearm searches{', by visibility' if args.edge_visibility else ''}), "
        f"start scan {args.scan}, stills {args.stills}, cross-view term {args.cross_view}, "
        f"anchor detail {args.anchor_detail}, other starts {args.alt_starts}, skinning {args.skinning}, "
        f"rescue {args.rescue}")
    fx = footage(n_frames=args.sequence_frames, size=(w, h), samples=args.samples, log=log, need=args.frames,
                 views=tuple(args.views.split(",")))
    rig = fx["rig"]
    n = min(args.frames, len(fx["frames"]))
    args.frames = n
    truth = fx["poses"][:n]
    cams, cal, args.still_cams = calibrated_cameras(rig, fx["stills"], [c.name for c in fx["video"]], log=log,
                                                    with_stills=True)
    if args.true_cameras:  # diagnostic only: separates tracker error from calibration error
        log("DIAGNOSTIC: tracking through the TRUE video cameras (not the bar's configuration)")
        cams = list(fx["video"])
    if args.oracle_textures:
        log("DIAGNOSTIC: textures learned at the TRUE pose of each frame (not the bar's configuration)")
    budgets = dict(kv.split(":") for kv in args.evals.split(","))
    results = {}
    counts = [(len(first_frame_clicks(rig, [c], truth[0], seed=args.click_seed)[c.name]), i)
              for i, c in enumerate(cams)]
    solo = cams[max(counts)[1]]  # the 1-view run films with the view that sees most first-frame landmarks
    for nv in ((2, 1) if args.one_view != "none" else (2,)):
        if nv == 2 and args.only_one_view:
            continue
        use = cams if nv == 2 else [solo]
        clicks = first_frame_clicks(rig, use, truth[0], seed=args.click_seed)
        pre = prepose(rig, use, clicks, identity_pose(rig))
        s0 = score(rig, truth[:1], pre.pose[None], "lr")
        log(f"\n{nv} view(s) ({', '.join(c.name for c in use)}): pre-positioned start, rms {pre.rms_px:.2f} px; start error elbow "
            f"{s0['l']['elbow']:.1f}/{s0['r']['elbow']:.1f} deg, swing {s0['l']['swing']:.1f}/{s0['r']['swing']:.1f} deg (l/r)")
        if nv == 2:
            methods = args.methods.split(",")
        else:
            if args.one_view == "best" and results:
                ok = [m for m in results if results[m]["ok"]] or list(results)
                methods = [min(ok, key=lambda m: results[m]["s_per_frame"] if results[m]["ok"] else
                               results[m]["err_sum"])]
            else:
                methods = [args.one_view if args.one_view != "best" else "sa"]
        for m in methods:
            ev = int(budgets.get(m, 60))
            seeds = [int(x) for x in args.seeds.split(",")] if args.seeds else [args.seed]
            runs = []
            for seed in seeds:
                args.seed = seed
                r = run_method(rig, use, fx, pre.pose, m, ev, args, log, truth)
                sc = score(rig, truth, r["poses"], "lr")
                ok = all(sc[s][k] <= BARS[k] for s in sc for k in BARS) and not any(sc[s]["diverged"] for s in sc)
                r.update(score=sc, ok=ok, err_sum=sum(sc[s][k] for s in sc for k in BARS), seed=seed)
                runs.append(r)
                log(f"  {m:6s} {ev:4d} evals/part{f' seed {seed}' if len(seeds) > 1 else ''}: "
                    f"{r['evals_per_frame']:6.0f} evals/frame, {r['evals_per_s']:5.0f} evals/s, "
                    f"{r['s_per_frame']:5.2f} s/frame | " + " | ".join(
                        f"{s}: elbow {sc[s]['elbow']:.2f} swing {sc[s]['swing']:.2f} twist {sc[s]['twist']:.2f} "
                        f"(max {sc[s]['elbow_max']:.1f}/{sc[s]['swing_max']:.1f}/{sc[s]['twist_max']:.1f}, "
                        f"off-run {sc[s]['longest_off_run']})" for s in sc) + f" | bars {'MET' if ok else 'not met'}"
                    + f" | rescued frames l {len(r['rescued_frames']['l'])} r {len(r['rescued_frames']['r'])}")
            if len(runs) > 1:  # the tracker is chaotic: one seed's figures can mislead
                log(f"  {m:6s} mean over seeds {args.seeds}: " + " | ".join(
                    f"{s}: " + " ".join(f"{k} {np.mean([q['score'][s][k] for q in runs]):.2f}"
                                        f" (range {min(q['score'][s][k] for q in runs):.1f}-"
                                        f"{max(q['score'][s][k] for q in runs):.1f})" for k in BARS)
                    for s in "lr") + f" | diverged in {sum(any(q['score'][s]['diverged'] for s in 'lr') for q in runs)}"
                    f" of {len(runs)} runs")
            r = runs[0]
            key = m if nv == 2 else f"{m}_1view"
            results[key] = r
            if len(runs) > 1:
                results[key]["seed_runs"] = [{k: v for k, v in q.items() if k != "poses"} for q in runs]
    log(f"\nbars: mean elbow <= {BARS['elbow']} deg, swing <= {BARS['swing']} deg, twist <= {BARS['twist']} deg "
        f"(elbow >= 30 deg), no > 3-frame run above 15 deg; thesis: ~1600 evals and 8-10 s per frame")
    if "sa" in results:
        for m, r in results.items():
            if m != "sa" and not m.endswith("1view"):
                log(f"  {m} vs sa: {results['sa']['s_per_frame'] / max(r['s_per_frame'], 1e-9):.2f}x faster per frame, "
                    f"{r['evals_per_frame'] / max(results['sa']['evals_per_frame'], 1e-9):.2f}x the evaluations")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"calibration": cal, "frames": n, "size": [w, h], "click_seed": args.click_seed,
                       "skinning": args.skinning,
                       "runs": {k: {kk: vv for kk, vv in v.items() if kk != "poses"} for k, v in results.items()}},
                      f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
