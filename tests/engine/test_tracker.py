"""The chapter-7 tracking loop on a mock renderer (criterion = vertex reprojection distance)."""
import numpy as np
import pytest

from mocap_addon.anneal import AnnealOptions
from mocap_addon.errors import MocapError
from mocap_addon.joints import ArmDofs
from mocap_addon.rig import PARTS
from mocap_addon.skeleton import axis_angle, identity_pose
from mocap_addon.tracker import TrackOptions, run, track

from _tracker_mock import MockRenderer, frame_images, two_cameras

N = 8


def truth_motion(rig, n=N):
    """Smooth motion of both arms: params over time (n, side, 5) and poses."""
    arms = {s: ArmDofs(rig, s) for s in "lr"}
    t = np.linspace(0, 1, n)
    P = {}
    for k, s in enumerate("lr"):
        P[s] = np.stack([np.radians(-10 + 25 * t), np.radians(5 + 10 * t * (1 - 2 * k)), np.radians(-20 + 30 * t),
                         np.radians(40 + 50 * t), np.radians(-30 + 60 * t)], axis=1)
    poses = {}
    for i in range(n):
        pose = identity_pose(rig)
        for s in "lr":
            pose = arms[s].apply(pose, P[s][i])[0]
        poses[i] = pose
    return arms, P, poses


@pytest.fixture(scope="module")
def setup(sample_rig):
    cams = two_cameras(sample_rig)
    arms, P, poses = truth_motion(sample_rig)
    start = identity_pose(sample_rig)     # pre-positioned guess: off by several degrees, never the truth
    for s in "lr":
        start = arms[s].apply(start, P[s][0] + np.radians([6, -5, 8, -7, 10]))[0]
    return cams, arms, P, poses, start


@pytest.mark.parametrize("method", ["sa", "nm", "cmaes"])
def test_tracks_both_arms(setup, sample_rig, method):
    cams, arms, P, poses, start = setup
    r = MockRenderer(sample_rig, cams, poses)
    opt = TrackOptions(search=AnnealOptions(method=method, max_evals=250, seed=3))
    gen = track(r, sample_rig, frame_images(cams, N), start, opt, n_frames=N)
    progress = []
    try:
        while True:
            progress.append(next(gen))
    except StopIteration as stop:
        res = stop.value
    assert len(progress) == N and len(res.frames) == N
    assert [p.result.frame for p in progress] == list(range(1, N + 1))
    for fr in res.frames[2:]:
        for s in "lr":
            err = np.degrees(np.abs(fr.params[s] - P[s][fr.frame - 1]))
            assert err[3] < 1.5, (method, fr.frame, s, err)      # elbow
            assert err[:2].max() < 2.0, (method, fr.frame, s, err)
            assert err[4] < 5.0, (method, fr.frame, s, err)      # forearm twist
        assert set(fr.criterion) == {"upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r"}
        n_scan = 2 * 15 * opt.scan   # the forearm searches' start grids (SCAN_GRID_DEG)
        assert fr.n_evals > 0 and fr.n_evals <= 4 * (250 + 1 + len(opt.alt_starts)) + n_scan + 10   # + the other starts
    assert r.n_evals >= sum(f.n_evals for f in res.frames)


def test_hierarchy_and_least_occluded_first(setup, sample_rig):
    cams, arms, P, poses, start = setup
    occ = {f: {PARTS.index("upper_arm_l"): 0.4, PARTS.index("forearm_l"): 0.9,
               PARTS.index("forearm_r"): 0.5} for f in range(N)}
    r = MockRenderer(sample_rig, cams, poses, occlusion=occ)
    opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=40), torso_check=False, twist_in_forearm=False,
                       rescue=0.0)   # the part searches only (the rescue begins its own whole-arm searches)
    run(track(r, sample_rig, frame_images(cams, 1), start, opt))
    begins = [e[1] for e in r.log if e[0] == "begin"]
    a_l, a_r = arms["l"], arms["r"]
    # upper arms first (right is less occluded here), then forearms (left less occluded)
    assert begins == [tuple(a_r.upper), tuple(a_l.upper), tuple(a_l.fore), tuple(a_r.fore)]
    # later frames order by the visibility their predecessor's search measured: no extra label render
    r2 = MockRenderer(sample_rig, cams, poses, occlusion=occ)
    run(track(r2, sample_rig, frame_images(cams, 3), start, opt))
    assert sum(e[0] == "occ" for e in r2.log) == 2


