"""capture.json / take.json parsing, validation and round trip (mocap_addon.jobs)."""
import json
import os

import numpy as np
import pytest

from mocap_addon import jobs
from mocap_addon.errors import MocapError


def _png(path, w=160, h=120):
    import cv2
    os.makedirs(os.path.dirname(path), exist_ok=True)
    img = np.zeros((h, w, 3), np.uint8)
    img[10:20, 30:40] = 255
    assert cv2.imwrite(path, img)


def _capture_doc():
    return {
        "format": jobs.CAPTURE_FORMAT,
        "views": [
            {"name": "cam1", "image": "img/cam1.png", "mask": "img/cam1_mask.png", "focal_px": 150.0,
             "principal_point": [79.5, 59.5], "landmarks": {"head_top": [80.25, 10.0], "elbow_l": [100.0, 60.5]}},
            {"name": "cam2", "image": "img/cam2.png", "focal_mm": 35.0, "sensor_width_mm": 36.0,
             "dist": [0.01, 0.0, 0.0, 0.0, 0.0],
             "landmarks": {"head_top": [70.0, 12.0]},
             "camera": {"K": [[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]],
                        "R": [[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]], "t": [0.0, 1.0, 4.0]}},
        ],
        "model_landmarks": {"head_top": 5123, "elbow_l": 10},
        "subject_height_m": 1.8,
        "rig": "Armature",
        "mesh": "Body",
    }


@pytest.fixture()
def capture_dir(tmp_path):
    _png(str(tmp_path / "img" / "cam1.png"))
    _png(str(tmp_path / "img" / "cam1_mask.png"))
    _png(str(tmp_path / "img" / "cam2.png"))
    return tmp_path


def _write(path, doc):
    with open(path, "w") as f:
        json.dump(doc, f)
    return str(path)


def test_capture_load_resolves_paths_and_sizes(capture_dir):
    p = _write(capture_dir / "capture.json", _capture_doc())
    cap = jobs.load_capture(p)
    assert cap.view_names == ["cam1", "cam2"]
    v1, v2 = cap.views
    assert v1.image == str(capture_dir / "img" / "cam1.png") and os.path.isabs(v1.mask)
    assert v1.size == (160, 120)
    assert v1.focal_pixels() == 150.0
    assert v2.focal_pixels() == pytest.approx(35.0 / 36.0 * 160)
    assert v1.landmarks["head_top"] == (80.25, 10.0)
    names, px = v1.landmark_arrays()
    assert names == ["head_top", "elbow_l"] and px.shape == (2, 2) and px.dtype == np.float64
    cam = v2.camera.to_camera(v2.size, name="cam2")
    assert cam.size == (160, 120) and cam.t[2] == 4.0
    assert cap.model_landmarks == {"head_top": 5123, "elbow_l": 10}
    assert cap.rig == "Armature" and cap.subject_height_m == 1.8


def test_capture_round_trip_identical(capture_dir, tmp_path):
    p = _write(capture_dir / "capture.json", _capture_doc())
    cap = jobs.load_capture(p)
    # written next to the original: relative paths and values equal the input document
    out = str(capture_dir / "again.json")
    jobs.write_capture(out, cap)
    with open(out) as f:
        assert json.load(f) == _capture_doc()
    assert jobs.load_capture(out) == cap
    # written in another folder: paths rewritten relative to it, still the same files
    sub = capture_dir / "elsewhere" / "deeper"
    sub.mkdir(parents=True)
    out2 = str(sub / "c.json")
    jobs.write_capture(out2, cap)
    with open(out2) as f:
        assert json.load(f)["views"][0]["image"] == "../../img/cam1.png"
    cap2 = jobs.load_capture(out2)
    assert cap2 == cap
    text1 = open(out2).read()
    jobs.write_capture(out2, cap2)
    assert open(out2).read() == text1


