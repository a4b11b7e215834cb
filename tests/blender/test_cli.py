"""The batch CLI (issue #9 item 3): ``python mocap_addon/blender/batch.py ...`` in subprocesses.

One tiny synthetic job (small_man, 6 stills at 180x144, a 4-frame 160x128 take, 2 Cycles samples) is
generated once per session through ``batch.py synth`` and then driven through build-model -> track ->
export.  Malformed job files must give exit code 2 and one line naming the file, key and problem; an
internal failure exit code 1 with a traceback; and a failed or killed run must leave the output path
as it was.
"""
import json
import math
import os
import shutil
import signal
import sys
import time

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cli_util as C  # noqa: E402

pytest.importorskip("bpy")  # the subprocesses need it; the test process itself never imports it

FRAMES = 4


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def res(tmp_path_factory):
    """A BLENDER_USER_RESOURCES sandbox for every subprocess."""
    return tmp_path_factory.mktemp("cli_user_resources")


@pytest.fixture(scope="module")
def job(tmp_path_factory, res):
    """``batch.py synth`` once: the capture/take pair every test uses (~7 s on an idle 2-core box)."""
    d = tmp_path_factory.mktemp("cli_job")
    t = time.perf_counter()
    r = C.run_cli(["synth", "--out", d, "--preset", "small_man", "--seed", "1", "--size", "180x144",
                   "--frames", FRAMES, "--video-scale", 160 / 180, "--samples", 2, "--video-samples", 1], res,
                  timeout=600)
    print(f"synth: {time.perf_counter() - t:.1f} s")
    assert r.returncode == 0, r.stderr[-3000:]
    for name in ("capture.json", "take.json", "truth.json", "generic.blend", "cam1.png", "cam1_mask.png"):
        assert os.path.isfile(d / name), name
    with open(d / "take.json") as f:
        take = json.load(f)
    assert take["frame_end"] - take["frame_start"] + 1 == FRAMES
    return d


@pytest.fixture(scope="module")
def built(job, tmp_path_factory, res):
    """``build-model --scene generic.blend --capture capture.json --out subject.blend`` (default report)."""
    out = tmp_path_factory.mktemp("cli_out")
    t = time.perf_counter()
    r = C.run_cli(["build-model", "--scene", job / "generic.blend", "--capture", job / "capture.json",
                   "--out", out / "subject.blend"], res)
    print(f"build-model: {time.perf_counter() - t:.1f} s")
    assert r.returncode == 0, r.stderr[-3000:]
    shutil.copy(out / "report.json", out / "report_build.json")  # track writes report.json beside too
    return out, r


@pytest.fixture(scope="module")
def tracked(job, built, res):
    out, _ = built
    t = time.perf_counter()
    r = C.run_cli(["track", "--scene", out / "subject.blend", "--take", job / "take.json",
                   "--out", out / "tracked.blend", "--report", out / "report_track.json"], res)
    print(f"track: {time.perf_counter() - t:.1f} s")
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r


# ---------------------------------------------------------------------------- 1. end to end
def test_build_model_writes_blend_and_calibration_report(built, job):
    out, r = built
    assert (out / "subject.blend").stat().st_size > 100_000
    assert not C.tmp_leftovers(out)
    assert "Traceback" not in r.stderr
    progress = [ln for ln in r.stderr.splitlines() if ln.startswith("[mocap ")]
    assert len(progress) >= 4 and any("calibrat" in ln for ln in progress)
    with open(out / "report_build.json") as f:
        rep = json.load(f)
    with open(job / "capture.json") as f:
        views = [v["name"] for v in json.load(f)["views"]]
    assert rep["command"] == "build-model"
    cal = rep["calibration"]
    assert sorted(cal["view_errors_px"]) == sorted(views)
    assert all(math.isfinite(e) and 0 <= e < 3.0 for e in cal["view_errors_px"].values())
    lm = cal["landmark_errors_px"]
    assert len(lm) >= 20 and "head_top" in lm
    assert rep["given"]["focal_given"] == {v: True for v in views}   # what was given, not solved
    assert set(rep["refine"]["views"]) == set(views)                  # silhouette errors per view
    # report.json gets the permissions of any other output (mkstemp's 0600 was a bug)
    mask = os.umask(0)
    os.umask(mask)
    assert os.stat(out / "report.json").st_mode & 0o777 == 0o666 & ~mask