def test_static_torso_warning(setup, sample_rig):
    cams, arms, P, poses, start = setup
    moved = dict(poses)
    for f in range(4, N):                 # the subject turns the whole body from frame 5 on
        p = poses[f].copy()
        p[0] = axis_angle([0, 1, 0], np.radians(12)) @ p[0]
        moved[f] = p
    r = MockRenderer(sample_rig, cams, moved)
    opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=30), torso_warn_min=1.0, torso_check_every=1)
    res = run(track(r, sample_rig, frame_images(cams, N), start, opt))
    warned = {int(w.split(":")[0].split()[1]) for w in res.warnings if "torso" in w}
    assert warned and min(warned) == 5


class _NoLearner:
    """A texture learner that learns nothing: only the calls the tracker makes."""
    textures = None

    def update(self, *args, **kwargs):
        return True

    def due(self, frame):
        return False


class _FlatteredFirstFrame(MockRenderer):
    """The torso criterion 1.0 on the first frame (scored against the texture learned from it) and
    2.5 on every later one, the subject never moving (or ``torso_values[frame]`` when given)."""
    torso_values = None

    def begin_part(self, search_bones, pose, mask_parts=None, **kwargs):
        from mocap_addon.tracker import _part_id
        self.torso = list(mask_parts or ()) == [_part_id("torso")]
        super().begin_part(search_bones, pose, mask_parts, **kwargs)

    def evaluate(self, poses):
        res = super().evaluate(poses)
        if self.torso:
            v = self.torso_values[self.frame] if self.torso_values else 1.0 if self.frame == 0 else 2.5
            res.error = np.full(len(res.E), v)
            res.E = res.error.copy()
        return res


def test_torso_baseline_skips_the_frame_its_texture_was_learned_from(setup, sample_rig):
    """With textures learned on the first frame, the static-torso check's baseline is its first value
    after that frame: a still torso scoring 2.5 after 1.0 on the first frame raises no warning (it did
    when the first frame was the baseline); without a learner the first frame is the baseline."""
    cams, arms, P, poses, start = setup
    opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=10), torso_warn_min=1.0, torso_check_every=1,
                       arms=("l",), anchor=0.0, rescue=0.0)
    learned = run(track(_FlatteredFirstFrame(sample_rig, cams, poses), sample_rig, frame_images(cams, 5), start, opt,
                        textures=_NoLearner()))
    assert [f.torso_criterion for f in learned.frames] == [1.0, 2.5, 2.5, 2.5, 2.5]
    assert not [w for w in learned.warnings if "torso" in w]
    given = run(track(_FlatteredFirstFrame(sample_rig, cams, poses), sample_rig, frame_images(cams, 5), start, opt))
    assert len([w for w in given.warnings if "torso" in w]) == 4


@pytest.mark.parametrize("values, warned", [
    ((0.4, 2.1, 4.4, 7.7, 6.8), set()),     # make demo's still torso (frames 1, 6, 16, 41, 116)
    ((2.6, 6.9, 9.3, 7.3, 8.4), set()),     # bench/tracker.py's still torso
    ((2.6, 6.9, 7.0, 19.4, 21.0), {4, 5}),  # the bench's puppet shifted by 5 cm from the fourth check
])
def test_torso_warning_defaults_tell_a_still_torso_from_a_moved_one(setup, sample_rig, values, warned):
    """At the default thresholds (1.5 times the baseline and ``torso_warn_min`` above it) the torso
    criteria measured with a still torso raise no warning and those of a 5 cm shift do."""
    cams, arms, P, poses, start = setup
    r = _FlatteredFirstFrame(sample_rig, cams, poses)
    r.torso_values = values
    opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=10), torso_check_every=1, arms=("l",),
                       anchor=0.0, rescue=0.0)
    res = run(track(r, sample_rig, frame_images(cams, len(values)), start, opt, textures=_NoLearner()))
    assert {int(w.split(":")[0].split()[1]) for w in res.warnings if "torso" in w} == warned


def test_options_from_dict():
    o = TrackOptions.from_dict({"arms": ["l"], "search": {"method": "cmaes", "max_evals": 99},
                                "dofs": {"fixed": ["forearm_twist"]}, "predict": False})
    assert o.arms == ("l",) and o.search.method == "cmaes" and o.search.max_evals == 99 and not o.predict
    with pytest.raises(MocapError, match="speed"):
        TrackOptions.from_dict({"speed": 1})