def _err(capture_dir, doc, name="capture.json", **kw):
    p = _write(capture_dir / name, doc)
    with pytest.raises(MocapError) as ei:
        (jobs.load_take if "take" in name else jobs.load_capture)(p, **kw)
    return str(ei.value)


@pytest.mark.parametrize("mutate, key, problem", [
    (lambda d: d.pop("views"), "views", "missing required key"),
    (lambda d: d.pop("format"), "format", "missing"),
    (lambda d: d.update(format="markerless-mocap/take@1"), "format", "expected"),
    (lambda d: d.update(colour="red"), "colour", "unknown key"),
    (lambda d: d["views"][1].update(focus=3), "views[1].focus", "unknown key"),
    (lambda d: d["views"][0].pop("image"), "views[0].image", "missing required key"),
    (lambda d: d["views"][0].update(focal_px="1450"), "views[0].focal_px", "must be a number"),
    (lambda d: d["views"][0].update(focal_px=-3.0), "views[0].focal_px", "must be > 0"),
    (lambda d: d["views"][1].pop("sensor_width_mm"), "views[1].sensor_width_mm", "focal_mm needs"),
    (lambda d: d["views"][0].update(image="img/nope.png"), "views[0].image", "not found"),
    (lambda d: d["views"][0].update(mask="img/nope_mask.png"), "views[0].mask", "not found"),
    (lambda d: d["views"][0]["landmarks"].update(elbow_x=[1.0, 2.0]), "views[0].landmarks.elbow_x",
     "unknown landmark name"),
    (lambda d: d["views"][0]["landmarks"].update(chin=[float("nan"), 2.0]), "views[0].landmarks.chin[0]",
     "finite"),
    (lambda d: d["views"][0]["landmarks"].update(chin=[170.0, 2.0]), "views[0].landmarks.chin",
     "outside the 160x120 image"),
    (lambda d: d["views"][0]["landmarks"].update(chin=[1.0]), "views[0].landmarks.chin", "list of 2 numbers"),
    (lambda d: d["views"][1].update(name="cam1"), "views[1].name", "duplicate view name"),
    (lambda d: d.update(views=[]), "views", "is empty"),
    (lambda d: d["model_landmarks"].update(knee_x=3), "model_landmarks.knee_x", "unknown landmark name"),
    (lambda d: d["model_landmarks"].update(knee_l=-3), "model_landmarks.knee_l", ">= 0"),
    (lambda d: d.update(subject_height_m=180), "subject_height_m", "not a human height"),
    (lambda d: d["views"][1]["camera"].update(R=[[2.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]), "views[1].camera.R",
     "not a rotation"),
    (lambda d: d["views"][1]["camera"].pop("t"), "views[1].camera.t", "missing required key"),
])
def test_capture_malformed(capture_dir, mutate, key, problem):
    d = _capture_doc()
    mutate(d)
    msg = _err(capture_dir, d)
    assert msg.startswith(f"capture.json: {key}: "), msg
    assert problem in msg, msg


def test_capture_not_json_and_missing_file(capture_dir):
    p = capture_dir / "capture.json"
    p.write_text('{"format": "markerless-mocap/capture@1", "views": [')
    with pytest.raises(MocapError, match=r"capture.json: line 1 column \d+: not valid JSON"):
        jobs.load_capture(str(p))
    with pytest.raises(MocapError, match="job file not found"):
        jobs.load_capture(str(capture_dir / "missing.json"))


def test_capture_unreadable_image(capture_dir):
    (capture_dir / "img" / "bad.png").write_bytes(b"not an image at all")
    d = _capture_doc()
    d["views"][0]["image"] = "img/bad.png"
    msg = _err(capture_dir, d)
    assert msg.startswith("capture.json: views[0].image: cannot be read as an image")


def test_image_size_jpeg(tmp_path):
    import cv2
    p = str(tmp_path / "a.jpg")
    cv2.imwrite(p, np.zeros((37, 91, 3), np.uint8))
    assert jobs.image_size(p) == (91, 37)


# ---------------------------------------------------------------------- take
def _frames(tmp_path, n=5, w=80, h=60):
    import cv2
    (tmp_path / "cam2").mkdir(exist_ok=True)
    for i in range(1, n + 1):
        cv2.imwrite(str(tmp_path / "cam2" / f"frame_{i:04d}.png"), np.zeros((h, w, 3), np.uint8))


def _video(path, n=4, w=80, h=64):
    import cv2
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 24.0, (w, h))
    for i in range(n):
        vw.write(np.full((h, w, 3), 20 * i, np.uint8))
    vw.release()