def test_track_keys_frames_and_reports_angles(tracked, job):
    out, r = tracked
    assert (out / "tracked.blend").stat().st_size > 100_000
    frame_lines = [ln for ln in r.stderr.splitlines() if ln.startswith("[mocap ") and "frame " in ln]
    assert len(frame_lines) == FRAMES                                  # one progress line per frame
    with open(out / "report_track.json") as f:
        rep = json.load(f)["tracking"]
    assert rep["frames_tracked"] == FRAMES and len(rep["frames"]) == FRAMES
    assert rep["edge_weight_by_visibility"] is True                    # the tracker's default
    assert [fr["frame"] for fr in rep["frames"]] == list(range(1, FRAMES + 1))
    for fr in rep["frames"]:
        for side in "lr":
            ang = fr["angles_deg"][side]
            assert math.isfinite(ang["elbow_flexion"]) and math.isfinite(ang["shoulder_elevation"])
    assert not C.tmp_leftovers(out)


def _bvh_motion(path):
    with open(path) as f:
        lines = f.read().splitlines()
    i = lines.index("MOTION")
    n = int(lines[i + 1].split(":")[1])
    rows = [ln.split() for ln in lines[i + 3:] if ln.strip()]
    n_channels = sum(int(ln.split()[1]) for ln in lines[:i] if ln.strip().startswith("CHANNELS"))
    return lines, n, rows, n_channels


def test_export_bvh_and_fbx(tracked, job, res):
    out, _ = tracked
    r = C.run_cli(["export", "--scene", out / "tracked.blend", "--out", out / "x.bvh",
                   "--report", out / "report_bvh.json"], res)
    assert r.returncode == 0, r.stderr[-3000:]
    lines, n, rows, n_channels = _bvh_motion(out / "x.bvh")
    assert lines[0] == "HIERARCHY" and n == FRAMES and len(rows) == FRAMES
    with open(job / "take.json") as f:
        fps = json.load(f)["fps"]
    frame_time = float(lines[lines.index("MOTION") + 2].split(":")[1])
    assert abs(frame_time - 1 / fps) < 1e-5, (frame_time, fps)    # the take's clock, not Blender's 24 fps
    assert all(len(row) == n_channels for row in rows)
    assert any("upperarm01.L" in ln for ln in lines)
    motion = np.array(rows, float)
    assert np.ptp(motion, axis=0).max() > 0.1                           # the arms move
    with open(out / "report_bvh.json") as f:
        rep = json.load(f)
    assert rep["rig"].endswith("_subject") and (rep["frame_start"], rep["frame_end"]) == (1, FRAMES)

    r = C.run_cli(["export", "--scene", out / "tracked.blend", "--out", out / "x.fbx",
                   "--report", out / "report_fbx.json"], res)
    assert r.returncode == 0, r.stderr[-3000:]
    with open(out / "x.fbx", "rb") as f:
        head = f.read(20)
    assert head.startswith(b"Kaydara FBX Binary") and (out / "x.fbx").stat().st_size > 10_000
    assert not C.tmp_leftovers(out)