def test_twist_in_forearm_searches_the_shoulder_twist_with_the_forearm(setup, sample_rig):
    """With ``twist_in_forearm`` the forearm stage owns the shoulder twist too, so its search moves the
    whole arm: both stages begin on the upper-arm bones (the thesis's stages: upper arm, then forearm)."""
    cams, arms, P, poses, start = setup
    o = TrackOptions.from_dict({"twist_in_forearm": True})
    from mocap_addon.tracker import _stages
    assert dict(_stages(o))["forearm"] == (2, 3, 4) and dict(_stages(TrackOptions(twist_in_forearm=False)))["forearm"] == (3, 4)
    assert TrackOptions().twist_in_forearm      # the default (bench/TRACKING.md)
    r = MockRenderer(sample_rig, cams, poses)
    opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=120, seed=1), twist_in_forearm=True,
                       torso_check=False, arms=("l",), rescue=0.0)   # the part searches' begins only
    run(track(r, sample_rig, frame_images(cams, 1), start, opt))
    begins = [e for e in r.log if e[0] == "begin"]
    assert [b[1] for b in begins] == [tuple(arms["l"].upper), tuple(arms["l"].upper)]


def test_scan_start_jumps_only_to_a_clearly_better_grid_point():
    from mocap_addon.tracker import _scan_start

    calls = []

    def obj(X):  # minimum at twist +40 deg (DOF 4), the elbow (DOF 3) does not matter
        calls.append(len(X))
        return 5.0 + (np.degrees(X[:, 1]) - 40.0) ** 2 / 100.0

    x0 = np.radians([60.0, 0.0])
    lo, hi = np.radians([0.0, -110.0]), np.radians([150.0, 110.0])
    x, n = _scan_start(obj, x0, (3, 4), "forearm", lo, hi)
    assert calls == [15] and n == 15            # 3 elbow x 5 twist offsets, one batched call
    assert np.isclose(np.degrees(x[1]), 40.0)
    # a flat criterion (within the margin): stay at the start
    x, _ = _scan_start(lambda X: 5.0 + 0.01 * np.abs(X[:, 1]), x0, (3, 4), "forearm", lo, hi)
    assert np.allclose(x, x0)
    # stages without a grid cost nothing
    assert _scan_start(obj, x0[:1], (0,), "upper_arm", lo[:1], hi[:1])[1] == 0


class _Flat:
    """A renderer whose criterion is 3.0 whatever the pose (a DOF the images do not show)."""

    def evaluate(self, poses):
        from mocap_addon.criterion import EvalResult

        K = len(poses)
        one = np.ones((K, 1), np.int64)
        return EvalResult(E=np.full(K, 3.0), error=np.full(K, 3.0), visible=one, unoccluded=one,
                          error_sum=3.0 * one, occlusion_ratio=np.ones(K), low_confidence=np.zeros(K, bool))


def test_smooth_prior_adds_the_quadratic_step_distance_from_the_start(sample_rig):
    """``TrackOptions.smooth``: the objective is the renderer's criterion plus
    ``smooth * sum(((x - x_start) / step)^2)`` over the searched DOFs, so a flat criterion (a twist the
    images do not show) keeps the frame's start instead of wandering."""
    from mocap_addon.tracker import _Objective

    arm = ArmDofs(sample_rig, "l")
    start = np.radians([10.0, 5.0, -20.0, 60.0, 15.0])
    idx = [3, 4]
    X = start[idx] + np.radians([[0.0, 0.0], [12.0, 0.0], [0.0, -50.0]])
    obj = _Objective(_Flat(), arm, identity_pose(sample_rig), start, idx, smooth=2.0)
    steps = arm.step[idx]
    expect = 3.0 + 2.0 * (((X - start[idx]) / steps) ** 2).sum(axis=1)
    assert np.allclose(obj(X), expect)
    assert np.allclose(_Objective(_Flat(), arm, identity_pose(sample_rig), start, idx)(X), 3.0)
    # per-DOF weights (the rescue's prior on the twists only): each searched DOF with its own weight
    w = np.array([0.0, 0.0, 1.0, 0.0, 2.0])
    per = _Objective(_Flat(), arm, identity_pose(sample_rig), start, idx, smooth=w)
    assert np.allclose(per(X), 3.0 + 2.0 * ((X[:, 1] - start[4]) / steps[1]) ** 2)
    assert TrackOptions.from_dict({"smooth": 1.5, "anchor": 0.3}).smooth == 1.5
    assert TrackOptions.from_dict({"anchor_keyframes": 4}).anchor_keyframes == 4
    assert TrackOptions.from_dict({"region": 0.25}).region == 0.25
    for bad in ({"anchor": 1.2}, {"smooth": -1}, {"anchor": "high"}, {"anchor_keyframes": 0},
                {"anchor_keyframes": 2.5}, {"region": 1.5}, {"region": -0.1}):
        with pytest.raises(MocapError, match=f"tracking.{next(iter(bad))}"):
            TrackOptions.from_dict(bad)


