"""``batch.py demo``: the whole pipeline on the embedded sample, scored against its ground truth.

1. generate a synthetic capture (a subject of different proportions from the sample rig, textured,
   6 Cycles stills, a 2-view arm-motion video over a cluttered background) — :mod:`.synth`;
2. ``build-model`` on it (calibration from the body, intermediate model, silhouette refinement);
3. ``track`` the arms over the take and keyframe the subject rig;
4. ``export`` a BVH;
5. only then read ``truth.json`` and print errors against it, with overlays and an angle plot.

The pipeline stages are the same functions the CLI commands run (:mod:`.pipeline`); the truth is read
only by the scoring step at the end.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from ..errors import MocapError

FULL = dict(still_size=(720, 576), frames=120, video_scale=320 / 720, samples=10, noise_px=1.0, motion="combined",
            video_views=("cam1", "cam6"))
"""The demo's sample: the thesis's 6-camera layout at 720x576, 1 px click noise, and 120 frames of the
combined arm motion filmed by two of the still cameras (cam1, frontal at 18 m, and cam6, 35 degrees to
the subject's right, so both arms are seen twice), downscaled to 320x256 to fit the 10-minute budget."""
QUICK = dict(still_size=(360, 288), frames=12, video_scale=0.5, samples=4, noise_px=1.0, motion="forearm_twist",
             video_views=("cam1", "cam6"))


def run(args, progress):
    from . import pipeline, synth

    cfg = QUICK if getattr(args, "quick", False) else FULL
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    sample = os.path.join(out, "sample")
    times = {}
    t0 = time.perf_counter()

    progress(f"1/5 generating the sample capture in {sample} (Cycles; cached after the first run)")
    paths = synth.generate(sample, preset="big_man", seed=3, stills=dict(size=cfg["still_size"], layout="thesis"),
                           video=dict(views=2, frames=cfg["frames"], scale=cfg["video_scale"], motion=cfg["motion"],
                                      names=list(cfg["video_views"])),
                           samples=cfg["samples"], noise_px=cfg["noise_px"])
    times["synth_s"] = round(time.perf_counter() - t0, 2)

    t = time.perf_counter()
    progress("2/5 build-model: calibrating the cameras from the body, intermediate and final subject model")
    build_ns = argparse.Namespace(command="build-model", scene=paths["generic_blend"], capture=paths["capture"],
                                  out=os.path.join(out, "subject.blend"), report=os.path.join(out, "report_build.json"),
                                  stage="final", no_bundle=False, no_stance=False)
    pipeline.cmd_build_model(build_ns, progress)
    times["build_model_s"] = round(time.perf_counter() - t, 2)

    t = time.perf_counter()
    progress("3/5 track: analysis-by-synthesis over the take")
    track_ns = argparse.Namespace(command="track", scene=None, take=paths["take"], out=os.path.join(out, "demo.blend"),
                                  report=os.path.join(out, "report_track.json"), apply_to_generic=False,
                                  method=None, frames=None)
    pipeline.cmd_track(track_ns, progress)
    times["track_s"] = round(time.perf_counter() - t, 2)

    progress("4/5 export: BVH")
    exp_ns = argparse.Namespace(command="export", scene=None, out=os.path.join(out, "demo.bvh"), format="bvh",
                                rig=None, report=os.path.join(out, "report_export.json"))
    pipeline.cmd_export(exp_ns, progress)

    progress("5/5 scoring against the ground truth (truth.json is read only now)")
    with open(build_ns.report) as f:
        build_rep = json.load(f)
    with open(track_ns.report) as f:
        track_rep = json.load(f)
    with open(paths["truth"]) as f:
        truth = json.load(f)
    from . import demo_overlays, demo_score

    import bpy

    overlays = os.path.join(out, "overlays")
    ov = demo_overlays.landmark_overlays(paths["capture"], build_rep, overlays)
    ov += demo_overlays.tracked_mesh_overlays(bpy.context.scene, paths["take"], overlays)
    ov += sorted(os.path.join(out, f) for f in os.listdir(out) if f.startswith("silhouette_") and f.endswith(".png"))
    score = demo_score.score(build_rep, track_rep, truth, out, paths)
    times["total_s"] = round(time.perf_counter() - t0, 2)
    report = {"command": "demo", "outputs": {
        "blend": track_ns.out, "subject_blend": build_ns.out, "bvh": exp_ns.out, "report": os.path.join(out, "report.json"),
        "sample": sample, "overlays": overlays}, "overlay_files": ov, "timings_s": times, "score": score, "build": build_rep, "track": track_rep}
    from .output import write_json_atomic

    write_json_atomic(os.path.join(out, "report.json"), report)
    print(demo_score.summary(score, report["outputs"], times), flush=True)
    return 0