def test_tracked_blend_holds_the_architecture_contents(tracked, job, res):
    out, _ = tracked
    d = C.dump_blend(out / "tracked.blend", res)
    objs = d["objects"]
    with open(job / "capture.json") as f:
        views = [v["name"] for v in json.load(f)["views"]]
    mocap = set(d["collections"]["Mocap"])
    cams = {n: o for n, o in objs.items() if o["type"] == "CAMERA" and o["mocap_view"]}
    assert sorted(o["mocap_view"] for o in cams.values()) == sorted(views)
    for n, o in cams.items():
        assert n in mocap
        assert o["backgrounds"] and all(p.startswith("//") for p in o["backgrounds"]), o["backgrounds"]
        assert all(o["backgrounds_exist"]), (n, o["backgrounds"])
    generic = "MakeHuman"
    for stage in ("intermediate", "subject"):
        arm = f"{generic}_{stage}"
        assert objs[arm]["type"] == "ARMATURE" and arm in mocap
        meshes = [n for n, o in objs.items() if o["type"] == "MESH" and arm in o.get("armature", [])]
        assert len(meshes) == 1 and meshes[0] in mocap and objs[meshes[0]]["n_verts"] == 13380
    # the generic model untouched: same vertices as the sample rig, no keys
    gmesh = [n for n, o in objs.items() if o["type"] == "MESH" and o.get("armature") == [generic]]
    assert len(gmesh) == 1
    assert objs[gmesh[0]]["max_dev_from_sample_m"] < 1e-5
    assert objs[generic]["n_fcurves"] == 0
    assert generic not in mocap
    # the subject is shaped (not a copy of the generic) and keyed on every frame
    subj_mesh = [n for n, o in objs.items() if o["type"] == "MESH" and o.get("armature") == [f"{generic}_subject"]][0]
    assert objs[subj_mesh]["max_dev_from_sample_m"] > 0.01
    subj = objs[f"{generic}_subject"]
    assert subj["keyed_frames"] == [float(f) for f in range(1, FRAMES + 1)]
    assert any(".L" in b for b in subj["keyed_bones"]) and any(".R" in b for b in subj["keyed_bones"])


def test_track_with_the_background_term_and_anchor_weight(built, job, res):
    out, _ = built
    # tracker options in the take file, the flags over them (--forearm-edge-gain 4 over its 3)
    with open(job / "take.json") as f:
        doc = json.load(f)
    doc["tracking"] = {"edge_visibility": False, "forearm_edge_gain": 3, "edges": 0.5, "cross_view": 0.25,
                      "skinning": "linear", "prior_velocity": 0.25, "rescue": 3.0, "rescue_evals": 12}
    with open(job / "take_options.json", "w") as f:
        json.dump(doc, f)
    r = C.run_cli(["track", "--scene", out / "subject.blend", "--take", job / "take_options.json", "--frames", "1:3",
                   "--background", "40", "--anchor", "0.5", "--anchor-keyframes", "4", "--region", "0.2",
                   "--stills", "first", "--anchor-detail", "0.5", "--forearm-edge-gain", "4", "--cross-view", "0.75",
                   "--skinning", "rigid", "--prior-velocity", "1", "--rescue", "0.001",
                   "--out", out / "tracked_bg.blend", "--report", out / "report_bg.json"], res)
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.load(open(out / "report_bg.json"))
    assert rep["tracking"]["background_weight"] == 40.0 and rep["tracking"]["frames_tracked"] == 3
    assert rep["tracking"]["anchor_weight"] == 0.5 and rep["tracking"]["anchor_keyframes"] == 4
    assert rep["tracking"]["region_weight"] == 0.2
    # the capture photos' texture in the anchor: every calibrated still of the built subject
    with open(job / "capture.json") as f:
        views = sorted(v["name"] for v in json.load(f)["views"])
    assert rep["tracking"]["stills"] == "first" and sorted(rep["tracking"]["still_views"]) == views
    assert rep["tracking"]["anchor_detail"] == 0.5
    assert rep["tracking"]["edge_weight_by_visibility"] is False    # the take's (default on)
    assert rep["tracking"]["forearm_edge_weight"] == 2.0            # 0.5 x the flag's 4, not the take's 3
    assert rep["tracking"]["cross_view_weight"] == 0.75             # the flag's, not the take's 0.25
    assert rep["tracking"]["skinning"] == "rigid"                   # the flag's, not the take's linear
    assert rep["tracking"]["prior_velocity"] == 1.0                 # the flag's, not the take's 0.25
    assert rep["tracking"]["rescue"] == 0.001 and rep["tracking"]["rescue_evals"] == 12   # the flag's; the take's
    fr = rep["tracking"]["frames"]
    assert all(set(f["arm_criterion"]) == {"l", "r"} for f in fr) and not fr[0]["rescued"]   # no history yet
    assert rep["tracking"]["frames_rescued"] == {s: sum(s in f["rescued"] for f in fr) for s in "lr"}
    assert rep["tracking"]["anchor_frames"][:1] == [1]   # the first frame's texture is always the first keyframe


