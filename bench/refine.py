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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", default="480x640", help="image WxH")
    ap.add_argument("--out", default=os.path.join(ROOT, "bench_out", "refine"))
    ap.add_argument("--rounds", type=int, default=RF.RefineParams().rounds)
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    os.makedirs(a.out, exist_ok=True)

    g = load_sample_rig()
    true = RS.make_true_subject(g)
    inter = RS.make_intermediate(g, true)
    cams = RS.make_cameras(size=(w, h))
    masks = RS.make_masks(true, cams, supersample=4)
    parts = g.vertex_parts()

    # --- silhouette tracing speed
    topo = S.topology(g.faces)
    S.model_silhouette(inter.verts, g.faces, cams[0], parts, topo)
    ts = []
    for c in cams:
        t0 = time.perf_counter()
        for _ in range(5):
            ms = S.model_silhouette(inter.verts, g.faces, c, parts, topo)
        ts.append((time.perf_counter() - t0) / 5)
    print(f"model silhouette tracing ({len(g.verts)} vertices, {w}x{h}): median {1e3 * np.median(ts):.1f} ms/view, "
          f"max {1e3 * max(ts):.1f} ms (goal <= 30 ms); {ms.n_contour_edges} contour edges, "
          f"{ms.n_crossings} projected-edge crossings, {len(ms)} points in the last view")
    t0 = time.perf_counter()
    curves = [segment.image_silhouette(c.name, mask=m).uv for c, m in zip(cams, masks)]
    t_img = time.perf_counter() - t0
    print(f"image silhouettes from masks: {1e3 * t_img / len(cams):.1f} ms/view, "
          f"{np.mean([len(c) for c in curves]):.0f} points/view at 0.5 px")

    # --- the whole refinement
    t0 = time.perf_counter()
    res = RF.refine(inter, cams, curves, RF.RefineParams(rounds=a.rounds))
    t_ref = time.perf_counter() - t0
    n_it = len(res.history)
    # baseline: re-solve from scratch at every step of round 0 with the same number of centres
    r0 = [hh for hh in res.history if hh["round"] == 0]
    n0 = r0[-1]["centres"]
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
    print(f"\nrefinement: {t_ref:.2f} s wall for {n_it} greedy iterations in {a.rounds} rounds "
          f"(thesis: 150 s for 350 iterations; goal <= 5 s)")
    print(f"RBF growth for round 0's {n0} centres at 3000 silhouette points: incremental {t_inc:.3f} s vs "
          f"re-solve from scratch each step {t_direct:.3f} s  (x{t_direct / max(t_inc, 1e-9):.1f})")

    # --- accuracy
    truth = [S.model_silhouette(true.verts, true.faces, c).uv for c in cams]
    e_i = RF.silhouette_errors(inter.verts, g.faces, cams, truth)
    e_f = RF.silhouette_errors(res.rig.verts, g.faces, cams, truth)
    print("\nview   silhouette error to the true outline (px)   IoU with the true mask")
    print("       intermediate   final                        intermediate   final")
    for c, m in zip(cams, masks):
        tm = m >= 128
        iou = []
        for V in (inter.verts, res.rig.verts):
            r = S.rasterize(V, g.faces, c) > 0
            iou.append((r & tm).sum() / (r | tm).sum())
        print(f"{c.name:6s} {e_i[c.name]:8.3f}   {e_f[c.name]:8.3f}                       "
              f"{iou[0]:8.4f}   {iou[1]:8.4f}")
    print(f"mean   {np.mean(list(e_i.values())):8.3f}   {np.mean(list(e_f.values())):8.3f}   (bar: <= 0.5 px per view)")
    di = MC.point_surface_distance(inter.verts, true.verts, true.faces)
    df = MC.point_surface_distance(res.rig.verts, true.verts, true.faces)
    print("\ngroup    girth  p95 vertex-to-true-surface (mm)  drop   (bar for limbs: >= 40 %)")
    girth = {"arm_l": RS.GIRTH["upper_arm_l"], "arm_r": RS.GIRTH["upper_arm_r"], "leg_l": RS.GIRTH["thigh_l"],
             "leg_r": RS.GIRTH["thigh_r"], "torso": 1.0, "head": 1.0}
    for k, ix in RS.group_vertices(g).items():
        a_, b_ = 1e3 * np.percentile(di[ix], 95), 1e3 * np.percentile(df[ix], 95)
        print(f"{k:8s} {girth[k]:5.2f}  {a_:8.1f} -> {b_:6.1f}              {100 * (1 - b_ / a_):5.1f} %")
    si_i = len(MC.self_intersections(inter.verts, g.faces))
    si_f = len(MC.self_intersections(res.rig.verts, g.faces))
    si_t = len(MC.self_intersections(true.verts, g.faces))
    J_i = np.vstack([inter.bone_heads, inter.bone_tails])
    J_f = np.vstack([res.rig.bone_heads, res.rig.bone_tails])
    in_i = int((MC.winding_number(J_i, inter.verts, g.faces) > 0.5).sum())
    in_f = int((MC.winding_number(J_f, res.rig.verts, g.faces) > 0.5).sum())
    print(f"\nself-intersecting triangle pairs: intermediate {si_i}, final {si_f} (truth itself: {si_t})")
    print(f"bone heads/tails inside the skin: intermediate {in_i}/{len(J_i)}, final {in_f}/{len(J_f)}")

    # --- error versus iterations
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
        s = rnd == r
        ax.plot(it[s], mean[s], label=f"mean, round {r}")
        ax.plot(it[s], mx[s], ":", alpha=0.6, label=f"max, round {r}")
    ax.set_yscale("log")
    ax.set_xlabel("iteration (one silhouette correspondence added per iteration)")
    ax.set_ylabel("re-projection error (px)")
    ax.set_title("Silhouette refinement: error vs iterations (cf. thesis fig. 6.18)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    png = os.path.join(a.out, "refine_error_vs_iterations.png")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    print(f"\nplot: {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
