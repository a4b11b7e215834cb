"""Bench: silhouette refinement (thesis ch. 5-6) — wall time and error versus iterations.

Run:  .venv/bin/python bench/refine.py [--size 480x640] [--out bench_out/refine]

Ground truth (tests/engine/refine_scene.py): the sample body with limb girth +-20 % and a clothing
offset, 6 cameras around it, true masks rasterised from the true mesh; the intermediate model is the
generic body RBF-warped through the true landmarks only. Prints

* timings: model silhouette per view; the whole refinement (thesis: 150 s for 350 iterations on a
  Pentium IV; goal here <= 5 s) against a baseline that re-solves the RBF from scratch at every
  greedy step (``np.linalg.solve`` of the grown system) — same selections, same run;
* per view: silhouette back-projection error (model silhouette to the true outline) and IoU,
  intermediate vs final;
* per limb: 95th-percentile vertex-to-true-surface distance, intermediate vs final, and the drop;
* self-intersections and joints inside the skin;
* the error-versus-iterations curve (thesis fig. 6.17/6.18) as a table and a PNG plot.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests", "engine"))

import refine_scene as RS  # noqa: E402
from mocap_addon import meshcheck as MC, refine as RF, segment, silhouette as S  # noqa: E402
from mocap_addon.rig import load_sample_rig  # noqa: E402


def _direct_rebuild_time(centres, values, eval_points, n_steps):
    """Baseline: the same greedy growth, but the RBF system re-solved from scratch at every step."""
    t0 = time.perf_counter()
    n0 = len(centres) - n_steps
    for k in range(n0 + 1, len(centres) + 1):
        C = centres[:k]
        M = np.zeros((k + 4, k + 4))
        P = np.c_[np.ones(k), C]
        M[:4, 4:], M[4:, :4] = P.T, P
        M[4:, 4:] = np.linalg.norm(C[:, None] - C[None], axis=2)
        sol = np.linalg.solve(M, np.vstack([np.zeros((4, 3)), values[:k]]))
        _ = np.c_[np.ones(len(eval_points)), eval_points,
                  np.linalg.norm(eval_points[:, None] - C[None], axis=2)] @ sol
    return time.perf_counter() - t0


def scenario(title, g, true, inter, cams, masks, rounds, out, plot=True, photos=None):
    """Refine ``inter`` against ``masks`` (and optionally automatic segmentation of ``photos``)."""
    w, h = cams[0].size
    parts = g.vertex_parts()
    print(f"\n=== {title}: {len(cams)} views {w}x{h}")
    # --- silhouette tracing speed
    topo = S.topology(g.faces)
    S.model_silhouette(inter.verts, g.faces, cams[0], parts, topo)
    ts = []
    for c in cams:
        t0 = time.perf_counter()
        for _ in range(5):
            ms = S.model_silhouette(inter.verts, g.faces, c, parts, topo)
        ts.append((time.perf_counter() - t0) / 5)
    print(f"model silhouette tracing ({len(g.verts)} vertices): median {1e3 * np.median(ts):.1f} ms/view, "
          f"max {1e3 * max(ts):.1f} ms (goal <= 30 ms); {ms.n_contour_edges} contour edges, "
          f"{ms.n_crossings} projected-edge crossings, {len(ms)} points in the last view")
    t0 = time.perf_counter()
    curves = [segment.image_silhouette(c.name, mask=m).uv for c, m in zip(cams, masks)]
    t_img = time.perf_counter() - t0
    truth = [S.model_silhouette(true.verts, true.faces, c).uv for c in cams]
    from mocap_addon.curves import curve_distance

    e_img = np.mean([curve_distance(cu, tc).mean() for cu, tc in zip(curves, truth)])
    print(f"image silhouettes from masks: {1e3 * t_img / len(cams):.1f} ms/view, "
          f"{np.mean([len(c) for c in curves]):.0f} points/view at 0.5 px, {e_img:.3f} px mean from the true outline")

    # --- the whole refinement
    t0 = time.perf_counter()
    res = RF.refine(inter, cams, curves, RF.RefineParams(rounds=rounds))
    t_ref = time.perf_counter() - t0
    n_it = len(res.history)
    print(f"refinement: {t_ref:.2f} s wall for {n_it} greedy iterations in {rounds} rounds "
          f"(thesis: 150 s for 350 iterations; goal <= 5 s)")
    if plot:
        # baseline: the same growth re-solved from scratch at every step, same centres count
        r0 = [hh for hh in res.history if hh["round"] == 0]
        n0 = max(r0[-1]["centres"], 1)
        rng = np.random.default_rng(0)
        fixed = g.landmark_positions(list(g.landmarks), inter.verts)
        extra = inter.verts[rng.choice(len(g.verts), n0, replace=False)]
        C = np.vstack([fixed, extra])
        Y = np.vstack([np.zeros_like(fixed), rng.normal(0, 0.005, extra.shape)])
        Q = inter.verts[rng.choice(len(g.verts), 3000, replace=False)]
        t_direct = _direct_rebuild_time(C, Y, Q, n0)
        t0 = time.perf_counter()
        inc = RF.IncrementalRBF(fixed, np.zeros_like(fixed), eval_points=Q)
        for c, y in zip(extra, Y[len(fixed):]):
            inc.add(c, y)
        t_inc = time.perf_counter() - t0
        print(f"RBF growth for round 0's {n0} centres at 3000 silhouette points: incremental {t_inc:.3f} s vs "
              f"re-solve from scratch each step {t_direct:.3f} s  (x{t_direct / max(t_inc, 1e-9):.1f})")
    report_accuracy(g, true, inter, res.rig, cams, masks, truth)
    if photos is not None:
        curves_a = [segment.image_silhouette(c.name, image=im, model_mask=S.rasterize(inter.verts, g.faces, c),
                                             band_px=segment.seed_band_px(c, inter.verts))
                    for c, im in zip(cams, photos)]
        e_a = [curve_distance(cu.uv, tc) for cu, tc in zip(curves_a, truth)]
        conf = np.mean([cu.confident.mean() for cu in curves_a])
        print(f"\nautomatic segmentation (GrabCut seeded by the intermediate, band = 2.5 cm projected): image silhouette to the true "
              f"outline mean {np.mean([e.mean() for e in e_a]):.3f} px, median {np.mean([np.median(e) for e in e_a]):.3f} px, "
              f"p95 {np.mean([np.percentile(e, 95) for e in e_a]):.2f} px; {100 * conf:.0f} % of it located in the "
              f"image (the rest is left out of the matching)")
        t0 = time.perf_counter()
        res_a = RF.refine(inter, cams, curves_a, RF.RefineParams(rounds=rounds))
        print(f"refinement on them: {time.perf_counter() - t0:.2f} s, {len(res_a.history)} iterations")
        report_accuracy(g, true, inter, res_a.rig, cams, masks, truth, bar=1.0)
    if plot:
        plot_history(res, out, title)
    return res


def report_accuracy(g, true, inter, final, cams, masks, truth, bar=0.5):
    e_i = RF.silhouette_errors(inter.verts, g.faces, cams, truth)
    e_f = RF.silhouette_errors(final.verts, g.faces, cams, truth)
    print("view   silhouette error to the true outline (px)   IoU with the true mask")
    print("       intermediate   final                        intermediate   final")
    for c, m in zip(cams, masks):
        tm = m >= 128
        iou = []
        for V in (inter.verts, final.verts):
            r = S.rasterize(V, g.faces, c) > 0
            iou.append((r & tm).sum() / (r | tm).sum())
        print(f"{c.name:6s} {e_i[c.name]:8.3f}   {e_f[c.name]:8.3f}                       "
              f"{iou[0]:8.4f}   {iou[1]:8.4f}")
    print(f"mean   {np.mean(list(e_i.values())):8.3f}   {np.mean(list(e_f.values())):8.3f}   "
          f"(bar: <= {bar} px per view; IoU >= 0.96)")
    di = MC.point_surface_distance(inter.verts, true.verts, true.faces)
    df = MC.point_surface_distance(final.verts, true.verts, true.faces)
    print("group    p95 vertex-to-true-surface (mm)  drop   (bar for arms/legs: >= 40 %)")
    for k, ix in RS.group_vertices(g).items():
        a_, b_ = 1e3 * np.percentile(di[ix], 95), 1e3 * np.percentile(df[ix], 95)
        print(f"{k:8s} {a_:8.1f} -> {b_:6.1f}              {100 * (1 - b_ / a_):6.1f} %")
    si_i = len(MC.self_intersections(inter.verts, g.faces))
    si_f = len(MC.self_intersections(final.verts, g.faces))
    si_t = len(MC.self_intersections(true.verts, g.faces))
    J_i = np.vstack([inter.bone_heads, inter.bone_tails])
    J_f = np.vstack([final.bone_heads, final.bone_tails])
    J_t = np.vstack([true.bone_heads, true.bone_tails])
    on = MC.point_surface_distance(J_i, inter.verts, g.faces) <= 1e-3     # joints lying on the skin
    in_i = (MC.winding_number(J_i, inter.verts, g.faces) > 0.5) & ~on
    in_f = (MC.winding_number(J_f, final.verts, g.faces) > 0.5) & ~on
    print(f"self-intersecting triangle pairs: intermediate {si_i}, final {si_f} (truth itself: {si_t})")
    print(f"bone heads/tails inside the skin (of {len(J_i) - on.sum()} not lying on it): intermediate "
          f"{in_i.sum()}, final {in_f.sum()}, of those still inside {(in_f & in_i).sum()}; "
          f"median joint error {1e3 * np.median(np.linalg.norm(J_i - J_t, axis=1)):.1f} -> "
          f"{1e3 * np.median(np.linalg.norm(J_f - J_t, axis=1)):.1f} mm")


def plot_history(res, out, title):
    n_it = len(res.history)
    it = np.array([hh["iteration"] for hh in res.history])
    mean = np.array([hh["mean_px"] for hh in res.history])
    mx = np.array([hh["max_px"] for hh in res.history])
    rnd = np.array([hh["round"] for hh in res.history])
    print("\niteration  round  centres  mean error (px)  max error (px)   [at the matched points]")
    for k in sorted(set(list(range(0, n_it, max(1, n_it // 20))) + [n_it - 1])):
        hh = res.history[k]
        print(f"{hh['iteration']:9d}  {hh['round']:5d}  {hh['centres']:7d}  {hh['mean_px']:15.3f}  {hh['max_px']:14.3f}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in np.unique(rnd):
        s_ = rnd == r
        ax.plot(it[s_], mean[s_], label=f"mean, round {r}")
        ax.plot(it[s_], mx[s_], ":", alpha=0.6, label=f"max, round {r}")
    ax.set_yscale("log")
    ax.set_xlabel("iteration (one silhouette correspondence added per iteration)")
    ax.set_ylabel("re-projection error (px)")
    ax.set_title(f"Silhouette refinement, {title} (cf. thesis fig. 6.18)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    png = os.path.join(out, "refine_error_vs_iterations_" + "".join(ch if ch.isalnum() else "_" for ch in title)[:40] + ".png")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    print(f"plot: {png}")


def cycles_scenario(g, d, rounds, out):
    """Refinement on Cycles renders of the synthetic generator (``mocap_addon.blender.synth``)."""
    import json

    import cv2

    from mocap_addon.camera import Camera
    from mocap_addon.skeleton import posed_joints, skin

    tm = np.load(os.path.join(d, "truth_mesh.npz"))
    with open(os.path.join(d, "truth.json")) as fh:
        tj = json.load(fh)
    with open(os.path.join(d, "capture.json")) as fh:
        cap = json.load(fh)
    cams = [Camera.from_dict(tj["cameras"][v["name"]], name=v["name"]) for v in cap["views"]]
    pose = tm["still_pose"]
    gh, gt = posed_joints(g, pose)
    posed = g.copy(verts=skin(g, pose), bone_heads=gh, bone_tails=gt)
    true = g.copy(name="truth", verts=tm["still_verts"], bone_heads=tm["still_heads"], bone_tails=tm["still_tails"])
    inter = RS.make_intermediate(posed, true)   # generic in the still pose, warped through the true landmarks
    masks = [cv2.imread(os.path.join(d, v["mask"]), cv2.IMREAD_GRAYSCALE) for v in cap["views"]]
    photos = [cv2.imread(os.path.join(d, v["image"]))[..., ::-1] for v in cap["views"]]
    return scenario(f"Cycles renders in {d} (subject {tj.get('subject', {}).get('preset', '?')})", g, true, inter,
                    cams, masks, rounds, out, plot=False, photos=photos)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", default="480x640", help="image WxH")
    ap.add_argument("--out", default=os.path.join(ROOT, "bench_out", "refine"))
    ap.add_argument("--rounds", type=int, default=RF.RefineParams().rounds)
    ap.add_argument("--cycles", default=None, help="a folder written by `batch.py synth` (Cycles renders)")
    ap.add_argument("--render", action="store_true", help="render that folder first with mocap_addon.blender.synth "
                    "(small_man, 6 thesis views 360x288, no video; needs the bpy module)")
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    os.makedirs(a.out, exist_ok=True)
    g = load_sample_rig()
    cams = RS.make_cameras(size=(w, h))
    true = RS.make_true_subject(g)
    inter = RS.make_intermediate(g, true)
    masks = RS.make_masks(true, cams, supersample=4)
    photos, _ = RS.make_photos(masks, seed=1)
    scenario("M subject (arms +20/-20 %, legs -20/+20 %, clothing)", g, true, inter, cams, masks, a.rounds, a.out,
             photos=photos)
    from mocap_addon.subject import make_subject

    for preset in ("big_man", "small_man"):
        true, _ = make_subject(g, preset, seed=0, clothing_offset_m=0.01)
        inter = RS.make_intermediate(g, true)
        masks = RS.make_masks(true, cams, supersample=4)
        scenario(f"S subject {preset} (girth {'+20' if preset == 'big_man' else '-20'} %, clothing 1 cm)", g, true,
                 inter, cams, masks, a.rounds, a.out, plot=preset == "big_man")
    if a.cycles:
        if a.render:
            from mocap_addon.blender import synth

            synth.generate(a.cycles, preset="small_man", seed=1, stills=dict(size=(360, 288)), video=None,
                           samples=8)
        cycles_scenario(g, a.cycles, a.rounds, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