def test_track_apply_to_generic_keys_the_generic_rig(built, job, res):
    out, _ = built
    r = C.run_cli(["track", "--scene", out / "subject.blend", "--take", job / "take.json", "--frames", "1:2",
                   "--apply-to-generic", "--out", out / "tracked_generic.blend",
                   "--report", out / "report_generic.json"], res)
    assert r.returncode == 0, r.stderr[-3000:]
    d = C.dump_blend(out / "tracked_generic.blend", res)
    gen, subj = d["objects"]["MakeHuman"], d["objects"]["MakeHuman_subject"]
    assert subj["keyed_frames"] == [1.0, 2.0]                 # --frames 1:2 overrides the take
    assert gen["keyed_frames"] == [1.0, 2.0] and any("arm" in b for b in gen["keyed_bones"])
    gmesh = [o for o in d["objects"].values() if o["type"] == "MESH" and o.get("armature") == ["MakeHuman"]][0]
    assert gmesh["max_dev_from_sample_m"] < 1e-5             # keyed, but its rest mesh is untouched


# ---------------------------------------------------------------------------- 2. bad input -> exit 2
def _one_error_line(r, *needles):
    """Exit 2, no traceback, exactly one line on stderr besides progress, containing every needle."""
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr
    lines = C.error_lines(r.stderr)
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("error: "), line
    for n in needles:
        assert n in line, (n, line)
    print(line)  # shown with -s
    return line


def _capture_case(job, name, fn):
    return C.edit_json(job / "capture.json", job / name, fn)


def _take_case(job, name, fn):
    return C.edit_json(job / "take.json", job / name, fn)


def _del(keys):
    def f(d):
        obj = d
        for k in keys[:-1]:
            obj = obj[k]
        del obj[keys[-1]]
    return f


def _set(keys, value):
    def f(d):
        obj = d
        for k in keys[:-1]:
            obj = obj[k]
        obj[keys[-1]] = value
    return f


CAPTURE_CASES = {
    "missing_image_key": (_del(["views", 0, "image"]), ["views[0].image", "missing required key"]),
    "missing_views": (_del(["views"]), ["views", "missing required key"]),
    "unknown_key": (_set(["views", 1, "colour"], "red"), ["views[1].colour", "unknown key"]),
    "unknown_top_key": (_set(["subject_weight_kg"], 70), ["subject_weight_kg", "unknown key"]),
    "wrong_type_focal": (_set(["views", 0, "focal_px"], "long"), ["views[0].focal_px", "must be a number"]),
    "wrong_type_landmark": (_set(["views", 2, "landmarks", "head_top"], [1.0]),
                            ["views[2].landmarks.head_top"]),
    "wrong_type_views": (_set(["views"], {"cam1": {}}), ["views", "list"]),
    "missing_image_file": (_set(["views", 0, "image"], "no_such_photo.png"),
                           ["views[0].image", "not found", "no_such_photo.png"]),
    "unknown_landmark": (_set(["views", 0, "landmarks", "elbow_x"], [10.0, 10.0]),
                         ["views[0].landmarks.elbow_x", "unknown landmark"]),
}