def test_prior_centre_sits_at_a_fraction_of_the_predicted_change(sample_rig):
    """``TrackOptions.prior_velocity``: the twists' temporal prior is centred on the last frame's value
    plus that fraction of the predicted change, when no earlier search of the frame moved them (those
    keep their found value); the elbow and the swing keep the prediction. With a flat criterion the
    objective is lowest at the centre, not the start."""
    from mocap_addon.tracker import _Objective, _prior_centre

    arm = ArmDofs(sample_rig, "l")
    last = np.radians([10.0, 5.0, -20.0, 60.0, 15.0])
    start = np.radians([14.0, 5.0, -26.0, 80.0, 55.0])          # the constant-velocity prediction
    cur = start.copy()
    cur[:3] = np.radians([12.0, 6.0, -30.0])                     # found by this frame's upper-arm search
    half = _prior_centre(arm, last, start, cur, 0.5)
    assert np.allclose(half[:3], cur[:3])                        # searched this frame: the found value
    assert half[3] == start[3]                                   # the elbow: the prediction
    assert np.isclose(half[4], np.radians(35.0))                 # the forearm twist: halfway
    assert np.array_equal(_prior_centre(arm, last, start, cur, 1.0), cur)   # the prediction itself
    zero = _prior_centre(arm, last, start, start, 0.0)           # an upper-arm search: nothing moved yet
    assert np.allclose(zero[[2, 4]], last[[2, 4]]) and np.array_equal(zero[[0, 1, 3]], start[[0, 1, 3]])

    idx = [2, 3, 4]
    obj = _Objective(_Flat(), arm, identity_pose(sample_rig), cur, idx, smooth=1.0, centre=half)
    E = obj(np.array([half[idx], cur[idx]]))
    assert E[0] == pytest.approx(3.0) and E[1] > 3.0
    assert TrackOptions().prior_velocity == 1.0   # the prediction: the tracker before the option
    assert TrackOptions.from_dict({"prior_velocity": 1}).prior_velocity == 1
    for bad in ({"prior_velocity": 1.5}, {"prior_velocity": -0.1}, {"prior_velocity": "half"},
                {"prior_velocity": True}):
        with pytest.raises(MocapError, match="tracking.prior_velocity"):
            TrackOptions.from_dict(bad)


def test_anchor_keyframes_are_gated_on_a_steady_fit():
    from mocap_addon.tracker import ANCHOR_GATE, _steady

    hist = {"forearm_l": [10.0] * 30 + [100.0, 100.0], "upper_arm_l": [5.0, 6.0]}
    assert _steady({"forearm_l": 10.0 * ANCHOR_GATE, "upper_arm_l": 50.0}, hist)   # too little history: ignored
    assert not _steady({"forearm_l": 10.0 * ANCHOR_GATE + 0.1, "upper_arm_l": 5.0}, hist)
    assert _steady({}, hist)