def _take_doc():
    return {
        "format": jobs.TAKE_FORMAT,
        "views": [{"name": "cam1", "video": "cam1.avi", "time_offset_s": 0.04, "fps": 24.0, "scale": 0.5},
                  {"name": "cam2", "frames": "cam2/frame_%04d.png",
                   "landmarks": {"wrist_l": [10.0, 20.0]}}],
        "frame_start": 1, "frame_end": 4,
        "track": ["arm_l", "arm_r"],
        "bones": {"upper_arm_l": "upperarm.L", "forearm_l": ["lowerarm01.L", "lowerarm02.L"]},
        "rig": "Armature",
        "initial_pose": "scene",
        "limits": {"elbow": {"flexion": [0.0, 150.0]}},
        "fixed": ["forearm"],
        "tracking": {"edges": 0.25, "edge_visibility": False, "anchor": 0.5},
    }


@pytest.fixture()
def take_dir(tmp_path):
    _frames(tmp_path)
    _video(tmp_path / "cam1.avi")
    return tmp_path


def test_take_load_and_round_trip(take_dir):
    p = _write(take_dir / "take.json", _take_doc())
    take = jobs.load_take(p)
    assert take.view_names == ["cam1", "cam2"] and take.n_frames == 4
    v1, v2 = take.views
    assert v1.video == str(take_dir / "cam1.avi") and v1.n_frames == 4
    assert v2.frames == str(take_dir / "cam2" / "frame_%04d.png") and v2.n_frames == 4
    assert take.bones == {"upper_arm_l": ["upperarm.L"], "forearm_l": ["lowerarm01.L", "lowerarm02.L"]}
    assert take.roles() == ["upper_arm_l", "forearm_l", "hand_l", "upper_arm_r", "forearm_r", "hand_r"]
    assert take.initial_pose == "scene" and take.limits == {"elbow": {"flexion": (0.0, 150.0)}}
    assert take.fixed == ["forearm"]
    assert take.tracking == {"edges": 0.25, "edge_visibility": False, "anchor": 0.5}   # the tracker's options
    # frame mapping: frame f of a frames view with no offset reads file f; the video is 1 frame ahead
    assert v2.frame_path(3, 24.0).endswith("frame_0003.png")
    assert v1.source_frame(1, 24.0) == 1 and v1.source_frame(3, 24.0) == 3
    out = str(take_dir / "again.json")
    jobs.write_take(out, take)
    with open(out) as f:
        assert json.load(f) == _take_doc()
    assert jobs.load_take(out) == take