@pytest.mark.parametrize("case", sorted(CAPTURE_CASES))
def test_malformed_capture_exit_2_one_line(case, job, res, tmp_path):
    fn, needles = CAPTURE_CASES[case]
    name = f"bad_{case}.json"
    path = _capture_case(job, name, fn)
    r = C.run_cli(["build-model", "--scene", job / "generic.blend", "--capture", path,
                   "--out", tmp_path / "s.blend"], res)
    _one_error_line(r, name, *needles)
    assert not os.listdir(tmp_path)                           # nothing written


def test_capture_not_json_and_not_found(job, res, tmp_path):
    bad = job / "bad_not_json.json"
    bad.write_text('{"format": "markerless-mocap/capture@1", "views": [}')
    r = C.run_cli(["build-model", "--capture", bad, "--out", tmp_path / "s.blend"], res)
    _one_error_line(r, "bad_not_json.json", "not valid JSON", "line 1")
    r = C.run_cli(["build-model", "--capture", job / "nothere.json", "--out", tmp_path / "s.blend"], res)
    _one_error_line(r, "nothere.json", "not found")
    r = C.run_cli(["build-model", "--scene", job / "nothere.blend", "--capture", job / "capture.json",
                   "--out", tmp_path / "s.blend"], res)
    _one_error_line(r, "--scene", "nothere.blend")
    r = C.run_cli(["build-model", "--capture", job / "capture.json", "--out", tmp_path / "s.txt"], res)
    _one_error_line(r, "--out", "s.txt", ".blend")


def _garbage_video(d):
    (d / "garbage.mp4").write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())

    def f(doc):
        doc["views"][0].pop("frames")
        doc["views"][0]["video"] = "garbage.mp4"
    return f


TAKE_CASES = {
    "unreadable_video": (_garbage_video, ["views[0].video", "garbage.mp4"]),
    "zero_frames": (lambda d: _set(["views", 1, "frames"], "empty/frame_%04d.png"),
                    ["views[1].frames", "matches no file", "zero frames"]),
    "frame_end_before_start": (lambda d: _set(["frame_end"], 0), ["frame_end", "before frame_start"]),
    "missing_frame_start": (lambda d: _del(["frame_start"]), ["frame_start", "missing required key"]),
    "unknown_view_key": (lambda d: _set(["views", 0, "lens"], 35), ["views[0].lens", "unknown key"]),
    "wrong_type_fps": (lambda d: _set(["views", 0, "fps"], "fast"), ["views[0].fps", "must be a number"]),
    "unknown_track_group": (lambda d: _set(["track"], ["arm_l", "tail"]), ["track[1]", "tail"]),
    "view_matches_no_camera": (lambda d: _set(["views", 0, "name"], "nope"), ["views[0].name", "nope"]),
}


@pytest.mark.parametrize("case", sorted(TAKE_CASES))
def test_malformed_take_exit_2_one_line(case, job, built, res, tmp_path):
    out, _ = built
    make, needles = TAKE_CASES[case]
    name = f"bad_take_{case}.json"
    path = _take_case(job, name, make(job))
    r = C.run_cli(["track", "--scene", out / "subject.blend", "--take", path, "--out", tmp_path / "t.blend"], res)
    line = _one_error_line(r, name, *needles)
    if case == "view_matches_no_camera":
        assert "cam" in line.split("nope", 1)[1]               # says which cameras there are
    assert not os.listdir(tmp_path)


@pytest.mark.parametrize("frames", ["1-3", "a:b", "3"])
def test_bad_frames_option(frames, job, built, res, tmp_path):
    out, _ = built
    r = C.run_cli(["track", "--scene", out / "subject.blend", "--take", job / "take.json", "--frames", frames,
                   "--out", tmp_path / "t.blend"], res)
    _one_error_line(r, "--frames", repr(frames), "START:END")
    assert not os.listdir(tmp_path)