@pytest.mark.parametrize("term, setter, value", [("region", "set_region", 0.25), ("edges", "set_edges", 0.75)])
def test_term_weight_reaches_a_renderer_that_has_the_term(setup, sample_rig, term, setter, value):
    """``TrackOptions.region`` / ``edges`` is handed to a renderer with ``set_region`` / ``set_edges``
    (the GPU renderer) once, before the first frame; a renderer without it (this mock, the CPU
    reference) tracks as before; the take file's value is validated."""
    import mocap_addon.tracker as T
    from mocap_addon.errors import MocapError

    cams, arms, P, poses, start = setup

    class WithTerm(MockRenderer):
        pass

    setattr(WithTerm, setter, lambda self, w: self.log.append((term, w)))
    # (one weight for every part: the forearm's gain is test_forearm_edge_gain_...)
    opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=20, seed=1), torso_check=False, arms=("l",),
                       forearm_edge_gain=1.0, edge_visibility=False, **{term: value})
    r = WithTerm(sample_rig, cams, poses)
    run(track(r, sample_rig, frame_images(cams, 1), start, opt))
    assert r.log[0] == (term, value) and sum(e[0] == term for e in r.log) == 1
    assert getattr(TrackOptions(), term) == getattr(T, f"DEFAULT_{term.upper()}")
    assert getattr(TrackOptions.from_dict({term: value}), term) == value
    with pytest.raises(MocapError, match=term):
        TrackOptions.from_dict({term: -1.0})
    run(track(MockRenderer(sample_rig, cams, poses), sample_rig, frame_images(cams, 1), start, opt))


def test_forearm_edge_gain_scales_the_edge_weight_in_the_forearm_searches(setup, sample_rig):
    """``TrackOptions.forearm_edge_gain``: every forearm search runs with ``edges * gain``, every upper-arm
    search (and the torso check after them) with ``edges``; the renderer is told only when the weight
    changes; the take file's value is validated."""
    from mocap_addon.errors import MocapError

    cams, arms, P, poses, start = setup

    class WithEdges(MockRenderer):
        def set_edges(self, w):
            self.log.append(("edges", w))

    opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=20, seed=1), torso_check=False,
                       edges=0.75, forearm_edge_gain=2.0, edge_visibility=False, rescue=0.0)   # the part searches'
    r = WithEdges(sample_rig, cams, poses)
    run(track(r, sample_rig, frame_images(cams, 2), start, opt))
    weight, seen = None, []
    fore = {PARTS.index(f"forearm_{s}") for s in "lr"}
    for e in r.log:
        if e[0] == "edges":
            weight = e[1]
        elif e[0] == "begin":
            seen.append((e[2][0] in fore, weight))
    assert sorted(set(seen)) == [(False, 0.75), (True, 1.5)]
    assert len(seen) == 2 * 2 * 2     # 2 frames x 2 arms x 2 stages
    edges = [e[1] for e in r.log if e[0] == "edges"]
    assert all(a != b for a, b in zip(edges, edges[1:]))     # only changes are sent
    assert TrackOptions.from_dict({"forearm_edge_gain": 3}).forearm_edge_gain == 3
    with pytest.raises(MocapError, match="forearm_edge_gain"):
        TrackOptions.from_dict({"forearm_edge_gain": -1.0})


def test_edge_weight_follows_the_parts_visible_share(setup, sample_rig):
    """``TrackOptions.edge_visibility`` (the default): each part search, right after ``begin_part``, measures
    the part's visible share at its start (one evaluation: the mean over the views of visible / unoccluded
    pixels) and scores every hypothesis with the stage's edge weight times that share. Here the static
    body hides the right arm from the first view and half the left arm from the second, so the right
    arm's searches run at half the stage weight and the left arm's at three quarters; off, every
    search gets the stage weight."""
    from mocap_addon.criterion import EvalResult
    from mocap_addon.errors import MocapError
    import mocap_addon.tracker as T

    cams, arms, P, poses, start = setup
    right = {PARTS.index(p) for p in PARTS if p.endswith("_r")}
    fore = {PARTS.index(f"forearm_{s}") for s in "lr"}

    class Hidden(MockRenderer):
        w = None

        def set_edges(self, w):
            self.w = w

        def begin_part(self, search_bones, pose, mask_parts=None, root_offset=None, roi=None):
            self.masks = set(mask_parts)
            self.searches.append([self.masks & right != set(), bool(self.masks & fore), []])
            super().begin_part(search_bones, pose, mask_parts, root_offset, roi)

        def evaluate(self, poses_):
            res = super().evaluate(poses_)
            K = len(res.E)
            self.searches[-1][2].append((K, self.w))
            vis = [0, 10] if self.masks & right else [10, 5]
            return EvalResult(E=res.E, error=res.error, visible=np.tile(vis, (K, 1)),
                              unoccluded=np.full((K, 2), 10), error_sum=res.error_sum,
                              occlusion_ratio=np.full(K, sum(vis) / 20), low_confidence=np.zeros(K, bool))

    for on in (True, False):
        opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=20, seed=1), torso_check=False,
                           edges=0.5, forearm_edge_gain=2.0, edge_visibility=on, rescue=0.0)   # part searches only
        r = Hidden(sample_rig, cams, poses)
        r.searches = []
        res = run(track(r, sample_rig, frame_images(cams, 2), start, opt))
        assert len(r.searches) == 2 * 2 * 2     # 2 frames x 2 arms x 2 stages
        assert sum(f.n_evals for f in res.frames) == r.n_evals   # the measurements counted too
        for is_right, is_fore, evals in r.searches:
            if on:   # the measurement: one hypothesis, before the weight is sent
                assert evals[0][0] == 1
                evals = evals[1:]
            share = (0.5 if is_right else 0.75) if on else 1.0
            assert len(evals) > 5
            assert all(w == pytest.approx(0.5 * (2.0 if is_fore else 1.0) * share) for _, w in evals)
    assert TrackOptions().edge_visibility is T.DEFAULT_EDGE_VISIBILITY is True
    assert TrackOptions.from_dict({"edge_visibility": False}).edge_visibility is False
    with pytest.raises(MocapError, match="tracking.edge_visibility"):
        TrackOptions.from_dict({"edge_visibility": "yes"})


