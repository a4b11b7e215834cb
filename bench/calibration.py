"""Bench: calibration from the body (thesis ch. 4) against the floor and an OpenCV baseline.

Run:  .venv/bin/python bench/calibration.py [--seeds 3] [--quick]

On the thesis-like geometry of :mod:`mocap_addon.calib_truth` (6 cameras, 720x576, Table 4.2/4.3
layout, known focal lengths, landmarks only where visible), for click noise sigma = 0, 1, 2, 4, 8 px,
it prints the quantities of the thesis's Tables 4.5 and 4.6 for setup 3:

* ours: the alternating loop (POSIT + GN polish, pixel-weighted rays), no bundle adjustment;
* ours+BA: the same followed by the sparse bundle adjustment;
* thesis: the plain loop (POSIT only, unit ray weights) — the thesis's own algorithm;
* opencv: the same alternation with SQPnP + LM per camera and DLT triangulation;
* floor: a bundle adjustment started at the truth on the same clicks (the information limit);

all after a 7-DOF similarity fit on the landmarks, with ratios to the floor, the thesis's published
numbers beside, and wall times (median of repeats) as ratios to the OpenCV baseline. Then the
unknown-focal test on wide-angle views, the long-lens warning, unknown focal lengths on camera rings
(the fitted focal start alone against :data:`~mocap_addon.calibrate.FOCAL_STARTS_DEG`), and the RBF /
stance timings.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mocap_addon.bundle import bundle_adjust  # noqa: E402
from mocap_addon.calib_truth import make_truth, wide_cameras  # noqa: E402
from mocap_addon.calibrate import (FOCAL_STARTS_DEG, View, _transform_cameras, calibrate, landmark_height,  # noqa: E402
                                   similarity_fit)
from mocap_addon.camrigs import ring  # noqa: E402
from mocap_addon.camera import Camera, make_K, rotation_angle_deg  # noqa: E402
from mocap_addon.errors import MocapError, MocapWarning  # noqa: E402
from mocap_addon.rbf import warp_rig  # noqa: E402
from mocap_addon.stance import build_intermediate  # noqa: E402

THESIS_45 = {0: (1.465, 1.0692, 0.91, 0.85), 1: (1.465, 1.0705, 0.956, 1.072), 2: (1.504, 1.073, 1.099, 1.318),
             4: (1.697, 1.0763, 1.431, 1.876), 8: (2.379, 1.081, 11.35, 3.071)}
THESIS_46 = {0: (0.293, 2.581), 1: (0.321, 2.91), 2: (0.34, 3.23), 4: (0.378, 4.01), 8: (0.485, 5.78)}


# ---------------------------------------------------------------------------- OpenCV baseline
def opencv_loop(views, model_points, target_h, max_iter=100, tol=1e-4, patience=3):
    """The same alternation with cv2 SQPnP + solvePnPRefineLM and multi-view DLT triangulation."""
    import cv2

    L = sorted({n for v in views for n in v.landmarks[0]})
    cnt = {n: sum(n in v.landmarks[0] for v in views) for n in L}
    L = [n for n in model_points if n in cnt and cnt[n] >= 2]
    V, N = len(views), len(L)
    pix, mask = np.zeros((V, N, 2)), np.zeros((V, N), bool)
    for j, v in enumerate(views):
        for n, p in zip(*v.landmarks):
            if n in L:
                pix[j, L.index(n)], mask[j, L.index(n)] = p, True
    K = np.stack([make_K(v.focal_px, v.size) for v in views])
    G = np.array([model_points[n] for n in L])
    gh = landmark_height(dict(zip(L, G)))
    P = G.mean(0) + (G - G.mean(0)) * (target_h / gh)
    best, prev, calm = None, None, 0
    hist = []
    for it in range(max_iter):
        R, t = np.zeros((V, 3, 3)), np.zeros((V, 3))
        for j in range(V):
            o, im = P[mask[j]].astype(np.float64), pix[j, mask[j]].astype(np.float64)
            _, rv, tv = cv2.solvePnP(o, im, K[j], None, flags=cv2.SOLVEPNP_SQPNP)
            rv, tv = cv2.solvePnPRefineLM(o, im, K[j], None, rv, tv)
            R[j], t[j] = cv2.Rodrigues(rv)[0], tv.ravel()
        Pm = K @ np.concatenate([R, t[:, :, None]], 2)                     # (V, 3, 4)
        A = np.concatenate([pix[..., 0:1] * Pm[:, None, 2] - Pm[:, None, 0],
                            pix[..., 1:2] * Pm[:, None, 2] - Pm[:, None, 1]], 0)   # (2V, N, 4)
        A = A * np.concatenate([mask, mask], 0)[..., None]
        A = np.transpose(A, (1, 0, 2))
        A = A / np.maximum(np.linalg.norm(A, axis=2, keepdims=True), 1e-12)
        Xh = np.linalg.svd(A)[2][:, -1]
        P = Xh[:, :3] / Xh[:, 3:4]
        h = landmark_height(dict(zip(L, P)))
        s = target_h / h
        c = P.mean(0)
        P = c + (P - c) * s
        R, t = _transform_cameras(R, t, s, np.eye(3), (1 - s) * c)
        Xc = np.einsum("vij,nj->vni", R, P) + t[:, None]
        uv = Xc[..., :2] / Xc[..., 2:3] * K[:, None, [0], [0]] + K[:, None, :2, 2]
        err = float(np.linalg.norm(uv - pix, axis=2)[mask].mean())
        hist.append(err)
        if best is None or err < best[0]:
            best = (err, R.copy(), t.copy(), P.copy())
        if prev is not None and (abs(prev - err) / prev < tol or abs(prev - err) < 1e-7):
            calm += 1
            if calm >= patience:
                break
        else:
            calm = 0
        prev = err
    err, R, t, P = best
    cams = {v.name: Camera(K[j], R[j], t[j], v.size) for j, v in enumerate(views)}
    return cams, dict(zip(L, P)), err, hist


# ---------------------------------------------------------------------------- helpers
def noisy(T, sigma, seed):
    rng = np.random.default_rng(seed)
    out = {}
    for k, (n, uv) in T.clean.items():
        w, h = T.cameras[k].size
        out[k] = (n, np.clip(uv + rng.normal(0, sigma, uv.shape), [-0.5, -0.5], [w - 0.5, h - 0.5]))
    return out


def views_of(T, obs, focal=True, **kw):
    return [View(k, obs[k], T.cameras[k].size, focal_px=T.cameras[k].focal if focal else None, **kw) for k in obs]


def metrics(cams, pts, T, model=None):
    names = list(pts)
    X = np.array([pts[n] for n in names])
    Y = np.array([T.points[n] for n in names])
    s, Rs, Ts = similarity_fit(X, Y)
    lm = np.linalg.norm(s * X @ Rs.T + Ts - Y, axis=1)
    rot = np.array([rotation_angle_deg(cams[k].R @ Rs.T, T.cameras[k].R) for k in T.cameras])
    pos = np.array([np.linalg.norm(s * Rs @ cams[k].center + Ts - T.cameras[k].center) for k in T.cameras])
    out = {"scale": s, "lm": lm.mean() * 100, "lm_sd": lm.std() * 100, "rot": rot.mean(), "rot_max": rot.max(),
           "pos": pos.mean(), "pos_max": pos.max()}
    if model is not None:
        ve = np.linalg.norm(s * model.verts @ Rs.T + Ts - T.verts, axis=1)
        out.update(vert=ve.mean() * 100, vert_sd=ve.std() * 100)
    return out


def reproj(cams, pts, obs):
    e = []
    for k, (n, uv) in obs.items():
        sel = [i for i, x in enumerate(n) if x in pts]
        X = np.array([pts[n[i]] for i in sel])
        e.append(np.linalg.norm(cams[k].project(X) - uv[sel], axis=1))
    e = np.concatenate(e)
    return e.mean(), e.std()


def floor(T, obs, names, free_focal=False):
    V = len(obs)
    keys = list(obs)
    pix, mask = np.zeros((V, len(names), 2)), np.zeros((V, len(names)), bool)
    for j, k in enumerate(keys):
        for n, p in zip(*obs[k]):
            if n in names:
                pix[j, names.index(n)], mask[j, names.index(n)] = p, True
    cams = [T.cameras[k] for k in keys]
    t0 = time.perf_counter()
    R, t, K, P, info = bundle_adjust(np.stack([c.R for c in cams]), np.stack([c.t for c in cams]),
                                     np.stack([c.K for c in cams]), np.array([T.points[n] for n in names]), pix,
                                     mask, free_focal=np.full(V, free_focal), max_nfev=300)
    return ({k: Camera(K[j], R[j], t[j], cams[j].size) for j, k in enumerate(keys)}, dict(zip(names, P)),
            time.perf_counter() - t0)


def _ratio(a, b):
    return "-" if b < 1e-6 else f"{a / b:.2f}"


def timed(fn, repeats):
    """(result, best wall time of ``repeats`` runs) — the minimum, since this 2-core machine is shared
    (other processes only ever add time)."""
    ts, cs, out = [], [], None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    LAST_CPU[0] = float(np.min(cs))
    return out, float(np.min(ts))


LAST_CPU = [0.0]   # process CPU time of the last timed() call (best of its repeats)


# ---------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore", MocapWarning)
    sigmas = (0, 1, 2, 4, 8)
    seeds = range(1, 1 + (1 if a.quick else a.seeds))
    # placements: the subject (ours, then the ground-truth module's big/small man presets) turned
    # by a different yaw, the camera layout being the thesis's
    setups = {1: (None, 20.0), 2: ("big_man", 65.0), 3: ("small_man", -30.0), 4: ("tall_woman", 120.0)}
    truths = {s: make_truth(0.0, seed=s, preset=setups[(s - 1) % 4 + 1][0], yaw_deg=setups[(s - 1) % 4 + 1][1])
              for s in seeds}
    g = truths[seeds[0]].generic
    model_pts = {n: g.verts[i] for n, i in g.landmarks.items()}
    print("Calibration bench: setup 3 (nothing given), 6 views 720x576, thesis Table 4.2/4.3 layout, known focal "
          f"lengths, landmarks where visible; {len(seeds)} subject placement(s) x seeded noise")
    for s, T in truths.items():
        print(f"  placement {s} (subject {setups[(s - 1) % 4 + 1][0] or 'calib_truth'}, yaw "
              f"{setups[(s - 1) % 4 + 1][1]:.0f} deg, height {T.subject.height():.2f} m): landmarks per view {[len(T.clean[k][0]) for k in T.clean]}, focal px "
              f"{[round(T.cameras[k].focal) for k in T.cameras]}")
    rows = {}
    times = {"ours": [], "ours+BA": [], "opencv": [], "thesis": []}
    for sig in sigmas:
        acc = {k: [] for k in ("ours", "ours+BA", "thesis", "opencv", "floor")}
        for s, T in truths.items():
            obs = noisy(T, sig, 100 * s + sig)
            vs = views_of(T, obs)
            h = T.subject.height()
            kw = dict(subject_height_m=h, model_height_m=g.height())
            reps = a.repeats if s == seeds[0] and sig == 2 else 1
            r, tr = timed(lambda: calibrate(vs, model_pts, **kw), reps)
            cr = LAST_CPU[0]
            rb, tb = timed(lambda: calibrate(vs, model_pts, bundle=True, **kw), reps)
            cb = LAST_CPU[0]
            rt, tt = timed(lambda: calibrate(vs, model_pts, polish=False, weights=None, **kw), reps)
            ct = LAST_CPU[0]
            gh = landmark_height(model_pts) * h / g.height()
            (cc, cp, ce, _), tc = timed(lambda: opencv_loop(vs, model_pts, gh), reps)
            ccv = LAST_CPU[0]
            if reps > 1:
                times["ours"].append(tr), times["ours+BA"].append(tb), times["thesis"].append(tt)
                times["opencv"].append(tc)
                cpu = {"ours": cr, "ours+BA": cb, "thesis": ct, "opencv": ccv}
                hist_ours, hist_thesis = r.history, rt.history
            fc, fp, _ = floor(T, obs, list(r.points))
            for key, cams, pts in (("ours", r.cameras, r.points), ("ours+BA", rb.cameras, rb.points),
                                   ("thesis", rt.cameras, rt.points), ("opencv", cc, cp), ("floor", fc, fp)):
                model, _ = build_intermediate(g, pts, stance=True)
                m = metrics(cams, pts, T, model)
                m["rep"], m["rep_sd"] = reproj(cams, pts, obs)
                if key == "ours":
                    m["iters"], m["best"], m["stop"] = len(r.history), r.best_iter, r.converged
                acc[key].append(m)
        rows[sig] = {k: {f: float(np.mean([m[f] for m in v])) for f in v[0] if not isinstance(v[0][f], str)}
                     for k, v in acc.items()}

    print("\nTable 4.5 / 4.6 quantities, setup 3 (mean over placements; errors after a 7-DOF similarity fit;"
          " vertex error of the intermediate model built with the stance fit)")
    hdr = (f"{'sigma':>5} {'solver':>8} {'reproj px':>12} {'scale':>7} {'landmark cm':>13} {'vertex cm':>12} "
           f"{'cam pos m':>13} {'cam rot deg':>13} {'lm/floor':>8} {'rot/floor':>9}")
    print(hdr)
    for sig, R in rows.items():
        fl = R["floor"]
        for key in ("ours", "ours+BA", "thesis", "opencv", "floor"):
            m = R[key]
            print(f"{sig:>5} {key:>8} {m['rep']:6.3f}/{m['rep_sd']:5.2f} {m['scale']:7.4f} {m['lm']:6.2f}/{m['lm_sd']:5.2f} "
                  f"{m['vert']:5.2f}/{m['vert_sd']:5.2f} {m['pos']:6.3f}/{m['pos_max']:5.2f} {m['rot']:6.2f}/"
                  f"{m['rot_max']:5.2f} {_ratio(m['lm'], fl['lm']):>8} {_ratio(m['rot'], fl['rot']):>9}")
        if sig in THESIS_45:
            t5, t6 = THESIS_45[sig], THESIS_46[sig]
            print(f"{sig:>5} {'[thesis]':>8} {t5[0]:6.3f}       {t5[1]:7.4f} {t5[2]:6.2f}        {t5[3]:5.2f}       "
                  f"{t6[0]:6.3f}       {t6[1]:6.2f}   (published, vs its setup 1)")
    print("\nBars:")
    r0 = rows[0]["ours"]["rep"]
    print(f"  noise-free mean reprojection {r0:.4f} px (bar <= 0.3): {'PASS' if r0 <= 0.3 else 'FAIL'}")
    R2 = rows[2]
    for key, bar in (("ours", 2.0), ("ours+BA", 1.3)):
        lr, rr = R2[key]["lm"] / R2["floor"]["lm"], R2[key]["rot"] / R2["floor"]["rot"]
        ok = lr <= bar and rr <= bar
        print(f"  sigma=2 {key:8s}: rotation {R2[key]['rot']:.2f} deg ({rr:.2f}x floor {R2['floor']['rot']:.2f}), landmark "
              f"{R2[key]['lm']:.2f} cm ({lr:.2f}x floor {R2['floor']['lm']:.2f}); bar <= {bar}x: {'PASS' if ok else 'FAIL'}"
              f"   [thesis: 3.2 deg / 1.1 cm]")
    R8 = rows[8]["ours"]
    print(f"  sigma=8: stopped by rule in {R8['stop'] * 100:.0f}% of runs, mean {R8['iters']:.1f} iterations, "
          f"best iterate #{R8['best']:.1f}; reprojection {R8['rep']:.2f} px, landmark {R8['lm']:.2f} cm, rotation "
          f"{R8['rot']:.2f} deg")
    print("\nDrift: errors against the truth at every iterate of the loop (first placement; lm cm / rot deg / "
          "reprojection px); 'thesis' = plain POSIT, unit ray weights, scale fixed only at the end")
    T = truths[seeds[0]]
    for sig in (2, 8):
        obs = noisy(T, sig, 100 * seeds[0] + sig)
        vs = views_of(T, obs)
        for lab, kw in (("ours", {}), ("thesis", dict(polish=False, weights=None, gauge_each_iter=False))):
            rec = []

            def cb(it, R, t, K, P, L):
                Y = np.array([T.points[n] for n in L])
                s_, Rs, Ts = similarity_fit(P, Y)
                lm = np.linalg.norm(s_ * P @ Rs.T + Ts - Y, axis=1).mean() * 100
                rot = np.mean([rotation_angle_deg(R[j] @ Rs.T, T.cameras[k].R) for j, k in enumerate(obs)])
                rec.append((lm, rot))
            r = calibrate(vs, model_pts, on_iter=cb, subject_height_m=T.subject.height(), model_height_m=g.height(),
                          **kw)
            h = [e["mean_px"] for e in r.history]
            pick = sorted(set([0, 1, 2, 3, 5, 8, 12, len(rec) - 1]) & set(range(len(rec))))
            lm_all = np.array([x[0] for x in rec])
            drift = lm_all[-1] - lm_all.min()
            print(f"  sigma={sig} {lab:6s}: " + "  ".join(f"#{i + 1}: {rec[i][0]:.2f}/{rec[i][1]:.2f}/{h[i]:.2f}"
                                                        for i in pick)
                  + f"  | stop #{len(rec)} ({'rule' if r.converged else 'cap'}), best #{r.best_iter}, landmark "
                    f"drift after its minimum {drift:.3f} cm")

    print("\nThe three setups (thesis 4.5.1), sigma = 2 px, first placement (errors vs truth after similarity):")
    from mocap_addon.camera import rodrigues

    obs = noisy(T, 2.0, 100 * seeds[0] + 2)
    rng = np.random.default_rng(9)
    rough = {}
    for k, c in T.cameras.items():
        Rr = rodrigues(rng.normal(0, np.radians(1.5), 3)) @ c.R
        rough[k] = c.copy(R=Rr, t=-Rr @ (c.center + rng.normal(0, 0.15, 3)))
    for lab, extra in (("setup 1 (true cameras fixed)", dict(camera=None, fixed=True)),
                       ("setup 2 (rough initial poses)", dict(camera=rough, fixed=False)),
                       ("setup 3 (nothing given)", None)):
        if extra is None:
            vs = views_of(T, obs)
        else:
            src = T.cameras if extra["camera"] is None else extra["camera"]
            vs = views_of(T, obs, camera=None, fixed=False)
            for v in vs:
                v.camera, v.fixed = src[v.name], extra["fixed"]
        r, tt_ = timed(lambda: calibrate(vs, model_pts, subject_height_m=T.subject.height(),
                                         model_height_m=g.height()), 3)
        m = metrics(r.cameras, r.points, T)
        print(f"  {lab:30s}: {len(r.history):3d} iterations, reprojection {r.mean_error:.3f} px, landmark "
              f"{m['lm']:.2f} cm, camera rotation {m['rot']:.2f} deg, position {m['pos']:.3f} m, {tt_ * 1000:.1f} ms")

    to, tb, tt, tc = (np.mean(times[k]) * 1000 for k in ("ours", "ours+BA", "thesis", "opencv"))
    co, cb_, ct_, cc_ = (cpu[k] * 1000 for k in ("ours", "ours+BA", "thesis", "opencv"))
    la = os.getloadavg()[0]
    print(f"\nWall time (sigma=2, 6 views, known focal, best of {a.repeats} on the shared 2-core machine, load "
          f"average {la:.1f}; process CPU time in brackets):")
    print(f"  ours (no BA) {to:6.1f} ms [{co:6.1f}]  (budget 50 ms: {'PASS' if to <= 50 else 'FAIL'});  opencv loop "
          f"{tc:6.1f} ms [{cc_:6.1f}];  ratio ours/opencv {to / tc:.2f}")
    print(f"  ours + BA    {tb:6.1f} ms [{cb_:6.1f}]  (budget 300 ms: {'PASS' if tb <= 300 else 'FAIL'});  thesis loop "
          f"{tt:6.1f} ms [{ct_:6.1f}]")

    # ------------------------------------------------------------------ unknown focal
    print("\nUnknown focal lengths, 6 wide-angle views (60-75 deg horizontal FOV), sigma = 1 px:")
    ferr, ferr_p, ferr_f, tfs, cfs = [], [], [], [], []
    for s in seeds:
        T0 = truths[s]
        cams = wide_cameras(np.mean(list(T0.points.values()), 0), fov_deg=(60, 65, 70, 75, 62, 68), fill=0.8,
                            subject_height=1.72)
        T = make_truth(1.0, seed=s + 10, cameras=cams)
        vs = views_of(T, T.observations, focal=False)
        r, tf = timed(lambda: calibrate(vs, model_pts), a.repeats if s == seeds[0] else 1)
        tfs.append(tf)
        cfs.append(LAST_CPU[0])
        ferr.append([r.cameras[k].focal / T.cameras[k].focal - 1 for k in T.cameras])
        vp = [View(k, T.observations[k], T.cameras[k].size, focal_mm=T.cameras[k].focal / 720 * 36 * 1.02,
                   sensor_width_mm=36.0) for k in T.observations]
        rp = calibrate(vp, model_pts)
        ferr_p.append([rp.cameras[k].focal / T.cameras[k].focal - 1 for k in T.cameras])
        fc, _, _ = floor(T, T.observations, list(r.points), free_focal=True)
        ferr_f.append([fc[k].focal / T.cameras[k].focal - 1 for k in T.cameras])
    for lab, e in (("ours, no prior", ferr), ("ours, EXIF prior 2% off", ferr_p), ("floor (BA from truth)", ferr_f)):
        e = np.abs(np.array(e)) * 100
        print(f"  {lab:26s}: mean |focal error| {e.mean():.2f} %, worst view {e.max():.2f} %  (bar <= 3 %: "
              f"{'PASS' if e.mean() <= 3 else 'FAIL'} on the mean)")
    print(f"  wall time with focal search {np.mean(tfs) * 1000:.1f} ms [CPU {np.mean(cfs) * 1000:.1f} ms] (budget "
          f"300 ms: {'PASS' if np.mean(tfs) <= 0.3 else 'FAIL'}; load average {os.getloadavg()[0]:.1f})")
    T = truths[seeds[0]]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always", MocapWarning)
        r = calibrate(views_of(T, noisy(T, 1.0, 7), focal=False), model_pts)
    poor = [k for k, v in r.focal_estimated.items() if v["poorly_determined"]]
    fov = {k: 2 * np.degrees(np.arctan(360 / T.cameras[k].focal)) for k in T.cameras}
    print(f"  long lenses (thesis layout, FOV {min(fov.values()):.0f}-{max(fov.values()):.0f} deg): warned poorly determined for "
          f"{poor} ({len(w)} warnings)")

    # ------------------------------------------------------------------ unknown focal, camera rings
    rings = [(4, 70.0, 0.0, "big_man"), (4, 70.0, 45.0, "big_man"), (5, 55.0, 0.0, "big_man"), (6, 70.0, 0.0, "big_man"),
             (4, 50.0, 0.0, "tall_woman")]
    ring_seeds = range(2) if a.quick else range(4)
    print(f"\nUnknown focal lengths, camera rings around the subject (4-6 views 720x576, 50-70 deg FOV, landmarks "
          f"where visible, sigma = 1.5 px, {len(ring_seeds)} seed(s) each; camrigs.ring + calib_truth): "
          f"a calibration counts as failed with a mean camera rotation error > 5 deg or a focal length off > 50 %")
    variants = (("one", None, False), ("starts", FOCAL_STARTS_DEG, False), ("tie", FOCAL_STARTS_DEG, True))
    for lenses in ("one lens", "mixed lenses"):
        if lenses == "mixed lenses":
            print("  the same rings with every other camera's focal length 0.75 x (a different lens; the tie "
                  "assumes one lens, so this is its adverse case):")
        tot = {k: [0, 0, []] for k, _, _ in variants}
        for n, fov, start, preset in rings:
            cells = []
            for s in ring_seeds:
                rcams = ring(n=n, fov_deg=fov, size=(720, 576), subject_height=1.8, start_deg=start, seed=s)
                if lenses == "mixed lenses":
                    rcams = [Camera(make_K(c.K[0, 0] * (0.75 if i % 2 else 1.0), c.size), c.R, c.t, c.size,
                                    name=c.name) for i, c in enumerate(rcams)]
                TR = make_truth(1.5, seed=s, preset=preset, cameras={c.name: c for c in rcams})
                hr = float(TR.verts[:, 2].max() - TR.verts[:, 2].min())
                out = []
                for key, fs, tie in variants:
                    try:
                        r = calibrate(views_of(TR, TR.observations, focal=False), model_pts, subject_height_m=hr,
                                      model_height_m=g.height(), bundle=True, focal_starts_deg=fs, tie_focal=tie)
                        m = metrics(r.cameras, r.points, TR)
                        fe = max(abs(r.cameras[k].focal / TR.cameras[k].focal - 1) for k in TR.cameras) * 100
                        fail = m["rot"] > 5 or fe > 50
                        out.append(f"{m['rot']:.1f} deg/{fe:.0f} %{'!' if fail else ''}")
                        tot[key][2].append(fe)
                    except MocapError as e:
                        fail = True
                        out.append(f"error ({str(e)[:30]})!")
                    tot[key][0] += int(fail)
                    tot[key][1] += 1
                cells.append(" -> ".join(out))
            print(f"  {n} views, {fov:.0f} deg, first at {start:.0f} deg, {preset}: " + "; ".join(cells))
        print(f"  {lenses}: mean rotation error / worst focal error, fitted start only -> with the focal starts "
              f"{FOCAL_STARTS_DEG} deg -> and the tie of poorly determined focal lengths (TIE_FOCAL): failed "
              + " -> ".join(f"{tot[k][0]}/{tot[k][1]}" for k, _, _ in variants) + "; worst focal error median "
              + " -> ".join(f"{np.median(tot[k][2]):.1f}" for k, _, _ in variants) + " %, mean "
              + " -> ".join(f"{np.mean(tot[k][2]):.1f}" for k, _, _ in variants) + " % (calibrations that converged)")

    # ------------------------------------------------------------------ RBF / stance
    G = g.landmark_positions()
    P = np.array([T.points[n] for n in g.landmarks])
    _, trbf = timed(lambda: warp_rig(g, G, P), 10)
    crbf = LAST_CPU[0]
    (_, info), tst = timed(lambda: build_intermediate(g, T.points, stance=True), 3)
    print(f"\nRBF warp of the {len(g.verts)}-vertex mesh + {g.n_bones} bones: {trbf * 1000:.1f} ms [CPU "
          f"{crbf * 1000:.1f}] (budget 50 ms: "
          f"{'PASS' if trbf <= 0.05 else 'FAIL'}); with stance fit {tst * 1000:.0f} ms "
          f"(stance {info['time_s']['stance'] * 1000:.0f} ms)")
    limb = [g.bone_index(b) for role in ("upper_arm", "forearm", "thigh", "shin") for sd in "lr"
            for b in g.roles[f"{role}_{sd}"]]
    Lt = np.linalg.norm(T.tails - T.heads, axis=1)[limb]
    print("Intermediate model on the true landmarks (arms 40 deg from rest, right leg stepping):")
    for st in (False, True):
        m, inf = build_intermediate(g, T.points, stance=st)
        ve = np.linalg.norm(m.verts - T.verts, axis=1)
        je = np.linalg.norm(m.bone_heads - T.heads, axis=1)[limb]
        Lm = np.linalg.norm(m.bone_tails - m.bone_heads, axis=1)[limb]
        sv = [v["straightness"] for v in inf["bones"].values()]
        print(f"  {'stance fit' if st else 'plain RBF (thesis)':18s}: vertex {ve.mean() * 100:.2f} cm (p95 "
              f"{np.percentile(ve, 95) * 100:.2f}), limb joints {je.mean() * 100:.2f} cm, limb bone length error "
              f"{np.abs(Lm / Lt - 1).mean() * 100:.1f} %, bend of straight bones {np.mean(sv) * 100:.2f} % "
              f"(max {np.max(sv) * 100:.2f} %)")


if __name__ == "__main__":
    main()