@pytest.mark.parametrize("frames,needles", [("3:2", ["--frames '3:2'", "before START", "zero frames"]), ("1:99", ["cam3", "frame 5", "missing"])])
def test_frames_outside_the_take(frames, needles, job, built, res, tmp_path):
    out, _ = built
    r = C.run_cli(["track", "--scene", out / "subject.blend", "--take", job / "take.json", "--frames", frames,
                   "--out", tmp_path / "t.blend"], res)
    _one_error_line(r, *needles)
    assert not os.listdir(tmp_path)


@pytest.mark.parametrize("argv,needles", [
    (["frobnicate"], ["invalid choice", "frobnicate", "build-model"]),
    ([], ["required", "command"]),
    (["build-model", "--capture", "c.json", "--out", "s.blend", "--bogus"], ["unrecognized arguments", "--bogus"]),
    (["build-model", "--out", "s.blend"], ["required", "--capture"]),
    (["track", "--take", "t.json", "--out", "t.blend", "--method", "magic"], ["--method", "magic"]),
    (["track", "--take", "t.json", "--out", "t.blend", "--background", "-1"], ["--background -1", "0 (off) or positive"]),
    (["track", "--take", "t.json", "--out", "t.blend", "--anchor", "1.5"], ["--anchor 1.5", "between 0 (off) and 1"]),
    (["track", "--take", "t.json", "--out", "t.blend", "--anchor-keyframes", "0"], ["--anchor-keyframes 0", "integer >= 1"]),
    (["track", "--take", "t.json", "--out", "t.blend", "--region", "2"], ["--region 2", "between 0 (off) and 1"]),
    (["track", "--take", "t.json", "--out", "t.blend", "--anchor-detail", "2"], ["--anchor-detail 2", "between 0 (off) and 1"]),
    (["track", "--take", "t.json", "--out", "t.blend", "--stills", "all"], ["--stills", "invalid choice"]),
    (["export", "--scene", "x.blend"], ["required", "--out"]),
])
def test_bad_command_line_exit_2(argv, needles, res, tmp_path):
    r = C.run_cli(argv, res)
    _one_error_line(r, *needles)


def test_help_exits_0(res):
    r = C.run_cli(["--help"], res)
    assert r.returncode == 0 and "build-model" in r.stdout and "Traceback" not in r.stderr
    r = C.run_cli(["synth", "--help"], res)
    assert r.returncode == 0 and "--preset" in r.stdout


# ---------------------------------------------------------------------------- 3. output path safety
OLD = b"an existing output the user cares about\n" * 100


def test_failed_build_leaves_output_untouched(job, res, tmp_path):
    out = tmp_path / "out.blend"
    out.write_bytes(OLD)
    bad = _capture_case(job, "bad_fail_untouched.json", _set(["views", 0, "image"], "gone.png"))
    r = C.run_cli(["build-model", "--scene", job / "generic.blend", "--capture", bad, "--out", out], res)
    _one_error_line(r, "gone.png")
    assert out.read_bytes() == OLD and C.tmp_leftovers(tmp_path) == []


def test_save_failure_mid_write_leaves_output_untouched(job, res, tmp_path):
    """The rename step fails after the whole temporary .blend was written: exit 1, out.blend unchanged and
    the temporary file removed."""
    out = tmp_path / "out.blend"
    out.write_bytes(OLD)
    body = f"""
import types
real = output.os
def boom(src, dst):
    raise OSError(28, "No space left on device (injected by the test)")
output.os = types.SimpleNamespace(**{{k: getattr(real, k) for k in dir(real) if not k.startswith("__")}})
output.os.replace = boom
output.os.path = real.path
code = batch.main(["build-model", "--scene", {str(job / "generic.blend")!r}, "--capture",
                   {str(job / "capture.json")!r}, "--out", {str(out)!r}, "--report", {str(tmp_path / "rep.json")!r},
                   "--stage", "intermediate"])
print("RETURNED", code)
sys.exit(code)
"""
    r = C.run_wrapper(body, res, tmp_path.parent)
    assert r.returncode == 1 and "RETURNED 1" in r.stdout, r.stderr[-3000:]
    assert "Traceback" in r.stderr and "No space left on device" in r.stderr
    assert out.read_bytes() == OLD
    assert C.tmp_leftovers(tmp_path) == []