def test_still_textures_and_the_detail_weight_reach_the_anchor(setup, sample_rig):
    """``track(still_textures=...)`` puts the stills' texture in the anchor as ``TrackOptions.stills``
    says (first: before the video's keyframes; off: not at all), and ``anchor_detail`` is handed to
    the renderer's ``set_anchor``."""
    from mocap_addon.texture import TextureLearner, still_textures

    cams, arms, P, poses, start = setup

    class WithAnchor(MockRenderer):
        def set_anchor(self, ts, w, detail=0.0):
            self.log.append(("anchor", ts, w, detail))

    def frames(n):
        for f in range(n):
            yield f + 1, {c.name: np.full((240, 320, 3), f, np.uint8) for c in cams}

    rig = sample_rig
    st = still_textures(cams, [np.full((240, 320, 3), 200, np.uint8)] * 2, rig.verts, rig.faces,
                        rig.vertex_parts(), owners=[0, 1])
    for mode, detail in (("first", 0.5), ("off", 0.0)):
        r = WithAnchor(rig, cams, poses)
        opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=10, seed=1), torso_check=False, arms=("l",),
                           stills=mode, anchor_detail=detail)
        run(track(r, rig, frames(2), start, opt, textures=TextureLearner(cams, rig.faces, rig.vertex_parts()),
                  still_textures=st))
        _, ts, w, d = next(e for e in r.log if e[0] == "anchor")
        assert w == opt.anchor and d == detail
        if mode == "first":
            n_kf = len(ts.images) - len(st.images)     # the bank lists the keyframes' images, then the stills'
            assert n_kf > 0 and ts.rank.tolist() == [1] * n_kf + [0] * len(st.images)
            # the stills' colours were matched to the first frame's (uniform 0 there: the gain's floor 1/2)
            assert all(np.all(im == 100) for im in ts.images[n_kf:])
        else:
            assert ts.rank is None and not any(np.all(im >= 100) for im in ts.images)
    with pytest.raises(MocapError, match="tracking.stills"):
        TrackOptions.from_dict({"stills": "always"})
    with pytest.raises(MocapError, match="tracking.anchor_detail"):
        TrackOptions.from_dict({"anchor_detail": 2.0})


def test_textures_are_learned_with_the_renderers_skinning(setup, sample_rig):
    """The texture learner gets the mesh skinned as the renderer skins it (``renderer.rigid``), and
    ``TrackOptions.skinning`` when the renderer does not say: linear blend and rigid skinning put the
    bent arm's vertices in different places, so a mismatch would paint the texture off the surface."""
    from mocap_addon.skeleton import skin
    from mocap_addon.texture import TextureLearner

    cams, arms, P, poses, start = setup
    rig = sample_rig

    class Spy(TextureLearner):
        def update(self, frame, verts, images, force=False, depth=None):
            seen.append(np.array(verts))
            return super().update(frame, verts, images, force=force, depth=depth)

    def frames(n):
        for f in range(n):
            yield f + 1, {c.name: np.full((240, 320, 3), f, np.uint8) for c in cams}

    lbs, rigid = skin(rig, start, rigid=False), skin(rig, start, rigid=True)
    assert np.abs(lbs - rigid).max() > 0.005              # the two skinnings differ at the start pose
    for renderer_rigid, skinning, want in ((True, "linear", rigid), (False, "rigid", lbs), (None, "rigid", rigid),
                                           (None, "linear", lbs)):
        seen = []
        r = MockRenderer(rig, cams, poses)
        if renderer_rigid is not None:
            r.rigid = renderer_rigid
        opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=6, seed=1), torso_check=False, arms=("l",),
                           anchor=0.0, skinning=skinning)
        run(track(r, rig, frames(1), start, opt, textures=Spy(cams, rig.faces, rig.vertex_parts())))
        assert np.allclose(seen[0], want)                 # the first frame's texture, at the start pose
    assert TrackOptions().skinning == "linear"
    assert TrackOptions.from_dict({"skinning": "rigid"}).skinning == "rigid"
    with pytest.raises(MocapError, match="tracking.skinning"):
        TrackOptions.from_dict({"skinning": "dqs"})


