"""The batch commands, composed from the bridge functions the operators use too.

Every command returns an exit code and writes a report (``--report`` or ``report.json`` beside
``--out``). Bad input raises :class:`~mocap_addon.errors.MocapError` (exit code 2 in ``batch.main``).
"""
from __future__ import annotations

import dataclasses
import os

import bpy

from ..errors import MocapError
from .output import save_blend_atomic, write_json_atomic


# ---------------------------------------------------------------------------- helpers
def open_scene(path):
    """Open ``path`` (a .blend) when given (the bpy module); under ``blender -b`` it is already open."""
    if not path:
        return
    if not os.path.isfile(path):
        raise MocapError(f"--scene: file not found: {path}")
    try:
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(path))
    except RuntimeError as err:  # not a .blend, truncated, newer format: bad input, not a crash
        msg = str(err).strip().removeprefix("Error: ").splitlines()[0]
        raise MocapError(f"--scene {path}: cannot open it as a .blend ({msg})") from None


def report_path(args, default_name="report.json"):
    if getattr(args, "report", None):
        return os.path.abspath(args.report)
    out = os.path.abspath(args.out)
    folder = out if os.path.isdir(out) or not os.path.splitext(out)[1] else os.path.dirname(out)
    return os.path.join(folder, default_name)


def check_out_path(path, exts):
    ext = os.path.splitext(path)[1].lower()
    if ext not in exts:
        raise MocapError(f"--out {path}: expected a {' or '.join(exts)} file")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        os.makedirs(folder, exist_ok=True)


# ---------------------------------------------------------------------------- commands
def run_command(args, progress):
    cmd = args.command
    if cmd == "build-model":
        return cmd_build_model(args, progress)
    if cmd == "track":
        return cmd_track(args, progress)
    if cmd == "export":
        return cmd_export(args, progress)
    if cmd == "synth":
        return cmd_synth(args, progress)
    if cmd == "demo":
        from . import demo
        return demo.run(args, progress)
    raise MocapError(f"unknown command {cmd!r}")


def cmd_build_model(args, progress):
    from ..jobs import load_capture
    from . import build_model

    check_out_path(args.out, (".blend",))
    capture = load_capture(args.capture)  # validates before any work
    open_scene(args.scene)
    report = {"command": "build-model", "capture": os.path.abspath(args.capture), "stage": args.stage}
    result = build_model.build_model_in_scene(
        bpy.context.scene, capture, stage=args.stage, bundle=not args.no_bundle, stance=not args.no_stance,
        progress=progress, output_dir=os.path.dirname(os.path.abspath(args.out)))
    report.update(result.get("report", {}) if isinstance(result, dict) else {})
    _remember_generic(bpy.context.scene, report.get("generic") or {})
    progress(f"saving {args.out}")
    save_blend_atomic(args.out)
    write_json_atomic(report_path(args), report)
    progress(f"wrote {args.out} and {report_path(args)}")
    return 0


def _remember_generic(scene, generic):
    """Record the generic model the build used in ``Scene.mocap`` when the scene named none (a job run
    on a plain .blend), so ``track --apply-to-generic`` on the saved file finds the user's rig."""
    st = getattr(scene, "mocap", None)
    if st is None:
        return
    for key in ("armature", "mesh"):
        obj = bpy.data.objects.get(generic.get(key) or "")
        if obj is not None and getattr(st, key, None) is None:
            setattr(st, key, obj)


def _set_scene_fps(scene, fps):
    """Play the keyed frames at the take's clock (frame f = time (f - 1) / fps), so the saved scene and
    the BVH/FBX exported from it run at the speed of the footage. ``fps`` None: the scene's rate was
    the take clock already."""
    if not fps:
        return
    scene.render.fps = max(1, int(round(fps)))
    scene.render.fps_base = scene.render.fps / float(fps)


def cmd_track(args, progress):
    from ..jobs import load_take
    from . import track_io

    check_out_path(args.out, (".blend",))
    frames = None
    if args.frames:  # checked before any work (opening the scene takes a while)
        try:
            a, b = (int(x) for x in args.frames.split(":"))
        except ValueError:
            raise MocapError(f"--frames {args.frames!r}: expected START:END, e.g. 1:120") from None
        if b < a:
            raise MocapError(f"--frames {args.frames!r}: END {b} is before START {a} (zero frames to track)")
        frames = (a, b)
    from ..tracker import check_count, check_prior_velocity, check_weight

    over = {}
    for k, upper in (("background", None), ("anchor", 1.0), ("region", 1.0), ("anchor_detail", 1.0),
                     ("edges", None), ("forearm_edge_gain", None), ("cross_view", 1.0), ("rescue", None)):
        v = getattr(args, k, None)
        if v is not None:
            check_weight(f"--{k.replace('_', '-')}", v, upper)
            over[k] = v
    if getattr(args, "prior_velocity", None) is not None:
        check_prior_velocity("--prior-velocity", args.prior_velocity)
        over["prior_velocity"] = args.prior_velocity
    if getattr(args, "anchor_keyframes", None) is not None:
        check_count("--anchor-keyframes", args.anchor_keyframes)
        over["anchor_keyframes"] = args.anchor_keyframes
    if getattr(args, "stills", None) is not None:
        over["stills"] = args.stills
    if getattr(args, "skinning", None) is not None:
        over["skinning"] = args.skinning
    if getattr(args, "edge_visibility", None) is not None:
        over["edge_visibility"] = bool(args.edge_visibility)
    take = load_take(args.take)
    opt = None
    if over or take.tracking:   # the take's tracking options, the flags over them
        opt = dataclasses.replace(track_io.TrackOptions.from_dict(take.tracking), **over)
    open_scene(args.scene)
    rep = track_io.track_in_scene(bpy.context.scene, take, method=args.method, frame_range=frames,
                                  apply_to_generic=args.apply_to_generic, progress=progress, options=opt)
    _set_scene_fps(bpy.context.scene, take.fps)
    report = {"command": "track", "take": os.path.abspath(args.take)}
    report.update(rep if isinstance(rep, dict) else {})
    progress(f"saving {args.out}")
    save_blend_atomic(args.out)
    write_json_atomic(report_path(args), report)
    return 0


def cmd_export(args, progress):
    from .export import export_action

    open_scene(args.scene)
    fmt = args.format or os.path.splitext(args.out)[1].lower().lstrip(".")
    if fmt not in ("bvh", "fbx"):
        raise MocapError(f"--out {args.out}: cannot tell the format; use .bvh or .fbx or --format")
    info = export_action(bpy.context.scene, args.out, fmt, rig_name=args.rig)
    write_json_atomic(report_path(args), {"command": "export", **info})
    progress(f"wrote {args.out}")
    return 0


def cmd_synth(args, progress):
    from . import synth

    rest = list(args.rest or [])
    if rest and rest[0] == "--":
        rest = rest[1:]
    return int(synth.cli_main((["--out", args.out] if args.out else []) + rest) or 0)
