"""Bench: criterion evaluations per second of the GPU puppet renderer (thesis 7.7-7.8.2).

Run:  .venv/bin/python bench/renderer.py [--seconds 3] [--batch 64] [--cycles]

Scene: the sample MakeHuman body, whole and textured (the rest of the body is there as occluder),
two views of 640x480, searching the left upper arm (its forearm and hand ride along as occluders),
skinned as the tracker skins it (``--skinning``, default ``TrackOptions.skinning``).
Hypotheses are an annealing-like population: random shoulder/elbow rotations (sigma 12 deg) around
the current pose. The real frames are this renderer's image of a slightly different pose plus
noise; with ``--cycles`` textures and frames are Cycles renders (slow: minutes on 2 CPU cores).
Appearance does not change the speed.

Printed, all measured in this run on the same machine and GPU:

* thesis-faithful: per evaluation and view, the full puppet over the full frame rendered, colour
  and labels read back, eq. 7.6 computed on the CPU (the thesis's loop, 7.7);
* single: ``GPUPartRenderer.evaluate`` one hypothesis per call (static body once per part, only
  the moving part rendered in a tight tile, GPU reduction, tiny read-back);
* batched: ``evaluate`` of ``--batch`` hypotheses per call (one pass);
* the same two with each pass's tiles shared between ``--workers`` processes (``gpu_parallel``: this
  one and worker processes, each with its own GPU context; on llvmpipe each rasterises on its own
  core), after checking that their sums equal the one-process sums;

as evaluations per second and as ratios to the thesis-faithful path, plus the thesis's published
180/s (GeForce 6600) for reference. Runs unchanged on an NVIDIA EGL machine. On llvmpipe the
rasteriser threads are what ``init_gpu`` configures (``LP_NUM_THREADS=0`` unless the environment
sets it; ``gpu_util.LLVMPIPE_THREADS``): single evaluations are faster without threads, batched
passes with them.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

THESIS_EVALS_PER_S = 180.0


def _cpu_s(pids=()):
    """CPU seconds of this process (all threads) plus those of processes ``pids`` (Linux /proc; others
    count 0 where it is missing)."""
    total = time.process_time()
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime
        except (OSError, ValueError, IndexError):
            pass
    return total


def _rate(fn, n_per_call, seconds, pids=()):
    """(evaluations per wall second, CPU milliseconds per evaluation summed over all threads of this
    process and of processes ``pids``)."""
    fn()  # warm-up (shader compile, allocations)
    n, t0, c0 = 0, time.perf_counter(), _cpu_s(pids)
    while True:
        fn()
        n += n_per_call
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt, 1000.0 * (_cpu_s(pids) - c0) / n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="wall time per measurement")
    ap.add_argument("--batch", type=int, default=64, help="hypotheses per batched call")
    ap.add_argument("--population", type=int, default=256, help="hypotheses cycled through")
    ap.add_argument("--cycles", action="store_true", help="Cycles-rendered textures and frames")
    ap.add_argument("--lod-cell", type=float, default=0.01, help="renderer LOD cell (m); 0 = full mesh")
    ap.add_argument("--lod-px", type=float, default=None,
                    help="simplify the mesh to this RMS deviation in pixels instead of clustering (0 = full mesh)")
    ap.add_argument("--skinning", choices=("linear", "rigid"), default=None,
                    help="the puppet's skinning (default: the tracker's, TrackOptions.skinning): linear blend in the "
                         "vertex shader (up to 4 bones) or rigid (the dominant bone, the thesis's)")
    ap.add_argument("--edges", type=float, default=0.0,
                    help="the edge term at this weight (GPUPartRenderer.set_edges; 0 = off): it reads every pass back")
    ap.add_argument("--occluder-cell", type=float, default=0.0, help="moving occluders' LOD cell (m); 0 = image LOD")
    ap.add_argument("--workers", type=int, default=0,
                    help="processes sharing each pass's tiles for the parallel rows (0 = one per CPU core; 1 = skip them)")
    ap.add_argument("--occluder-px", type=float, default=None,
                    help="moving occluders simplified to this RMS deviation in pixels (overrides --occluder-cell)")
    args = ap.parse_args(argv)

    import bpy  # noqa: F401

    from mocap_addon.blender.gpu_render import GPUPartRenderer
    from mocap_addon.camera import Camera, look_at, make_K
    from mocap_addon.rig import PARTS, load_sample_rig
    from mocap_addon.skeleton import axis_angle, identity_pose
    from mocap_addon.tracker import DEFAULT_SKINNING

    skinning = args.skinning or DEFAULT_SKINNING

    rig = load_sample_rig()
    size = (640, 480)
    cams = []
    for name, c in (("cam1", [0.9, -3.3, 1.3]), ("cam2", [-1.6, -2.9, 1.5])):
        R, t = look_at(c, [0.0, 0.0, 0.9])
        cams.append(Camera(make_K(640.0, size), R, t, size, name=name))
    rng = np.random.default_rng(0)
    pose = identity_pose(rig)
    ua = rig.role_bones("upper_arm_l")
    fa = rig.role_bones("forearm_l")
    true = pose.copy()
    true[ua[0]] = axis_angle([1, 0, 0], np.radians(20))
    true[fa[0]] = axis_angle([1, 0, 0], np.radians(30))

    t0 = time.perf_counter()
    opts = dict(rigid=skinning == "rigid", lod_cell=args.lod_cell, lod_px=args.lod_px,
                occluder_cell=args.occluder_cell, occluder_px=args.occluder_px)
    r = GPUPartRenderer(rig, cams, **opts)
    r.set_edges(args.edges)
    if args.cycles:
        import tempfile

        sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "blender"))
        from test_renderer import _cycles_frames

        with tempfile.TemporaryDirectory() as tmp:
            f0, f1 = _cycles_frames(rig, cams, [pose, true], tmp)
        r.learn_textures(f0, pose)
    else:
        tex = {c.name: (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8) for c in cams}
        r.learn_textures(tex, pose)
        f1 = {}
        for v, c in enumerate(cams):
            img = r.render(true, v)[0].astype(np.int16) + rng.integers(-8, 9, (size[1], size[0], 3))
            f1[c.name] = np.clip(img, 0, 255).astype(np.uint8)
    r.set_frame(f1)
    setup_s = time.perf_counter() - t0

    P = np.repeat(pose[None], args.population, 0)
    for k in range(args.population):
        for b, s in ((ua[0], 0.21), (fa[0], 0.21)):
            a = rng.normal(0, s, 3)
            P[k, b] = true[b] @ axis_angle(a, np.linalg.norm(a))
    t0 = time.perf_counter()
    r.begin_part(ua, pose)
    begin_ms = 1000 * (time.perf_counter() - t0)
    mask = [PARTS.index("upper_arm_l")]

    it = {"i": 0}

    def nxt(n):
        i = it["i"]
        it["i"] = (i + n) % (args.population - n)
        return P[i:i + n]

    faithful = _rate(lambda: r.evaluate_faithful(nxt(1), mask), 1, args.seconds)
    single = _rate(lambda: r.evaluate(nxt(1)), 1, args.seconds)
    batched = _rate(lambda: r.evaluate(nxt(args.batch)), args.batch, args.seconds)
    par = _parallel(args, rig, cams, opts, r, pose, ua, f1, P, nxt)
    # cost model: seconds per pass vs hypotheses per pass -> fixed cost per pass + cost per hypothesis
    ks = np.array([1, 4, 16, 64])
    per_pass = np.array([1.0 / _rate(lambda k=k: r.evaluate(nxt(k)), 1, args.seconds / 4)[0] for k in ks])
    slope, fixed = np.polyfit(ks, per_pass, 1)
    # agreement of the fast path with the faithful one on the same hypotheses
    Q = P[:16]
    fast, ref = r.evaluate(Q), r.evaluate_faithful(Q, mask)
    agree = np.nanmax(np.abs(fast.error - ref.error))
    px = np.max(np.abs(fast.visible - ref.visible) / np.maximum(ref.visible, 1))

    p = r._part
    lod_text = (f"lod_cell {args.lod_cell} m" if args.lod_px is None else
                f"lod_px {args.lod_px}: simplified to {r.lod_tol * 1000:.2f} mm RMS")
    lod_text += (f", occluders {args.occluder_cell} m" if not args.occluder_px else
                 f", occluders simplified to {r.occluder_tol * 1000:.2f} mm RMS ({args.occluder_px} px)")
    lod_text += f", edge term {args.edges:g}, {skinning} skinning"
    print(f"renderer bench — GPU: {r.renderer_name}")
    print(f"scene: sample body {len(rig.verts)} verts, {r.n_faces} triangles rendered ({lod_text}), "
          f"2 views {size[0]}x{size[1]}, {'Cycles' if args.cycles else 'noise'} textures; part upper_arm_l: "
          f"{p['n_moving_faces']} moving / {p['n_static_faces']} static triangles; "
          f"ROIs {[v['roi'] for v in p['views']]}")
    print(f"setup {setup_s:.2f} s, begin_part (static body render) {begin_ms:.1f} ms")
    print(f"machine load average (1 min) during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
          f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', '(unset)')} (init_gpu's default 0: llvmpipe "
          f"rasterises on this thread; run with LP_NUM_THREADS=2 for rasteriser threads)")
    print(f"{'path':<36}{'eval/s':>10}{'x faithful':>12}{'CPU ms/eval':>13}")
    rows = [("thesis-faithful (full frame, CPU E)", faithful), ("single (part only, GPU reduce)", single),
            (f"batched ({args.batch} per pass)", batched)]
    if par is not None and not par["error"]:
        rows += [(f"single, {par['n']} processes", par["single"]),
                 (f"batched, {par['n']} processes", par["batched"])]
    for name, (v, c) in rows:
        print(f"{name:<36}{v:>10.1f}{v / faithful[0]:>12.1f}{c:>13.3f}")
    print(f"thesis (GeForce 6600, published)    {THESIS_EVALS_PER_S:>10.1f}{THESIS_EVALS_PER_S / faithful[0]:>12.1f}")
    print("(CPU ms/eval: process CPU time of all threads, llvmpipe's included, and of the worker processes in "
          "the parallel rows, per evaluation — the cost without other load; eval/s is wall clock on this "
          "machine as loaded)")
    print(f"cost model (passes of {', '.join(map(str, ks))} hypotheses: "
          f"{', '.join(f'{1000 * t:.2f}' for t in per_pass)} ms): {1000 * fixed:.2f} ms fixed per pass + "
          f"{1000 * slope:.3f} ms per hypothesis")
    ok = par is not None and not par["error"] and par["same"]   # the parallel rows count only with equal sums
    if par is not None and par["error"]:
        print(f"parallel rows skipped: {par['error']}")
    elif par is not None:
        print(f"{par['n']} processes (gpu_parallel, each pass's tiles shared, final shares "
              f"{', '.join(f'{w:.2f}' for w in par['widths'])}): the per-view sums of {par['checked']} hypotheses "
              f"{'identical to' if par['same'] else 'DIFFERENT from'} one process's")
    best_b = max(batched[0], par["batched"][0] if ok else 0.0)
    best_s = max(single[0], par["single"][0] if ok else 0.0)
    print(f"goals on 2-core llvmpipe: batched >= 2000/s ({'met' if best_b >= 2000 else 'NOT met'}: one process "
          f"{batched[0]:.1f}" + (f", {par['n']} processes {par['batched'][0]:.1f}" if ok else "")
          + f"), single >= 600/s ({'met' if best_s >= 600 else 'NOT met'})")
    print(f"fast vs faithful on 16 hypotheses: max |error diff| {agree:.3f} (0..255 units), max relative "
          f"difference of visible pixel counts {100 * px:.1f} % (coarse moving occluders, tile-position "
          f"edge pixels)")
    return 0


def _parallel(args, rig, cams, opts, r, pose, ua, frame, P, nxt):
    """The single and batched rates with each pass shared between ``--workers`` processes (None when
    that is one process), after comparing their sums with the one-process renderer ``r``'s."""
    from mocap_addon.blender.gpu_parallel import ParallelPartRenderer, auto_workers
    from mocap_addon.errors import MocapError

    n = auto_workers() if args.workers <= 0 else args.workers
    if n <= 1:
        return None
    try:
        pr = ParallelPartRenderer(rig, cams, workers=n, **opts)
    except MocapError as e:
        return dict(n=n, error=str(e), widths=[], checked=0, same=False)
    try:
        pr.min_parallel = 1   # every pass shared, the single one too
        pr.set_edges(args.edges)
        pr.set_textures(r.textures)
        pr.set_frame(frame)
        pr.begin_part(ua, pose)
        Q = P[:args.batch]
        same = all(np.array_equal(pr.view_sums(q), r.view_sums(q)) for q in (Q, Q[:1], Q[1:5]))
        pids = [w.proc.pid for w in pr._workers]
        single = _rate(lambda: pr.evaluate(nxt(1)), 1, args.seconds, pids)
        batched = _rate(lambda: pr.evaluate(nxt(args.batch)), args.batch, args.seconds, pids)
        return dict(n=n, error="", widths=list(pr.widths), checked=len(Q) + 5, same=same, single=single,
                    batched=batched)
    finally:
        pr.close()


if __name__ == "__main__":
    sys.exit(main())
