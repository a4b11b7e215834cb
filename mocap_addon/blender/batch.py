"""The headless entry point: ``build-model``, ``track``, ``export``, ``synth``, ``demo``.

Runs the same under all three hosts (ARCHITECTURE.md section 7)::

    blender -b SCENE.blend --python mocap_addon/blender/batch.py -- build-model --capture c.json --out s.blend
    python mocap_addon/blender/batch.py build-model --scene SCENE.blend --capture c.json --out s.blend
    blender -c markerless_mocap build-model ...          (the installed extension)

Exit codes: 0 success, 2 bad input (one line on stderr saying what and where), 1 internal failure
(traceback). :func:`main` catches everything and returns the code itself, because
``blender -b --python`` exits 0 on an uncaught exception. Progress goes to stderr, one line per
stage or frame. Outputs are written to a temporary file and renamed into place.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import traceback

ROOT_PACKAGE = "markerless_mocap"
_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def load_root_package():
    """Import the repository root (the extension package) as ``markerless_mocap``, the way Blender's
    extension loader would, so engine, bridge, properties and operators share one module tree."""
    import importlib.util

    mod = sys.modules.get(ROOT_PACKAGE)
    if mod is None:
        spec = importlib.util.spec_from_file_location(ROOT_PACKAGE, os.path.join(_ROOT, "__init__.py"),
                                                      submodule_search_locations=[_ROOT])
        mod = importlib.util.module_from_spec(spec)
        sys.modules[ROOT_PACKAGE] = mod
        spec.loader.exec_module(mod)
    return mod


if __name__ == "__main__" and not __package__:  # run as a script (python / blender -b --python)
    load_root_package()
    import importlib

    _batch = importlib.import_module(ROOT_PACKAGE + ".mocap_addon.blender.batch")

    _code = _batch.main(_batch.script_argv(sys.argv))
    sys.stdout.flush()
    sys.stderr.flush()
    # under `blender -b --python` sys.exit raises SystemExit which Blender turns into its exit code
    sys.exit(_code)

from ..errors import MocapError  # noqa: E402


class UsageError(MocapError):
    """Bad command line (exit code 2)."""


def script_argv(argv):
    """Arguments meant for us: after ``--`` under Blender, else everything after the script."""
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    return argv[1:]


def progress(msg: str) -> None:
    """One progress line on stderr (flushed)."""
    sys.stderr.write(f"[mocap {time.strftime('%H:%M:%S')}] {msg}\n")
    sys.stderr.flush()


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse would sys.exit(2) with usage; we want one line and code 2
        raise UsageError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    from ..tracker import SKINNING_MODES, STILLS_MODES

    p = _Parser(prog="markerless_mocap", description="Markerless Mocap batch commands")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def common(sp, out_required=True):
        sp.add_argument("--scene", help="a .blend to open first (bpy module; under blender -b the opened file is the scene)")
        sp.add_argument("--out", required=out_required, help="output path")
        sp.add_argument("--report", help="report.json path (default: beside --out)")

    b = sub.add_parser("build-model", help="calibrate cameras from the body and build the subject model")
    common(b)
    b.add_argument("--capture", required=True, help="capture.json")
    b.add_argument("--stage", choices=("intermediate", "final"), default="final",
                   help="stop after the intermediate model (chapter 4) or refine on silhouettes too (default)")
    b.add_argument("--no-bundle", action="store_true", help="skip the final bundle adjustment")
    b.add_argument("--no-stance", action="store_true", help="skip the stance fit before the RBF warp")

    t = sub.add_parser("track", help="track the arms over a take and keyframe the subject rig")
    common(t)
    t.add_argument("--take", required=True, help="take.json")
    t.add_argument("--apply-to-generic", action="store_true", help="also key the user's generic rig")
    t.add_argument("--method", choices=("anneal", "nelder-mead", "cmaes"), default=None,
                   help="search method per body part (default nelder-mead, tracker.TRACK_SEARCH_DEFAULTS; anneal = the "
                        "thesis's simplex annealing)")
    t.add_argument("--frames", help="frame range START:END overriding the take")
    t.add_argument("--background", type=float, default=None, metavar="W",
                   help="experimental: weight of a background term (intensity units per part pixel that looks "
                        "like the background learned so far); default 0 = off, the thesis's criterion")
    t.add_argument("--anchor", type=float, default=None, metavar="W",
                   help="weight 0..1 of the anchor texture (the first frame's, plus keyframes) in the criterion, "
                        "against drift (default: "
                        "the tracker's, see README; 0 = the thesis's criterion)")
    t.add_argument("--region", type=float, default=None, metavar="W",
                   help="experimental: weight 0..1 of the region term (each part pixel also compared with the "
                        "part's mean colour, which shows its outline even where textures drifted); default 0 = "
                        "off, see README")
    t.add_argument("--edges", type=float, default=None, metavar="W",
                   help="weight (>= 0) of the edge term: the searched part's outline should lie on edges of "
                        "the frame, a cue that textures re-learned at the tracked pose cannot drift "
                        "(default: the tracker's, see README; 0 = off, the thesis's criterion)")
    t.add_argument("--forearm-edge-gain", type=float, default=None, metavar="G",
                   help="gain (>= 0) of the edge term in the forearm searches: their weight is --edges times G "
                        "(the forearm and hand outline pins the elbow and the forearm twist; default: the "
                        "tracker's, see README; 1 = the same weight as the upper arm's)")
    t.add_argument("--edge-visibility", action=argparse.BooleanOptionalAction, default=None,
                   help="weigh the edge term of each part search by the share of the part the views see "
                        "(default: the tracker's, on; --no-edge-visibility = one weight whatever the views see)")
    t.add_argument("--cross-view", type=float, default=None, metavar="W",
                   help="opt-in: weight 0..1 of the cross-view term, each part pixel also compared with the "
                        "texture another camera painted, which a drifted pose does not reproduce (default: the "
                        "tracker's, 0 = off, the thesis's criterion; see README)")
    t.add_argument("--anchor-detail", type=float, default=None, metavar="D",
                   help="weight 0..1 of the anchor's detail term (high-pass grey images, which shading "
                        "changes leave alone) in the error against the anchor (default: the tracker's, see README)")
    t.add_argument("--stills", choices=STILLS_MODES, default=None,
                   help="how the anchor uses the texture of the capture photos (the subject model's stills): "
                        "'first' before the keyframes, 'fallback' where no keyframe saw the surface, 'off' "
                        "(default: the tracker's, see README)")
    t.add_argument("--skinning", choices=SKINNING_MODES, default=None,
                   help="how the puppet's mesh follows its bones in the renderer and the textures: 'linear' "
                        "blend by the rig's weights, as Blender deforms it, or 'rigid' by each vertex's dominant "
                        "bone, the thesis's (default: the tracker's, see README)")
    t.add_argument("--prior-velocity", type=float, default=None, metavar="F",
                   help="where the shoulder and forearm twists' temporal prior is centred: the last frame's pose "
                        "plus this fraction 0..1 of the constant-velocity prediction's change (default: the "
                        "tracker's, see README; 1 = the prediction itself)")
    t.add_argument("--rescue", type=float, default=None, metavar="R",
                   help="after each arm's part searches, refine it by a joint search of all its DOFs scoring the "
                        "whole arm when its criterion rose more than R intensity units above its median over the "
                        "last frames (default: the tracker's, see README; 0 = off)")
    t.add_argument("--anchor-keyframes", type=int, default=None, metavar="N",
                   help="texture sets the anchor may hold: later frames showing arm surface it never saw are "
                        "added (default: the tracker's, see README; 1 = the first frame's texture only)")

    e = sub.add_parser("export", help="export the tracked action as BVH or FBX")
    common(e)
    e.add_argument("--format", choices=("bvh", "fbx"), default=None, help="default from --out's extension")
    e.add_argument("--rig", help="armature to export (default: the subject rig)")

    s = sub.add_parser("synth", help="generate a synthetic capture/take pair with known truth")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("rest", nargs=argparse.REMAINDER, help="options passed to the generator (--preset, --seed, ...)")

    d = sub.add_parser("demo", help="the whole pipeline on the embedded sample, scored against its truth")
    d.add_argument("--out", default="out", help="output folder (default out/)")
    d.add_argument("--quick", action="store_true", help="tiny sizes (for tests)")
    return p


def ensure_registered():
    """Register the extension's properties and operators when this process has not (bpy module,
    ``blender -b --python``); the installed, enabled extension is left alone."""
    import bpy

    if hasattr(bpy.types.Scene, "mocap"):
        return
    root = __package__.rsplit(".mocap_addon", 1)[0] if __package__ and ".mocap_addon" in __package__ else ""
    mod = sys.modules.get(root) if root else load_root_package()
    mod.register()


def main(argv=None) -> int:
    """Run one command; returns the exit code (never raises)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    # FFmpeg (inside cv2) logs its own lines ("moov atom not found") before the job-file check reports the
    # unreadable video in one line; quiet it unless the user asked for its log level
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    try:
        if argv[:1] == ["synth"]:  # the generator parses its own options (argparse.REMAINDER would
            args = argparse.Namespace(command="synth", out=None, rest=argv[1:])  # swallow/reorder them)
        else:
            args = build_parser().parse_args(argv)
        ensure_registered()
        from . import pipeline

        return int(pipeline.run_command(args, progress) or 0)
    except MocapError as err:
        sys.stderr.write(f"error: {err}\n")
        sys.stderr.flush()
        return 2
    except SystemExit as err:  # e.g. --help
        return int(err.code or 0) if isinstance(err.code, int) else 0
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 1
    except BaseException:  # noqa: BLE001 - main must never let an exception escape
        traceback.print_exc()
        sys.stderr.write("internal error (exit code 1): please report this with the traceback above\n")
        sys.stderr.flush()
        return 1
