"""Criterion-shape bench (issue 8 diagnostics): how well each texture the tracker compares with pins the
forearm twist, measured at the TRUE poses of the tracker bench's Cycles footage.

For sampled frames f and each arm, the forearm + hand criterion (the GPU renderer's, one batched pass)
is evaluated at the true pose with the forearm twist offset by ``--offsets`` degrees, with two
textures:

* ``learned``: the thesis's texture, learned from frame f - 1 at frame f - 1's *true* pose (what a
  tracker whose previous frame was exact would compare with; ``bench/tracker.py --oracle-textures``
  tracks with it);
* ``anchor``: the anchor as the tracker builds it on frame 1 (the capture stills' texture first,
  colour-matched, then frame 1's texture at its true pose; weight 1, the default detail term).

It prints, per frame and arm, the rise of each criterion above its value at the truth for every
offset, and the share of the forearm + hand triangles each tracking camera sees at the true pose that
the anchor has no texture for (it falls back to the part's flat colour there). Summary: mean value at
the truth, mean rise at +-10 deg (the curvature that pins the twist), mean offset of the minimum
(signed, and its mean size: the bias), and the anchor's mean fallback share. With ``--drift D`` the fresh texture is learned with
the forearm twists D degrees off, as drift leaves it, and ``--mix W`` scores the tracker's mixed
criterion (the anchor at weight W) instead of the anchor alone: where its minimum falls between the
truth and D says how much of the drift one frame's search undoes.

    .venv/bin/python bench/criterion_shape.py                 # frames 10, 18, ..., 114 of 120
    .venv/bin/python bench/criterion_shape.py --every 4 --offsets -20,-10,0,10,20
    .venv/bin/python bench/criterion_shape.py --detail 0 --stills off --true-cameras   # what changes it
    .venv/bin/python bench/criterion_shape.py --drift 20 --mix 0.6 --offsets -10,-5,0,5,10,15,20,25,30
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "bench")]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--first", type=int, default=10, help="first sampled frame (>= 2)")
    ap.add_argument("--every", type=int, default=8, help="frame step")
    ap.add_argument("--offsets", default="-30,-20,-10,-5,0,5,10,20,30", help="forearm-twist offsets, degrees")
    ap.add_argument("--detail", type=float, default=None, help="the anchor's detail weight (default: the tracker's)")
    ap.add_argument("--stills", default=None, choices=("first", "off"),
                    help="the anchor's use of the capture stills (default: the tracker's)")
    ap.add_argument("--drift", type=float, default=0.0,
                    help="learn the fresh texture with both forearm twists this many degrees off (as drift leaves it)")
    ap.add_argument("--mix", type=float, default=None,
                    help="second row: the tracker's mixed criterion, the anchor at this weight with the fresh texture "
                         "(default: the anchor alone)")
    ap.add_argument("--edges", type=float, default=0.0,
                    help="the edge term at this weight in both rows (TrackOptions.edges; 0 = off)")
    ap.add_argument("--true-cameras", action="store_true",
                    help="diagnostic: the TRUE still and video cameras instead of the calibrated ones")
    args = ap.parse_args(argv)
    import cv2

    import tracker as bench
    from tracker_footage import footage
    import mocap_addon.tracker as T
    from mocap_addon.blender.gpu_render import GPUPartRenderer
    from mocap_addon.blender.track_io import OCCLUSION_PENALTY
    from mocap_addon.joints import ArmDofs
    from mocap_addon.skeleton import skin
    from mocap_addon.texture import TextureLearner

    offs_deg = np.array([float(x) for x in args.offsets.split(",")])
    if 0.0 not in offs_deg or not np.any(np.abs(offs_deg) == 10) or args.first < 2 or args.every < 1:
        ap.error("--offsets must contain 0 and 10 or -10, --first must be >= 2 and --every >= 1")
    offs = np.radians(offs_deg)
    i0, i10 = int(np.flatnonzero(offs_deg == 0)[0]), np.flatnonzero(np.abs(offs_deg) == 10)
    fx = footage(n_frames=120, size=(640, 480), samples=6, need=120, log=print)
    rig, truth = fx["rig"], fx["poses"]
    cams, _, still_cams = bench.calibrated_cameras(rig, fx["stills"], [c.name for c in fx["video"]],
                                                   with_stills=True)
    if args.true_cameras:
        print("DIAGNOSTIC: the TRUE cameras (not the tracker's configuration)")
        cams, still_cams = list(fx["video"]), list(fx["stills"])
    R = GPUPartRenderer(rig, cams, rigid=True, occlusion_penalty=OCCLUSION_PENALTY)
    L = TextureLearner(cams, R.faces, rig.vertex_parts(), every=1)
    R.set_edges(args.edges)
    given = (("anchor_detail", args.detail), ("stills", args.stills))
    opt = T.TrackOptions(**{k: v for k, v in given if v is not None})
    arms = {s: ArmDofs(rig, s, opt.dofs) for s in "lr"}

    def frame(f):
        return {c.name: cv2.cvtColor(cv2.imread(fx["pattern"][c.name] % f), cv2.COLOR_BGR2RGB) for c in cams}

    # the anchor as track() builds it on frame 1 (at the true frame-1 pose here)
    im1 = frame(1)
    R.set_frame(im1)
    L.update(1, skin(rig, truth[0], rigid=True), im1, force=True)
    stills = bench.stills_texture(rig, R, still_cams, fx) if opt.stills != "off" else None
    anchor = T._anchor_bank(L, opt, arms, stills).texture_set()
    src = [anchor.sources(v) for v in range(len(cams))]
    second = "anchor" if args.mix is None else f"mixed {args.mix:g}"
    print(f"criterion (forearm + hand) minus its value at the true pose, forearm twist offsets {offs_deg.tolist()} "
          f"deg; fresh texture learned {args.drift:g} deg off in twist; second row: {second}")
    rows = []

    def rises(e):
        return " ".join(f"{x:5.1f}" for x in e - e[i0])

    for f in range(args.first, len(truth) + 1, args.every):
        learned_at = truth[f - 2]
        if args.drift:
            for a in arms.values():
                q = a.clip(a.params_from_pose(learned_at))
                q[4] += np.radians(args.drift)
                learned_at = a.apply(learned_at, a.clip(q)[None])[0]
        L.update(f - 1, skin(rig, learned_at, rigid=True), frame(f - 1), force=True)
        R.set_textures(L.textures)
        R.set_frame(frame(f))
        vis = L.textures.face_visible   # at frame f - 1's true pose: close enough for the coverage share
        for s, a in arms.items():
            p = a.clip(a.params_from_pose(truth[f - 1]))
            P = np.repeat(p[None], len(offs), 0)
            P[:, 4] += offs
            parts = [T._part_id(f"forearm_{s}"), T._part_id(f"hand_{s}")]
            E = {}
            for name, tex in (("learned", None), ("anchor", anchor)):
                if tex is None:
                    R.set_anchor(None, 0.0)
                else:
                    R.set_anchor(tex, 1.0 if args.mix is None else args.mix, detail=opt.anchor_detail)
                R.begin_part(a.fore, truth[f - 1], mask_parts=parts)
                E[name] = np.asarray(R.evaluate(a.apply(truth[f - 1], a.clip(P))).E)
                R.end_part()
            tri = np.isin(R.face_label, parts) & (R.face_lod == 0)
            fb = [float(np.mean(src[v][vis[v] & tri] < 0)) for v in range(len(cams)) if (vis[v] & tri).any()]
            shape = []
            for name in ("learned", "anchor"):   # value at the truth, rise at +-10 deg, offset of the minimum
                e = E[name]
                shape += [e[i0], e[i10].mean() - e[i0], offs_deg[np.argmin(e)]]
            rows.append(shape + [np.mean(fb) if fb else np.nan])
            print(f"frame {f:3d} {s}: fresh {rises(E['learned'])} (at truth {E['learned'][i0]:.1f}) | {second} "
                  f"{rises(E['anchor'])} (at truth {E['anchor'][i0]:.1f}; no anchor texture on "
                  f"{100 * rows[-1][6]:.0f} % of the seen triangles)", flush=True)
    S = np.array(rows)

    def summary(k):
        return (f"{S[:, k].mean():.1f} at the truth, rise at +-10 deg {S[:, k + 1].mean():.2f}, minimum "
                f"{S[:, k + 2].mean():+.1f} deg from the truth on average (|.| {np.abs(S[:, k + 2]).mean():.1f})")

    print(f"\n{len(S)} arm-frames: fresh texture (learned at the previous true pose"
          f"{f' {args.drift:g} deg off' if args.drift else ''}): {summary(0)}")
    print(f"  {second}: {summary(3)}; no anchor texture on {100 * np.nanmean(S[:, 6]):.0f} % of the forearm + hand "
          f"triangles seen")
    return 0


if __name__ == "__main__":
    sys.exit(main())