def _kill_on(job, res, tmp_path, marker, mid_write=False):
    out = tmp_path / "out.blend"
    out.write_bytes(OLD)
    p = C.popen_cli(["build-model", "--scene", job / "generic.blend", "--capture", job / "capture.json",
                     "--out", out], res)
    seen = []
    t0 = time.perf_counter()
    try:
        for ln in p.stderr:
            seen.append(ln.rstrip())
            if marker in ln:
                break
        else:
            pytest.fail(f"never saw {marker!r}:\n" + "\n".join(seen[-20:]))
        if mid_write:  # wait until Blender is writing the temporary file (non-empty, or its "@" twin)
            deadline = time.perf_counter() + 60
            while p.poll() is None and time.perf_counter() < deadline:
                if any(n.endswith("@") or (tmp_path / n).stat().st_size > 0 for n in C.tmp_leftovers(tmp_path)):
                    break
                time.sleep(0.002)
            assert p.poll() is None, "the run finished before the temporary file was seen"
            seen.append("writing: " + ", ".join(f"{n} {(tmp_path / n).stat().st_size} B"
                                                for n in C.tmp_leftovers(tmp_path)))
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p.stderr.close()
    assert p.returncode == -signal.SIGKILL
    return out, time.perf_counter() - t0, seen


def test_killed_mid_work_leaves_output_untouched(job, res, tmp_path):
    out, t, seen = _kill_on(job, res, tmp_path, "refining with silhouettes")
    assert not any("saving" in ln for ln in seen)
    assert out.read_bytes() == OLD
    assert C.tmp_leftovers(tmp_path) == []                   # killed before any save began
    print(f"killed after {t:.1f} s")


def test_killed_while_saving_leaves_output_untouched(job, res, tmp_path):
    """SIGKILL while Blender writes the temporary .blend: the output path still holds the old bytes (the
    partial temporary file beside it cannot be cleaned up after SIGKILL; it is not at the output path)."""
    out, t, seen = _kill_on(job, res, tmp_path, "saving ", mid_write=True)
    assert out.read_bytes() == OLD
    assert seen[-1].startswith("writing: .tmp-")
    print(f"killed after {t:.1f} s, {seen[-1]}; left behind: {C.tmp_leftovers(tmp_path)}")


# ---------------------------------------------------------------------------- 4. internal failure -> 1
def test_internal_error_exit_1_with_traceback_and_main_returns(job, res, tmp_path):
    out = tmp_path / "out.blend"
    out.write_bytes(OLD)
    body = f"""
def broken(args, progress):
    progress("about to fail")
    raise RuntimeError("injected failure in cmd_build_model")
original, pipeline.cmd_build_model = pipeline.cmd_build_model, broken
code = batch.main(["build-model", "--capture", {str(job / "capture.json")!r}, "--out", {str(out)!r}])
print("RETURNED", code, flush=True)
pipeline.cmd_build_model = original
code2 = batch.main(["build-model", "--capture", {str(job / "nothere.json")!r}, "--out", {str(out)!r}])
print("RETURNED", code2, flush=True)
"""
    r = C.run_wrapper(body, res, tmp_path.parent)
    assert r.returncode == 0, r.stderr[-3000:]                # main returned both times, never raised
    assert r.stdout.count("RETURNED") == 2 and "RETURNED 1" in r.stdout and "RETURNED 2" in r.stdout
    assert "Traceback (most recent call last)" in r.stderr
    assert "RuntimeError: injected failure in cmd_build_model" in r.stderr
    assert "internal error (exit code 1)" in r.stderr
    assert out.read_bytes() == OLD