def test_alt_starts_score_other_starts_in_one_pass(setup, sample_rig):
    """``alt_starts``: before a part search the frame's start and the other starts are scored in one
    batch and the search begins at the best. With a 3-evaluation budget (the initial simplex only) the
    result stays at the start it was given: the truth among the alternatives wins over a far start."""
    from mocap_addon.tracker import _search_part

    cams, arms, P, poses, start = setup
    a = arms["l"]
    r = MockRenderer(sample_rig, cams, poses)
    r.set_frame({c.name: np.full((2, 2, 3), 3, np.uint8) for c in cams})
    truth = P["l"][3]
    far = truth + np.radians([0, 0, 0, 40.0, 60.0])
    pose = a.apply(identity_pose(sample_rig), truth)[0]
    so = AnnealOptions(method="nm", max_evals=3, seed=0)
    free = (3, 4)
    part = [PARTS.index("forearm_l"), PARTS.index("hand_l")]
    got, _, n, _ = _search_part(r, a, pose, far, free, a.fore, part, so, 1.0, None, alts=[truth])
    assert n == 2 + 3 and np.degrees(np.abs(got - truth)[[3, 4]]).max() < 15.0
    plain, _, n0, _ = _search_part(r, a, pose, far, free, a.fore, part, so, 1.0, None)
    assert n0 == 3 and np.degrees(np.abs(plain - truth)[[3, 4]]).max() > 25.0
    # in a take: one more batch per part search from the second frame on
    opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=20, seed=1), torso_check=False, arms=("l",))
    from mocap_addon.tracker import DEFAULT_ALT_STARTS
    assert opt.alt_starts == DEFAULT_ALT_STARTS and len(DEFAULT_ALT_STARTS) >= 2
    on = run(track(MockRenderer(sample_rig, cams, poses), sample_rig, frame_images(cams, 3), start, opt))
    opt.alt_starts = ()
    off = run(track(MockRenderer(sample_rig, cams, poses), sample_rig, frame_images(cams, 3), start, opt))
    assert on.frames[0].n_evals == off.frames[0].n_evals
    assert all(f.n_calls > g.n_calls for f, g in zip(on.frames[1:], off.frames[1:]))
    assert TrackOptions.from_dict({"alt_starts": [0, 0.25]}).alt_starts == (0.0, 0.25)
    for bad in ({"alt_starts": 0.5}, {"alt_starts": [2.5]}, {"alt_starts": [-0.5]}, {"alt_starts": ["x"]}):
        with pytest.raises(MocapError, match="tracking.alt_starts"):
            TrackOptions.from_dict(bad)


def test_rescue_is_due_above_a_margin_over_the_recent_median():
    from mocap_addon.tracker import RESCUE_FRAMES, _rescue_due

    hist = [-10.0, -11.0, -9.0]                   # median -10 (the edge term makes E negative)
    assert _rescue_due(-4.5, hist, 5.0) and not _rescue_due(-5.5, hist, 5.0)
    assert not _rescue_due(50.0, hist[:2], 5.0)   # fewer than 3 past frames: nothing to compare with
    assert not _rescue_due(50.0, hist, 0.0)       # off
    assert not _rescue_due(float("nan"), hist, 5.0)
    old = [100.0] * 5 + [10.0] * RESCUE_FRAMES    # only the last RESCUE_FRAMES frames count
    assert _rescue_due(15.5, old, 5.0)
    for bad in (-1.0, "x"):
        with pytest.raises(MocapError, match="tracking.rescue"):
            TrackOptions.from_dict({"rescue": bad})
    assert TrackOptions.from_dict({"rescue": 0}).rescue == 0
    with pytest.raises(MocapError, match="tracking.rescue_evals"):
        TrackOptions.from_dict({"rescue_evals": 0})


