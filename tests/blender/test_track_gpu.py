"""End to end on real pixels: Cycles footage (not the tracker's renderer) -> GPU part renderer ->
simplex annealing tracker.  Small: 32 frames at 160x120, two views, true cameras, pre-positioned
start from noisy first-frame clicks (never the true pose), the tracker's default options (the anchor
holding the 6 capture stills' texture)."""
import os
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
cv2 = pytest.importorskip("cv2")
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path[:0] = [os.path.join(ROOT, "bench")]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from tracker_footage import footage
    return footage(n_frames=32, size=(160, 120), samples=4, motion="elbow_flexion", views=("cam3", "cam5"),
                   out_dir=os.path.join(ROOT, "artifacts", "tracker_test_clip"), log=lambda m: None)


def test_tracks_elbow_on_cycles_footage(clip):
    import tracker as bench
    from mocap_addon.anneal import AnnealOptions
    from mocap_addon.blender.gpu_render import GPUPartRenderer
    from mocap_addon.prepose import prepose
    from mocap_addon.skeleton import identity_pose
    from mocap_addon.texture import TextureLearner
    from mocap_addon.tracker import TrackOptions, run, track

    rig, cams, truth = clip["rig"], clip["video"], clip["poses"]
    clicks = bench.first_frame_clicks(rig, cams, truth[0], sigma=0.5)
    pre = prepose(rig, cams, clicks, identity_pose(rig))
    from mocap_addon.blender.track_io import OCCLUSION_PENALTY

    r = GPUPartRenderer(rig, cams, rigid=TrackOptions().skinning == "rigid",   # what the CLI and the operator use
                        occlusion_penalty=OCCLUSION_PENALTY)
    learner = TextureLearner(cams, r.faces, rig.vertex_parts(), every=10)

    def frames():
        for f in clip["frames"]:
            yield int(f), {c.name: cv2.cvtColor(cv2.imread(clip["pattern"][c.name] % int(f)), cv2.COLOR_BGR2RGB)
                           for c in cams}

    opt = TrackOptions(search=AnnealOptions(method="sa", max_evals=80, seed=0))
    # the anchor's capture-stills texture, as the CLI gives it (the clip's 6 stills of the subject's stance)
    stills = bench.stills_texture(rig, r, clip["stills"], clip)
    assert len(stills.images) >= 4 and stills.owner.max() >= 0     # the video cameras' own stills among them
    res = run(track(r, rig, frames(), pre.pose, opt, textures=learner, still_textures=stills))
    poses = np.array([f.pose for f in res.frames])
    got = bench.score(rig, truth, poses, "lr")
    held = bench.score(rig, truth, np.repeat(pre.pose[None], len(truth), 0), "lr")   # no tracking
    flex = [bench.arm_vectors(rig, P, "l")[1] for P in truth]
    assert max(flex) - min(flex) > 60                     # the elbow really moves
    # the right arm is seen by both cameras (the left one hides behind the body in the side view,
    # which makes it a one-view problem: reported by bench/tracker.py, not asserted here)
    assert got["r"]["elbow"] < 6.0, got
    assert got["r"]["elbow"] < 0.4 * held["r"]["elbow"], (got, held)
    assert got["r"]["swing"] < 6.0, got
    assert got["r"]["elbow_max"] < 15 and got["r"]["swing_max"] < 15, got   # twist: see bench (160x120 is too coarse)
    assert all(f.n_evals > 0 for f in res.frames)