def test_scene_that_is_not_a_blend_is_bad_input(res, tmp_path):
    """Blender's loader raises RuntimeError on a non-.blend ``--scene``; that is bad input (exit 2)."""
    fake = tmp_path / "fake.blend"
    fake.write_bytes(b"not a blend file at all")
    r = C.run_cli(["export", "--scene", fake, "--out", tmp_path / "x.bvh"], res)
    _one_error_line(r, "--scene", "fake.blend", "cannot open")
    assert not (tmp_path / "x.bvh").exists()


# ---------------------------------------------------------------------------- demo (opt-in: ~30 s idle)
@pytest.mark.skipif(not os.environ.get("MOCAP_TEST_DEMO"),
                    reason="demo --quick takes ~30 s on an idle 2-core machine; set MOCAP_TEST_DEMO=1")
def test_demo_quick_outputs_and_truth_read_only_when_scoring(res, tmp_path):
    """``batch.main(["demo", "--quick"])``: the outputs exist, and truth.json / truth_mesh.npz are not
    opened for reading between the start of build-model (stage 2/5) and the scoring stage (5/5)."""
    out = tmp_path / "demo"
    body = f"""
import builtins, json
stage = ["start"]
reads = []
real_open, real_progress = builtins.open, batch.progress
def spy_open(file, mode="r", *a, **k):
    name = str(file)
    if os.path.basename(name) in ("truth.json", "truth_mesh.npz") and not any(c in mode for c in "wax+"):
        reads.append([os.path.basename(name), stage[0]])
    return real_open(file, mode, *a, **k)
def spy_progress(msg):
    if len(msg) > 3 and msg[1] == "/" and msg[3] == " ":
        stage[0] = msg[:3]
    real_progress(msg)
builtins.open = spy_open
batch.progress = spy_progress
code = batch.main(["demo", "--quick", "--out", {str(out)!r}])
builtins.open = real_open
print("READS " + json.dumps(reads), flush=True)
sys.exit(code)
"""
    t = time.perf_counter()
    r = C.run_wrapper(body, res, tmp_path, timeout=600)
    print(f"demo --quick: {time.perf_counter() - t:.1f} s")
    assert r.returncode == 0, r.stderr[-3000:]
    reads = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("READS "))[6:])
    assert reads and all(st in ("start", "1/5", "5/5") for _, st in reads), reads
    assert any(st == "5/5" for _, st in reads)                 # scoring did read it
    for name in ("demo.blend", "subject.blend", "demo.bvh", "report.json", "angles.png"):
        assert (out / name).stat().st_size > 0, name
    assert [n for n in os.listdir(out / "overlays") if n.endswith(".png")]
    with open(out / "report.json") as f:
        rep = json.load(f)
    assert {"score", "timings_s", "outputs", "build", "track"} <= set(rep)
    assert "errors against the synthetic ground truth" in r.stdout
    d = C.dump_blend(out / "demo.blend", res)
    assert d["objects"]["MakeHuman_subject"]["keyed_frames"]


def test_extension_cli_command_shares_main(job, res, tmp_path):
    """Registering the extension registers ``markerless_mocap`` with ``bpy.utils.register_cli_command``
    (``blender -c markerless_mocap ...``); its callback is ``batch.main`` with the same exit codes."""
    body = f"""
import bpy
seen = {{}}
real = bpy.utils.register_cli_command
def spy(name, fn):
    seen[name] = fn
    return real(name, fn)
bpy.utils.register_cli_command = spy
mod.register()
fn = seen["markerless_mocap"]
print("CODES", fn(["--help"]), fn(["frobnicate"]),
      fn(["build-model", "--capture", {str(job / "nothere.json")!r}, "--out", {str(tmp_path / "s.blend")!r}]),
      flush=True)
mod.unregister()
"""
    r = C.run_wrapper(body, res, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "CODES 0 2 2" in r.stdout, r.stdout[-2000:]
    assert "error: nothere.json: job file not found" in r.stderr