def _sudden_swing(rig):
    """The rescue tests' take: the left arm still for four frames, then 30 deg of swing at once.
    Returns (cameras, ArmDofs, swung params, per-frame params, poses by frame index, start pose)."""
    cams = two_cameras(rig)
    a = ArmDofs(rig, "l")
    still = np.radians([-10.0, 5.0, -20.0, 50.0, -10.0])
    swung = still + np.radians([30.0, -30.0, 0.0, 0.0, 0.0])
    truth = [still] * 4 + [swung] * 2
    poses = {i: a.apply(identity_pose(rig), p)[0] for i, p in enumerate(truth)}
    return cams, a, swung, truth, poses, a.apply(identity_pose(rig), still)[0]


def test_rescue_follows_a_sudden_swing_the_part_searches_miss(sample_rig):
    """The arm holds still for four frames, then swings 30 deg at once. With a 6-evaluation budget per
    part the hierarchical searches cannot follow; the rescue (the whole arm's error far above its
    median) searches all five DOFs scoring the whole arm and gets there (no temporal prior here; the
    next test adds one). Off, nothing is rescued."""
    cams, a, swung, truth, poses, start = _sudden_swing(sample_rig)
    got = {}
    for margin in (2.0, 0.0):   # the mock's criterion is in pixels of reprojection distance
        opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=6, seed=1), torso_check=False, arms=("l",),
                           alt_starts=(), scan=False, smooth=0.0, rescue=margin, rescue_evals=80)
        got[margin] = run(track(MockRenderer(sample_rig, cams, poses), sample_rig, frame_images(cams, len(truth)),
                               start, opt))
    on, off = got[2.0].frames, got[0.0].frames
    assert all(not f.rescued and not f.arm_criterion for f in off)
    assert "l" in on[4].rescued and on[4].n_evals > off[4].n_evals
    err_on = np.degrees(np.abs(on[4].params["l"] - swung))[:2].max()
    err_off = np.degrees(np.abs(off[4].params["l"] - swung))[:2].max()
    assert err_on < 0.5 * err_off, (err_on, err_off)
    assert all(np.isfinite(f.arm_criterion["l"]) for f in on)


def test_rescue_leaves_swing_to_the_images_and_widens_its_steps(sample_rig, monkeypatch):
    """The rescue keeps the temporal prior on the twists only (``RESCUE_PRIOR_DOFS``) and starts with
    ``RESCUE_STEP`` times the part searches' steps. With a prior strong enough to hold the part searches
    at the still pose, the rescue still follows a sudden 30 deg swing; with the prior on every DOF (the
    rescue before) it is held back."""
    import mocap_addon.tracker as T

    assert set(T.RESCUE_PRIOR_DOFS) == {2, 4} and T.RESCUE_STEP > 1
    cams, a, swung, truth, poses, start = _sudden_swing(sample_rig)
    steps = []
    real_minimize = T.minimize

    def spy(fun, x0, step, *args, **kw):
        if len(x0) == 5:
            steps.append(np.array(step))
        return real_minimize(fun, x0, step, *args, **kw)

    monkeypatch.setattr(T, "minimize", spy)
    err = {}
    for dofs in ((2, 4), (0, 1, 2, 3, 4)):
        monkeypatch.setattr(T, "RESCUE_PRIOR_DOFS", dofs)
        opt = TrackOptions(search=AnnealOptions(method="nm", max_evals=6, seed=1), torso_check=False, arms=("l",),
                           alt_starts=(), scan=False, smooth=20.0, rescue=2.0, rescue_evals=80)
        fr = run(track(MockRenderer(sample_rig, cams, poses), sample_rig, frame_images(cams, len(truth)),
                       start, opt)).frames
        assert "l" in fr[4].rescued
        err[dofs] = np.degrees(np.abs(fr[4].params["l"] - swung))[:2].max()
    assert err[(2, 4)] < 3.0 and err[(0, 1, 2, 3, 4)] > 2 * err[(2, 4)], err
    assert steps and np.allclose(steps[0], T.RESCUE_STEP * a.step)
