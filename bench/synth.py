"""Bench: render time of the synthetic ground truth (issue #3 budgets).

Run:  .venv/bin/python bench/synth.py [--size 720x576] [--frames 120] [--out DIR]

Renders, with Cycles on the CPU and without the cache, the thesis's 6-view still set at ``--size``
(budget: 2 minutes) and a 2-view tracking sequence of ``--frames`` frames at 640 px wide (budget for
120 frames: 8 minutes), through :func:`mocap_addon.blender.synth.generate`.  Printed, all measured in
this run: wall time per stage, the process CPU time and the system load, each stage as a ratio to its
budget, and the per-frame cost of a one-sample, undenoised frame of the same scene (the floor that
scene sync, BVH update and PNG writing cost every frame) as the baseline.  On a shared machine the
wall time follows the load; CPU seconds / cores is the figure for an idle machine.
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def _cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="720x576")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    w, h = (int(x) for x in a.size.lower().split("x"))
    out = a.out or tempfile.mkdtemp(prefix="bench_synth_")
    import bpy
    from mocap_addon.blender import synth

    load0 = os.getloadavg()[0]
    c0, t0 = _cpu(), time.time()
    p = synth.generate(out, preset="big_man", seed=0, stills=dict(size=(w, h)), video=dict(frames=a.frames),
                       cache=False, save_blend=False)
    wall, cpu = time.time() - t0, _cpu() - c0
    T = p["timings"]
    # baseline: the same scene, one undenoised sample per pixel, 4 frames of the first video view
    from mocap_addon.blender import cameras as bcams
    base = None
    try:
        from mocap_addon.blender import synth_render
        params = synth._params("big_man", 0, dict(size=(w, h)), dict(frames=4), 1, 0.0, None, 0.0, None, True)
        setup = synth.engine_setup(params)
        S = synth_render.build_scene(setup, params, frames=(1, 4))
        sc = S["scene"]
        sc.cycles.samples, sc.cycles.use_denoising = 1, False
        vc = setup["vcams"][0]
        bcams.use_view_resolution(sc, S["vcam_objs"][vc.name], make_active=True)
        sc.frame_start, sc.frame_end = 1, 4
        sc.render.filepath = os.path.join(out, "baseline", "f_####")
        tb = time.time()
        bpy.ops.render.render(animation=True)
        base = (time.time() - tb) / 4
    except Exception as e:  # the baseline is informative only
        print(f"baseline failed: {e}", file=sys.stderr)
    n_video = 2 * a.frames
    print(f"machine: {os.cpu_count()} cores, load average {load0:.1f} at start, {os.getloadavg()[0]:.1f} at end")
    print(f"stills  6 views {w}x{h}: {T['stills'] + T['masks']:.1f} s wall (render {T['stills']:.1f} + masks "
          f"{T['masks']:.1f}); budget 120 s -> ratio {(T['stills'] + T['masks']) / 120:.2f}")
    print(f"video   2 views x {a.frames} frames: {T['video']:.1f} s wall = {T['video'] / n_video:.2f} s/frame; "
          f"budget {480 * a.frames / 120:.0f} s -> ratio {T['video'] / (480 * a.frames / 120):.2f}")
    if base:
        print(f"baseline 1-sample undenoised frame: {base:.2f} s/frame -> video frame = {T['video'] / n_video / base:.1f}x")
    print(f"total   {wall:.1f} s wall, {cpu:.1f} s CPU (idle-machine estimate {cpu / os.cpu_count():.1f} s)")


if __name__ == "__main__":
    main()