@pytest.mark.parametrize("mutate, key, problem", [
    (lambda d: d.pop("frame_end"), "frame_end", "missing required key"),
    (lambda d: d.update(frame_end=0), "frame_end", "zero frames"),
    (lambda d: d.update(frame_start="1"), "frame_start", "must be an integer"),
    (lambda d: d.update(speed=2), "speed", "unknown key"),
    (lambda d: d["views"][0].update(frames="x_%04d.png"), "views[0]", "exactly one of"),
    (lambda d: d["views"][0].update(video="nope.mp4"), "views[0].video", "not found"),
    (lambda d: d["views"][0].update(video="garbage.mp4"), "views[0].video", "cannot be read as a video"),
    (lambda d: d["views"][1].update(frames="cam2/other_%04d.png"), "views[1].frames", "zero frames"),
    (lambda d: d["views"][1].update(frames="cam2/frame.png"), "views[1].frames", "not a frame pattern"),
    (lambda d: d.update(frame_start=50, frame_end=60), "views[1].frames", "matches no file for frames 50-60"),
    (lambda d: d["views"][1]["landmarks"].update(wrist_x=[1.0, 1.0]), "views[1].landmarks.wrist_x",
     "unknown landmark name"),
    (lambda d: d["views"][1].update(name="cam1"), "views[1].name", "duplicate view name"),
    (lambda d: d.update(track=["arm_x"]), "track[0]", "unknown body group"),
    (lambda d: d["bones"].update(elbow="x"), "bones.elbow", "unknown bone role"),
    (lambda d: d["bones"].update(hand_l=3), "bones.hand_l", "bone name"),
    (lambda d: d.update(initial_pose="tpose"), "initial_pose", "must be one of"),
    (lambda d: d["limits"]["elbow"].update(flexion=[150.0, 0.0]), "limits.elbow.flexion", "above upper limit"),
    (lambda d: d["limits"].update(knee={"flexion": [0.0, 90.0]}), "limits.knee.flexion", "unknown joint axis"),
    (lambda d: d.update(fixed=["wrist"]), "fixed", "unknown joint 'wrist'"),
    (lambda d: d["views"][0].update(scale=0), "views[0].scale", "> 0"),
    (lambda d: d.update(tracking=[0.5]), "tracking", "must be an object"),
    (lambda d: d["tracking"].update(edge=0.5), "tracking", "unknown tracking option(s) ['edge']"),
    (lambda d: d["tracking"].update(edges=-1), "tracking.edges", "the weight must be 0 (off) or positive"),
    (lambda d: d["tracking"].update(edge_visibility="yes"), "tracking.edge_visibility", "true or false"),
    (lambda d: d["tracking"].update(cross_view=1.5), "tracking.cross_view", "between 0 (off) and 1"),
    (lambda d: d["tracking"].update(prior_velocity=-0.5), "tracking.prior_velocity", "a fraction between 0"),
    (lambda d: d["tracking"].update(rescue=-5), "tracking.rescue", "0 (off) or positive"),
    (lambda d: d["tracking"].update(rescue_evals=0), "tracking.rescue_evals", "an integer >= 1"),
    (lambda d: d["tracking"].update(skinning="dual_quaternion"), "tracking.skinning", "must be one of linear, rigid"),
    (lambda d: d["tracking"].update(arms=["l"]), "tracking.arms", "\"track\""),
    (lambda d: d["tracking"].update(search=3), "tracking.search", "must be an object of search options"),
])
def test_take_malformed(take_dir, mutate, key, problem):
    (take_dir / "garbage.mp4").write_bytes(b"\x00" * 200)
    d = _take_doc()
    mutate(d)
    msg = _err(take_dir, d, name="take.json")
    assert msg.startswith(f"take.json: {key}"), msg
    assert problem in msg, msg


def test_take_require_views(take_dir):
    take = jobs.load_take(_write(take_dir / "take.json", _take_doc()))
    take.require_views(["cam1", "cam2", "cam3"])
    with pytest.raises(MocapError, match=r"take.json: views\[1\].name: view 'cam2' matches no calibrated camera"):
        take.require_views(["cam1"])
    d = _take_doc()
    d["views"][1]["camera"] = {"K": [[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]],
                               "R": [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], "t": [0, 0, 3.0]}
    take = jobs.load_take(_write(take_dir / "take.json", d))
    take.require_views(["cam1"])  # inline camera: no scene camera needed


def test_error_where_attribute(capture_dir):
    d = _capture_doc()
    d["views"][0]["landmarks"]["elbow_x"] = [1.0, 1.0]
    p = _write(capture_dir / "capture.json", d)
    with pytest.raises(MocapError) as ei:
        jobs.load_capture(p)
    assert ei.value.where == "capture.json:views[0].landmarks.elbow_x"
