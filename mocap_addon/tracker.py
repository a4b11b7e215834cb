"""Frame-to-frame arm tracking by analysis-by-synthesis (thesis chapter 7).

For every frame the textured puppet is re-posed and rendered by a :class:`~mocap_addon.criterion.
PartRenderer` and the pose that minimises the criterion (7.6) is searched with
:func:`mocap_addon.anneal.minimize` (Nelder-Mead by default, the thesis's simplex annealing as
``search.method = "sa"``, :data:`TRACK_SEARCH_DEFAULTS`), hierarchically (7.3): first the upper arms (3 DOF each), then
the forearms (elbow flexion + forearm twist), and among siblings (left / right, same level) the
least occluded part first (7.6, occlusion ratio 7.8).  Each frame starts from the previous frame's
pose, optionally advanced by a constant-velocity prediction (beyond the thesis, each part search first
scores a few other starts, ``TrackOptions.alt_starts``).  Beyond the thesis too, the criterion mixes
in an *anchor* texture that does not drift: the capture stills' texture and the video's keyframes
(:class:`~mocap_addon.texture.AnchorBank`, ``TrackOptions.anchor`` / ``stills`` / ``anchor_detail``),
and an *edge* term that rewards the searched part's outline for lying on edges of the frame, a cue
from the pose alone (``TrackOptions.edges``), weighed in each part search by how much of the part the
views see (``TrackOptions.edge_visibility``). After the hierarchical searches an arm whose whole-arm
criterion jumped above its recent level is searched once more with all its joints together
(``TrackOptions.rescue``).

The torso is assumed static (the thesis fixes the shoulders, 7.8): the criterion over the torso
part is measured every few frames and a warning is raised when it rises well above its level just
after the first frame (the subject moved, so the puppet's torso no longer matches the images).

:func:`track` is a generator: it yields a :class:`Progress` per frame and returns a
:class:`TrackResult`; the modal operator, the batch CLI and the tests all drive the same generator.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Iterable, Iterator

import numpy as np

from .anneal import AnnealOptions, minimize
from .criterion import LOW_CONFIDENCE_V
from .errors import MocapError
from .joints import STAGES, TWIST_DOFS, ArmDofs, JointConfig
from .rig import PARTS
from .skeleton import skin
from .texture import AnchorBank, match_colours


TRACK_SEARCH_DEFAULTS = {"method": "nm", "max_evals": 60, "t_scale": 0.15, "n_temps": 2, "iters_per_temp": 8}
"""Per-part search defaults for frame-to-frame tracking: Nelder-Mead (annealing at zero temperature),
60 evaluations per part; with ``method="sa"`` (the thesis's simplex annealing, appendix A) a short,
cool schedule (the start is already close), most of the budget left to the T = 0 polish.
Nelder-Mead is the default because it tracked better than annealing on each of the three footages
measured (bench/TRACKING.md): on bench/tracker.py over the pre-positioning draws 2-9 the mean sum of the six
mean errors was 15.2 against 17.7 (annealing seed 0; every bar met with 4 draws against 3, no arm
lost against two 16-frame losses), with the default draw 1 it met every bar where annealing did not
(0.92 against 1.04 s/frame), ``make demo``'s take re-tracked summed 44.6 against 46.2-143.7 over
annealing seeds 0-7, and the 160x120 clip of tests/blender/test_track_gpu.py kept its right elbow
(1.87 deg mean) where annealing lost it in 4 of 8 seeds."""


DEFAULT_ANCHOR = 0.6
"""Default weight of the anchor texture in the criterion (``TrackOptions.anchor``). With the video's
keyframes alone 0.3 was best (bench/tracker.py, 4 seeds: higher weights trusted keyframes learned at
drifted poses); with the capture stills' texture first in the anchor and the detail term
(:data:`DEFAULT_STILLS`, :data:`DEFAULT_ANCHOR_DETAIL`) the anchor is drift-free and 0.6 is the
default (bench/TRACKING.md)."""

DEFAULT_STILLS = "first"
"""Default use of the capture stills' texture in the anchor (``TrackOptions.stills``): first, before
the video's keyframes (bench/tracker.py, bench/TRACKING.md)."""

DEFAULT_ANCHOR_DETAIL = 0.5
"""Default weight of the anchor's detail term (``TrackOptions.anchor_detail``; bench/TRACKING.md)."""

DEFAULT_ALT_STARTS = (0.0, 0.5, 1.5)
"""Default other starts of each part search (``TrackOptions.alt_starts``): the last pose, half and one
and a half times the predicted change (bench/tracker.py, 8 seeds: sum of the six mean errors 53.0
against 59.6 with (0, 0.5) and 81.8 without; bench/TRACKING.md)."""

DEFAULT_TWIST_IN_FOREARM = True
DEFAULT_SMOOTH = 1.0
"""Defaults of ``TrackOptions.twist_in_forearm`` and ``smooth`` (on with the stills' anchor: bench/TRACKING.md)."""

DEFAULT_RESCUE = 5.0
DEFAULT_RESCUE_EVALS = 80
RESCUE_FRAMES = 10
"""Defaults of ``TrackOptions.rescue`` and ``rescue_evals``, and the history the rescue compares with:
after an arm's hierarchical searches, its whole-arm criterion (upper arm + forearm + hand scored, one
evaluation) is compared with its median over its last RESCUE_FRAMES frames; more than ``rescue``
intensity units above it, a joint Nelder-Mead search of the arm's DOFs (``rescue_evals`` evaluations) refines it
(bench/TRACKING.md: on bench/tracker.py the straight arm's fast swing at the end of the sequence,
which the upper-arm search alone could not follow, no longer strays)."""

RESCUE_STEP = 2.0
"""The rescue's initial simplex steps in multiples of the part searches' (``TrackOptions.step_scale``
times the DOFs' steps): when a fast swing has already carried the arm past the part searches, a ridge
of the whole-arm criterion can lie between the pose they found and the true one, and a wider simplex
steps over it (bench/TRACKING.md)."""

RESCUE_PRIOR_DOFS = TWIST_DOFS
"""The DOFs on which the rescue keeps the temporal prior ``TrackOptions.smooth``: the shoulder twist
and the forearm twist (:data:`mocap_addon.joints.DOF_NAMES`), which the images show least (without
it the twists wandered during a fast forearm twist: bench/TRACKING.md). The shoulder's swing and the
elbow, which the outline shows, are left to the images: the rescue runs when the arm moved faster
than the prior expects."""

DEFAULT_PRIOR_VELOCITY = 1.0
"""Default of ``TrackOptions.prior_velocity``: the twists' temporal prior centred on the constant-velocity
prediction, as before the option. On bench/tracker.py (annealing seeds 0-15) 0.5 removed the left-twist
flips (seeds 4, 7, 11: sums 15.0, 14.8, 13.6 against 28.3, 21.3, 27.5; mean sum 15.7 against 17.3,
every bar met in 8 runs against 6, but lower in only 7 of the 16), while on ``make demo``'s take, whose
forearms really twist fast, re-tracks with seeds 0-3 summed 103.9, 78.0, 67.8, 58.5 against 46.2,
80.2, 122.3, 75.6, and the 160x120 clip of tests/blender/test_track_gpu.py (seeds 0-7) lost the right
elbow in 5 runs against 4: opt-in (bench/TRACKING.md)."""


DEFAULT_REGION = 0.0
"""Default weight of the region term (``TrackOptions.region``): off. On bench/tracker.py (8 annealing
seeds, occlusion penalty 10) 0.1 lowered the sum of the six mean errors from 93.9 to 83.8 deg, but on
the 160x120 clip of tests/blender/test_track_gpu.py it lost the right arm in 2 of 4 seeds (bench/TRACKING.md)."""

DEFAULT_EDGES = 0.5
"""Default weight of the edge term (``TrackOptions.edges``). On bench/tracker.py (annealing seeds 0-7) it
lowered the sum of the six mean errors from 53.0 to 31.6 (0.75: 31.8; 1.0: 36.0), on seeds
8-15 from 57.1 to 44.3, and on the frontal pair (cam1 + cam6, seeds 0-1) from 139.9 to 26.2
(bench/TRACKING.md)."""

DEFAULT_FOREARM_EDGE_GAIN = 2.0
DEFAULT_SCAN = True
"""Defaults of ``TrackOptions.forearm_edge_gain`` and ``scan``: the forearm searches weigh the edge term
twice (1.0 at the default ``edges``) and start from the best point of a coarse elbow x twist grid. On
bench/tracker.py (annealing seeds 0-13) together they lowered the sum of the six mean errors from 35.1
to 28.5 (lower in 10 of the 14 seeds; on seeds 8-13, run after the choice, 30.4 against 29.6); the
gain without the scan gave 42.1 against 37.7 on seeds 0-8 (two seeds lost the left arm)
(bench/TRACKING.md)."""


DEFAULT_EDGE_VISIBILITY = True
"""Default of ``TrackOptions.edge_visibility``: each part search weighs the edge term by the part's share
of visible pixels over the views. On bench/tracker.py (annealing seeds 0-7, where the earlier defaults
were chosen) it lowered the sum of the six mean errors from 24.2 to 19.9, on seeds 8-15 from 27.3 to
19.5 (right twist 9.07 -> 5.15); 4 of the 16 runs met every bar against none of 16; the 160x120 clip
of tests/blender/test_track_gpu.py kept its right elbow in seeds 0-3. ``make demo``'s take re-tracked
(seeds 0-15), whose views see the arms nearly whole, did somewhat worse: mean sum 104.5 against 91.9,
lower in 7 of 16 (bench/TRACKING.md)."""


DEFAULT_CROSS_VIEW = 0.0
"""Default weight of the cross-view term (``TrackOptions.cross_view``): off. On bench/tracker.py (640x480,
annealing seeds 0-15) 0.5 met every bar in 11 of the 16 runs against 4 of 16 with it off (mean sum of
the six mean errors 19.1 against 19.7; on seeds 8-15 alone 21.7 against 19.5), but the 160x120 clip of
tests/blender/test_track_gpu.py lost the right elbow in seeds 1 and 2 (0.25: seed 2) and ``make demo``'s
320x256 take did worse (seeds 0-7: mean sum 137.9 against 90.3; bench/TRACKING.md)."""


DEFAULT_ANCHOR_KEYFRAMES = 32
"""Default cap on the anchor's texture sets (``TrackOptions.anchor_keyframes``): on bench/tracker.py (4
annealing seeds) growing the anchor this way, gated on a steady fit, lowered the sum of the six mean
errors (elbow, swing, twist of both arms) from 105.6 to 91.1 deg against the first frame's texture alone
(bench/TRACKING.md)."""


STILLS_MODES = ("fallback", "first", "off")

SKINNING_MODES = ("linear", "rigid")
DEFAULT_SKINNING = "linear"
"""Default skinning of the tracker's puppet (``TrackOptions.skinning``): linear blend, as Blender
deforms the subject's mesh (the thesis skinned rigidly, each vertex by its dominant bone). On
bench/tracker.py (annealing seeds 0-15) it lowered the mean sum of the six mean errors from 19.7 to
17.3 deg (lower in 12 of 16 runs; right twist 5.87 -> 3.83), every bar met in 6 runs against 4; on
``make demo``'s 320x256 take (seeds 0-7) 87.4 against 90.3, the right arm better in 7 of 8; on the
160x120 clip of tests/blender/test_track_gpu.py with the CLI's texture refresh (every frame), seeds
0-7, the right elbow was lost (mean > 15 deg) in 3 runs against 6, with the test's refresh (every 10
frames) in 4 against none (bench/TRACKING.md)."""


def check_choice(label, value, choices):
    """Raise a MocapError naming ``label`` unless ``value`` is one of ``choices`` (e.g.
    :data:`STILLS_MODES`, :data:`SKINNING_MODES`)."""
    if value not in choices:
        raise MocapError(f"{label} {value!r}: must be one of {', '.join(choices)}", where=label)


def check_weight(label, value, upper=None):
    """Raise a MocapError naming ``label`` unless ``value`` is a number >= 0 (and <= ``upper``)."""
    ok = isinstance(value, (int, float)) and value >= 0 and (upper is None or value <= upper)
    if not ok:
        raise MocapError(f"{label} {value!r}: the weight must be " + (f"between 0 (off) and {upper:g}" if upper
                         is not None else "0 (off) or positive"), where=label)


def check_prior_velocity(label, value):
    """Raise a MocapError naming ``label`` unless ``value`` is a fraction in 0..1
    (``TrackOptions.prior_velocity``)."""
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 <= value <= 1):
        raise MocapError(f"{label} {value!r}: must be a fraction between 0 (the prior centred on the last "
                         f"frame's pose) and 1 (on the constant-velocity prediction)", where=label)


def check_count(label, value, lower=1):
    """Raise a MocapError naming ``label`` unless ``value`` is an integer >= ``lower``."""
    if not isinstance(value, int) or isinstance(value, bool) or value < lower:
        raise MocapError(f"{label} {value!r}: must be an integer >= {lower}", where=label)


@dataclass
class TrackOptions:
    """Tracker settings (parsable from a take file, see :meth:`from_dict`).

    Attributes
    ----------
    arms : tuple of "l" / "r", the arms to track.
    search : AnnealOptions for each part search (``max_evals`` per part and frame).
    dofs : JointConfig (limits, steps, fixed DOFs).
    predict : bool, start each frame from a constant-velocity prediction instead of the last pose.
    score_children : bool, the upper-arm search also scores the forearm and hand riding along
        (they carry the upper arm's twist); the thesis scores the searched part only.
    hand_in_forearm : bool, the forearm search scores the hand too (it shows the forearm twist).
    twist_in_forearm : bool, beyond the thesis: the forearm search also re-searches the shoulder twist
        (axial rotation of the upper arm), which is nearly invisible on the upper arm itself (a
        cylinder) but turns the plane the forearm bends in; the upper arm rides along. Default
        :data:`DEFAULT_TWIST_IN_FOREARM` (with the temporal prior ``smooth``).
    scan : bool, beyond the thesis (default :data:`DEFAULT_SCAN`, with ``forearm_edge_gain``): before
        each forearm search, one batched renderer pass scores a coarse grid around the start
        (:data:`SCAN_GRID_DEG`: elbow +-15 deg x forearm twist +-40 deg) and the search starts from its
        best point when that is clearly better (:data:`SCAN_MARGIN`), against fast twists between
        frames or a twist that drifted.
    alt_starts : tuple of float, beyond the thesis (with ``predict``): before each part search the
        frame's start (the constant-velocity prediction) and these other starts, the last frame's pose
        plus each multiple (0..2) of the predicted change, are scored in one renderer pass and the search
        starts from the best: the prediction overshoots when a joint stops or turns. () = off;
        default :data:`DEFAULT_ALT_STARTS`.
    step_scale : float, multiplies the initial simplex steps (``dofs.steps``).
    polish_evals : int, beyond the thesis: after the hierarchical stages, a joint Nelder-Mead over all
        free DOFs of each arm (half steps, this many evaluations, scoring upper arm + forearm + hand),
        so shoulder twist and forearm twist can trade off; 0 = off.
    background : float, beyond the thesis, opt-in: weight (intensity units) of a background term. The
        tracker learns a running background plate per view from the pixels the puppet does not cover
        (:class:`mocap_addon.background.BackgroundPlates`, every frame) and the renderer charges this
        much for every searched-part pixel that looks like that background, against the drift of
        textures re-learned at the tracked pose. 0 = off (the thesis's criterion, the default): on
        bench/tracker.py (4 seeds) 40 halved the left arm's errors, but on the 160x120 clip of
        tests/blender/test_track_gpu.py it lost the right arm (bench/TRACKING.md). Used when the renderer has
        ``set_background`` and ``depth_maps`` (the GPU renderer).
    anchor : float in 0..1, beyond the thesis: weight of a fixed *anchor* texture, the first frame's
        (learned at the pre-positioned pose) plus its keyframes (``anchor_keyframes``), in the
        criterion: each part pixel's error is
        ``(1 - anchor) |synt - real| + anchor |synt_anchor - real|``. The textures re-learned at the
        tracked pose follow shading and newly visible surfaces but carry every error forward (the
        estimate drifts); the anchor does not drift (online + offline information, as in keyframe
        trackers). 0 = off (the thesis); default :data:`DEFAULT_ANCHOR`. Used when the renderer has
        ``set_anchor`` (the GPU renderer).
    anchor_keyframes : int >= 1, beyond the thesis: how many texture sets the anchor may hold
        (:class:`mocap_addon.texture.AnchorBank`): the first frame's, then later frames that show the
        cameras enough arm surface no earlier keyframe showed them (each triangle anchored once, in
        the first keyframe that saw it), taken only from frames whose fit is steady (:data:`ANCHOR_GATE`);
        1 = the first frame's texture only. Default :data:`DEFAULT_ANCHOR_KEYFRAMES`.
    region : float in 0..1, beyond the thesis: weight of the *region* term: each part pixel's error
        (after the anchor's mix) becomes ``(1 - region) e + region |part colour - real|``, the part
        colour being the body part's mean texture colour (the anchor's, fixed). It does not depend on
        where the texture sits on the surface, so it keeps showing the part's outline against the
        background when the textures drift. Experimental; 0 = off (the thesis; the default,
        :data:`DEFAULT_REGION`). Used when the renderer has ``set_region`` (the GPU renderer).
    edges : float >= 0, beyond the thesis: weight of the *edge* term: the criterion less this times the
        mean real-image gradient across the searched part's outline (``GPUPartRenderer.set_edges``), a
        cue from the pose alone that re-learned textures cannot drift. 0 = off (the thesis's criterion);
        default :data:`DEFAULT_EDGES`. Used when the renderer has ``set_edges`` (the GPU renderer).
    forearm_edge_gain : float >= 0, beyond the thesis: the edge term's weight in the forearm searches is
        ``edges * forearm_edge_gain`` (the forearm + hand outline pins the elbow and the forearm twist
        that the re-learned textures let drift); 1 = the same weight for every part. Default
        :data:`DEFAULT_FOREARM_EDGE_GAIN`.
    edge_visibility : bool, beyond the thesis: each part search weighs the edge term (``edges``, times
        ``forearm_edge_gain`` in the forearm searches) by the searched part's visible share, the mean
        over the views of ``N_v / U_v`` (its pixels the static body leaves visible over its unoccluded
        projection, 0 in a view it does not project into), measured once at the search's start pose
        (:func:`_visible_share`, one renderer evaluation). The edge term is a mean over the outline
        pixels of all views, so without this the one view that sees a part carries the whole weight
        that two views share for a part both see. Measured once per search it is a weight, not a reward
        for being seen. Default :data:`DEFAULT_EDGE_VISIBILITY`; False = one weight whatever the views see.
    cross_view : float in 0..1, beyond the thesis, opt-in: weight of the *cross-view* term: each part
        pixel's error against its view's own re-learned texture becomes ``(1 - w) |own - real| + w |other
        - real|``, ``other`` being the texture another tracking camera painted the triangle with (the own
        texture where no other camera saw it; ``GPUPartRenderer.set_cross``). A texture re-learned at a
        drifted pose reproduces its own camera's image at that pose; painted from another viewpoint it
        does not reproduce this view's (multi-view photo-consistency), except for drift the surface
        itself carries (a twist moves every view's texture alike). It compares colours across cameras
        as they are: cameras whose exposure or white balance differ work against it. 0 = off (the thesis's
        criterion, the default :data:`DEFAULT_CROSS_VIEW`). Used when the renderer has ``set_cross``.
    skinning : "linear" or "rigid": how the puppet's mesh follows its bones, in the renderer and in
        texture learning (``GPUPartRenderer(rigid=...)``). "linear" (linear blend by the rig's vertex
        weights, as Blender deforms the mesh: the forearm's skin twists gradually between elbow and
        wrist) or "rigid" (each vertex by its dominant bone, the thesis). Default :data:`DEFAULT_SKINNING`.
        Read by whoever builds the renderer (``blender.track_io.make_renderer``); :func:`track` learns
        textures with the renderer's skinning.
    smooth : float, beyond the thesis: temporal prior, intensity units added per part search for a
        hypothesis one initial simplex step away from the prior's centre (quadratic; the centre:
        ``prior_velocity``), so DOFs the images barely show (the shoulder twist against the forearm
        twist of a straight arm) keep their expected value instead of wandering. 0 = off; default
        :data:`DEFAULT_SMOOTH`.
    prior_velocity : float in 0..1, beyond the thesis (with ``smooth`` and ``predict``): where the temporal
        prior of the twists (:data:`PRIOR_VELOCITY_DOFS`: shoulder twist, forearm twist) is centred when a
        part search is the first to search them this frame: the last frame's value plus this fraction
        of the predicted change (1 = the constant-velocity prediction itself, 0 = the last frame's pose;
        the search still starts from the prediction or the best other start). A prior centred on the
        prediction carries a twist the images barely show on at the speed of one wrong step (a forearm
        twist that turned once keeps turning); the elbow and the shoulder's swing, which the outline
        shows, keep their prior on the prediction so as to follow fast motion, and a twist an earlier
        search of the frame already moved (the shoulder twist in the forearm search) stays centred on
        that result. Default :data:`DEFAULT_PRIOR_VELOCITY`.
    rescue : float >= 0, beyond the thesis: after an arm's hierarchical part searches (each scores its
        own part), the arm's whole-arm criterion (upper arm, forearm and hand scored together, one
        evaluation, intensity units as E) is compared with its median over the last
        :data:`RESCUE_FRAMES` frames; when it is more than ``rescue`` above that median (the fit went
        bad: a fast start, a part lost), a joint Nelder-Mead search of all the arm's free DOFs
        scoring the whole arm (``rescue_evals`` evaluations, :data:`RESCUE_STEP` times the initial
        steps, the temporal prior on the twists only (:data:`RESCUE_PRIOR_DOFS`), centred on the
        hierarchical result) refines the pose. A fast start of the straight upper arm
        is what the upper arm alone shows too weakly to overcome the temporal prior, and the forearm
        search cannot move the shoulder's swing; scored together the forearm and hand pull it along.
        0 = off (the thesis's hierarchy only); default :data:`DEFAULT_RESCUE`. The frames and arms
        rescued are in :attr:`FrameResult.rescued`, the values compared in ``arm_criterion``.
    rescue_evals : int >= 1, the rescue search's budget per arm (default :data:`DEFAULT_RESCUE_EVALS`).
    anchor_detail : float in 0..1, beyond the thesis: weight of the anchor's *detail* term: the error
        against the anchor becomes ``(1 - d) |synt_anchor - real| + d G |hp(synt_anchor) - hp(real)|``
        with hp the grey image's high-pass (``gpu_render.highpass``), so the shading of the anchor's
        images (the stills' stance, an earlier keyframe) weighs less than the pattern's place on the
        surface. 0 = off; default :data:`DEFAULT_ANCHOR_DETAIL`. Used when the renderer's
        ``set_anchor`` takes ``detail`` (the GPU renderer).
    stills : "fallback", "first" or "off", beyond the thesis: how the anchor uses the texture of the
        capture stills when :func:`track` is given one (``still_textures``): "fallback" for the
        triangles no keyframe saw (instead of the flat part colour), "first" before the keyframes,
        "off" not at all. Default :data:`DEFAULT_STILLS`.
    torso_check_every : int, measure the torso criterion every N frames (it costs a full render).
    torso_warn_factor : float, warn when the torso criterion exceeds this factor times its
        baseline (and ``torso_warn_min`` more intensity units); the baseline is its first value after
        the first frame when the textures are learned (the first frame's own texture flatters it).
    torso_warn_min : float, intensity units (default 8): with the torso still the criterion rose up to
        5.6 above the baseline as the arms moved in front of it (``make demo``'s take; 2.4 on
        bench/tracker.py's), with the puppet shifted by 5 cm at least 12.5 (2 cm: 7.9; bench/TRACKING.md).
    """

    arms: tuple = ("l", "r")
    search: AnnealOptions = field(default_factory=lambda: AnnealOptions(**TRACK_SEARCH_DEFAULTS))
    dofs: JointConfig = field(default_factory=JointConfig)
    predict: bool = True
    score_children: bool = False
    hand_in_forearm: bool = True
    twist_in_forearm: bool = DEFAULT_TWIST_IN_FOREARM
    scan: bool = DEFAULT_SCAN
    alt_starts: tuple = DEFAULT_ALT_STARTS
    step_scale: float = 1.0
    torso_check: bool = True
    torso_check_every: int = 5
    polish_evals: int = 0
    background: float = 0.0
    smooth: float = DEFAULT_SMOOTH
    prior_velocity: float = DEFAULT_PRIOR_VELOCITY
    rescue: float = DEFAULT_RESCUE
    rescue_evals: int = DEFAULT_RESCUE_EVALS
    anchor: float = DEFAULT_ANCHOR
    anchor_keyframes: int = DEFAULT_ANCHOR_KEYFRAMES
    region: float = DEFAULT_REGION
    edges: float = DEFAULT_EDGES
    forearm_edge_gain: float = DEFAULT_FOREARM_EDGE_GAIN
    edge_visibility: bool = DEFAULT_EDGE_VISIBILITY
    stills: str = DEFAULT_STILLS
    anchor_detail: float = DEFAULT_ANCHOR_DETAIL
    torso_warn_factor: float = 1.5
    torso_warn_min: float = 8.0
    cross_view: float = DEFAULT_CROSS_VIEW
    skinning: str = DEFAULT_SKINNING

    @classmethod
    def from_dict(cls, d: dict | None) -> "TrackOptions":
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise MocapError(f"unknown tracking option(s) {bad}; known: {sorted(known)}", where="tracking")
        arms = tuple(d.pop("arms", ("l", "r")))
        for a in arms:
            if a not in ("l", "r"):
                raise MocapError(f"tracking.arms: {a!r} is not 'l' or 'r'")
        search = AnnealOptions.from_dict({**TRACK_SEARCH_DEFAULTS, **(d.pop("search", None) or {})})
        dofs = JointConfig.from_dict(d.pop("dofs", None))
        for k, hi in (("anchor", 1.0), ("region", 1.0), ("anchor_detail", 1.0), ("cross_view", 1.0), ("smooth", None),
                      ("background", None), ("edges", None), ("forearm_edge_gain", None), ("rescue", None)):
            check_weight(f"tracking.{k}", d.get(k, 0.0), hi)
        check_count("tracking.anchor_keyframes", d.get("anchor_keyframes", 1))
        check_prior_velocity("tracking.prior_velocity", d.get("prior_velocity", DEFAULT_PRIOR_VELOCITY))
        check_count("tracking.rescue_evals", d.get("rescue_evals", DEFAULT_RESCUE_EVALS))
        check_choice("tracking.stills", d.get("stills", DEFAULT_STILLS), STILLS_MODES)
        check_choice("tracking.skinning", d.get("skinning", DEFAULT_SKINNING), SKINNING_MODES)
        if not isinstance(d.get("edge_visibility", True), bool):
            raise MocapError(f"tracking.edge_visibility {d['edge_visibility']!r}: must be true or false",
                             where="tracking.edge_visibility")
        if "alt_starts" in d:
            alt = d["alt_starts"]
            if not isinstance(alt, (list, tuple)) or not all(isinstance(w, (int, float)) and not isinstance(w, bool)
                                                             and 0 <= w <= 2 for w in alt):
                raise MocapError(f"tracking.alt_starts {alt!r}: must be a list of fractions between 0 and 2",
                                 where="tracking.alt_starts")
            d["alt_starts"] = tuple(float(w) for w in alt)
        return cls(arms=arms, search=search, dofs=dofs, **d)


@dataclass
class FrameResult:
    """Tracking outcome of one frame.

    Attributes
    ----------
    frame : int, scene frame number.
    pose : (B, 3, 3) float64 local rotations.
    params : dict side -> (5,) radians (:data:`mocap_addon.joints.DOF_NAMES`).
    criterion : dict part -> float, E (7.6 + occlusion penalty, + the temporal prior when
        ``TrackOptions.smooth`` is on) at the found pose.
    error : dict part -> float, pooled mean absolute error (0..255) at the found pose.
    visibility : dict part -> float, occlusion ratio V (7.8) at the found pose.
    low_confidence : dict part -> bool, ``V < LOW_CONFIDENCE_V``.
    torso_criterion : float or None.
    n_evals, n_calls : criterion evaluations / renderer passes this frame.
    seconds : wall time of the frame.
    warnings : list of str.
    rescued : tuple of the sides whose pose the rescue search refined this frame (``TrackOptions.rescue``).
    arm_criterion : dict side -> the whole-arm criterion the rescue compared, at the final pose.
    """

    frame: int
    pose: np.ndarray
    params: dict
    criterion: dict
    error: dict
    visibility: dict
    low_confidence: dict
    torso_criterion: float | None
    n_evals: int
    n_calls: int
    seconds: float
    warnings: list = field(default_factory=list)
    rescued: tuple = ()
    arm_criterion: dict = field(default_factory=dict)


@dataclass
class Progress:
    """What :func:`track` yields after each frame: ``index`` of ``total`` frames, the frame's result
    and a one-line status."""

    index: int
    total: int
    result: FrameResult
    message: str


@dataclass
class TrackResult:
    frames: list
    warnings: list
    cancelled: bool = False
    prepose: object = None
    anchor_frames: list = field(default_factory=list)
    """Frames whose textures the anchor holds (:class:`~mocap_addon.texture.AnchorBank` keyframes)."""


SCAN_GRID_DEG = {"forearm": {3: (-15.0, 0.0, 15.0), 4: (-40.0, -20.0, 0.0, 20.0, 40.0)}}
"""Coarse start grids per stage (DOF index -> offsets in degrees from the frame's start), scored in
one batched pass when ``TrackOptions.scan`` (15 hypotheses for the forearm)."""


ANCHOR_GATE = 1.2
ANCHOR_GATE_FRAMES = 20
"""A frame becomes an anchor keyframe only when every searched part's criterion is at most
ANCHOR_GATE times its median over the last ANCHOR_GATE_FRAMES frames (a lost arm is not anchored)."""


COLOUR_MATCH = True
"""Scale the stills' colours to the first frame's (:func:`mocap_addon.texture.match_colours`) before
they join the anchor: photos and video rarely share exposure and white balance."""

SCAN_MARGIN = 0.95
"""A grid point replaces the start only when its criterion is below this fraction of the start's."""


def _scan_start(obj, x0, free, stage, lower, upper):
    """Best point of the stage's coarse grid around ``x0`` (the free DOFs' values), or ``x0`` itself.

    Returns (x, n_evaluated)."""
    grid = SCAN_GRID_DEG.get(stage, {})
    axes = [np.radians(grid.get(i, (0.0,))) for i in free]
    if all(len(a) == 1 for a in axes):
        return x0, 0
    offs = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(free))
    X = np.clip(x0[None] + offs, lower, upper)
    X = np.unique(X, axis=0)
    E = obj(X)
    i = int(np.argmin(E))
    j = int(np.argmin(np.abs(X - x0).sum(axis=1)))  # the start itself (offset 0)
    # hysteresis: leave the start only for a clearly better point (the criterion's noise floor)
    return (X[i] if E[i] < SCAN_MARGIN * E[j] else X[j]), len(X)


def _stages(opt):
    """Hierarchical stages (part, DOF indices): :data:`mocap_addon.joints.STAGES`, with the shoulder
    twist searched again with the forearm when ``opt.twist_in_forearm``."""
    if not opt.twist_in_forearm:
        return STAGES
    return tuple((part, tuple(sorted(set(idx) | {2})) if part == "forearm" else idx) for part, idx in STAGES)


def _steady(crit, hist):
    """True when every part's criterion this frame (``crit``: part -> value) is at most
    :data:`ANCHOR_GATE` times its median over its last :data:`ANCHOR_GATE_FRAMES` frames (``hist``: part
    -> list of values); parts with fewer than 3 past frames do not count."""
    return all(c <= ANCHOR_GATE * np.median(hist[p][-ANCHOR_GATE_FRAMES:]) for p, c in crit.items()
               if len(hist.get(p, ())) >= 3)


def _rescue_due(value, hist, margin):
    """True when the whole-arm criterion ``value`` is more than ``margin`` above the median of the last
    :data:`RESCUE_FRAMES` values of ``hist`` (at least 3 of them); never when ``margin`` is 0."""
    return bool(margin > 0 and len(hist) >= 3 and np.isfinite(value)
                and value > np.median(hist[-RESCUE_FRAMES:]) + margin)


def _arm_masks(side):
    """The part ids of a whole arm (upper arm, forearm, hand)."""
    return [_part_id(f"{p}_{side}") for p in ("upper_arm", "forearm", "hand")]


def _arm_criterion(renderer, arm, pose, root_offset):
    """The whole arm's criterion E at ``pose`` (one evaluation, upper arm + forearm + hand scored)."""
    renderer.begin_part(arm.upper, pose, mask_parts=_arm_masks(arm.side), root_offset=root_offset)
    err = float(renderer.evaluate(pose[None]).E[0])
    renderer.end_part()
    return err


def _rescue(renderer, arm, pose, params, opt, hist, root_offset):
    """``TrackOptions.rescue`` for one arm after its hierarchical searches: ``params`` (5,) found so far,
    ``hist`` the arm's whole-arm criterion of earlier frames (appended to). Returns (params, pose,
    evaluations, renderer calls, rescued, the whole-arm criterion at the returned pose)."""
    err = _arm_criterion(renderer, arm, pose, root_offset)
    n_evals = n_calls = 1
    rescued = _rescue_due(err, hist, opt.rescue)
    if rescued:
        so = AnnealOptions(method="nm", max_evals=opt.rescue_evals, seed=opt.search.seed)
        prior = np.zeros(len(params))
        prior[list(RESCUE_PRIOR_DOFS)] = opt.smooth
        params, _, ne, nc = _search_part(renderer, arm, pose, params, opt.dofs.free(range(5)), arm.upper,
                                         _arm_masks(arm.side), so, opt.step_scale * RESCUE_STEP, root_offset,
                                         smooth=prior)
        pose = arm.apply(pose, params)[0]
        err = _arm_criterion(renderer, arm, pose, root_offset)
        n_evals, n_calls = n_evals + ne + 1, n_calls + nc + 1
    if np.isfinite(err):   # an arm no view sees has no criterion to compare with
        hist.append(err)
    return params, pose, n_evals, n_calls, rescued, err


def arm_interest(faces, vertex_parts, arms):
    """(F,) bool: the triangles of the tracked arms (upper arm, forearm, hand of each side)."""
    arm_parts = [p for s in arms for p in _arm_masks(s)]
    return np.any(np.isin(np.asarray(vertex_parts)[np.asarray(faces)], arm_parts), axis=1)


def _anchor_bank(learner, opt, arms, stills=None):
    """The :class:`AnchorBank` of a take, holding the first frame's texture set (``learner.textures``):
    keyframes count the tracked arms' triangles; ``stills`` (a
    :func:`~mocap_addon.texture.still_textures` set) is held as ``opt.stills`` says, its colours
    matched to the first frame's when :data:`COLOUR_MATCH`."""
    faces = learner.faces
    interest = None if learner.vertex_parts is None else arm_interest(faces, learner.vertex_parts, arms)
    base = stills if opt.stills != "off" else None
    if base is not None and COLOUR_MATCH:
        base = match_colours(base, learner.textures)
    bank = AnchorBank(faces, opt.anchor_keyframes, interest=interest, base=base, base_first=opt.stills == "first")
    bank.update(learner.textures)
    return bank


def _set_anchor(renderer, bank, opt):
    """Install the anchor bank's textures (with the detail term's weight when there is one)."""
    if opt.anchor_detail > 0:
        renderer.set_anchor(bank.texture_set(), opt.anchor, detail=opt.anchor_detail)
    else:
        renderer.set_anchor(bank.texture_set(), opt.anchor)


def _part_id(name):
    return PARTS.index(name)


def _depth_maps(renderer, pose, root_offset):
    """The renderer's z-buffers for texture learning's visibility test when it has them (the GPU
    renderer draws them in a few ms), else None (texture learning rasterises on the CPU)."""
    fn = getattr(renderer, "depth_maps", None)
    return fn(pose, root_offset=root_offset) if fn is not None else None


def _visible_share(renderer, arm, pose, params):
    """The searched part's visible share at ``params`` (5,): the mean over the views of ``N_v / U_v``,
    its visible pixels over its projection without the static body (0 in a view it does not project
    into), in 0..1. One evaluation; call between ``begin_part`` and ``end_part``."""
    r = renderer.evaluate(arm.apply(pose, arm.clip(params)[None]))
    U = np.asarray(r.unoccluded[0], dtype=np.float64)
    return float(np.mean(np.where(U > 0, r.visible[0] / np.maximum(U, 1.0), 0.0)))


def _search_part(renderer, arm, pose, params, free, bones, masks, options, step_factor, root_offset,
                 scan_stage=None, smooth=0.0, alts=None, edge_weight=None, set_edges=None, centre=None):
    """One part search: the static body rendered once (``begin_part``), then the free DOFs searched.

    Parameters
    ----------
    params : (5,) the arm's start parameters (radians); free : DOF indices searched; bones : the
    bones that move (their subtree too); masks : scored part ids; options : AnnealOptions;
    step_factor : multiplies the DOFs' initial steps; scan_stage : stage name whose coarse start grid
    is scored first (:func:`_scan_start`), or None; edge_weight : when given, the edge term's weight
    times the part's visible share at ``params`` (:func:`_visible_share`) is sent through the callable
    ``set_edges`` before the search (``TrackOptions.edge_visibility``; counted as one evaluation);
    smooth : the temporal prior's weight, one for all DOFs or (5,) per DOF (:class:`_Objective`);
    centre : (5,) where the temporal prior ``smooth`` is centred (:func:`_prior_centre`; default ``params``).

    Returns
    -------
    (params (5,) new array, the :class:`_Objective` (its ``best`` row), evaluations, renderer calls)
    """
    renderer.begin_part(bones, pose, mask_parts=masks, root_offset=root_offset)
    obj = _Objective(renderer, arm, pose, params, free, smooth, centre)
    out, n_evals, n_calls = params.copy(), 0, 0
    if edge_weight is not None:
        set_edges(edge_weight * _visible_share(renderer, arm, pose, params))
        n_evals, n_calls = 1, 1
    f = list(free)
    if f:
        lo, hi = arm.lower[f], arm.upper_bounds[f]
        x0 = params[f]
        if scan_stage is not None:
            x0, ne = _scan_start(obj, x0, free, scan_stage, lo, hi)
            n_evals += ne
            n_calls += int(ne > 0)
        if alts:   # other starts (TrackOptions.alt_starts), scored in one pass: the search starts at the best
            X = np.clip(np.array([x0] + [a_[f] for a_ in alts]), lo, hi)
            E = obj(X)
            x0 = X[int(np.argmin(E))]
            n_evals += len(X)
            n_calls += 1
        res = minimize(obj, x0, arm.step[f] * step_factor, lo, hi, options)
        out[f] = res.x
        n_evals += res.n_evals
        n_calls += res.n_calls
    else:
        obj(params[None, f])
    renderer.end_part()
    return out, obj, n_evals, n_calls


PRIOR_VELOCITY_DOFS = TWIST_DOFS
"""The DOFs whose temporal prior ``TrackOptions.prior_velocity`` moves: the shoulder twist and the
forearm twist (:data:`mocap_addon.joints.DOF_NAMES`), the rotations the images show least."""


def _prior_centre(arm, last, start, cur, fraction):
    """Centre of the temporal prior for one part search, (5,) parameters (``TrackOptions.prior_velocity``).

    ``arm``: the :class:`ArmDofs` (its limits); ``last``: the last frame's result; ``start``: this
    frame's start (the constant-velocity prediction); ``cur``: the arm's parameters so far this frame
    (``start`` but for the DOFs earlier searches of the frame moved, which keep their found value);
    ``fraction``: of the predicted change, for the :data:`PRIOR_VELOCITY_DOFS` not yet searched this
    frame; every other DOF keeps ``cur``.
    """
    if fraction == 1.0:   # the prediction itself (the tracker before prior_velocity, bit for bit)
        return cur
    move = (cur == start) & np.isin(np.arange(len(cur)), PRIOR_VELOCITY_DOFS)
    return np.where(move, arm.clip(last + fraction * (start - last)), cur)


class _Objective:
    """Batched criterion of a parameter subset: (K, d) -> (K,), remembering the best EvalResult row.
    ``params`` (5,) fills the DOFs not searched; the temporal prior ``smooth`` (one weight, or (5,) per
    DOF) is centred on ``centre`` (5,), default ``params``."""

    def __init__(self, renderer, arm, pose, params, idx, smooth=0.0, centre=None):
        self.r, self.arm, self.pose, self.params, self.idx = renderer, arm, pose, params, list(idx)
        self.centre = params if centre is None else centre
        self.weights = None if np.ndim(smooth) == 0 else np.asarray(smooth, float)[self.idx]
        self.smooth = float(np.max(smooth))   # > 0: some DOF has a prior
        self.best = (np.inf, None, None)

    def full(self, X):
        P = np.repeat(self.params[None], len(X), axis=0)
        P[:, self.idx] = X
        return P

    def __call__(self, X):
        P = self.arm.clip(self.full(X))
        res = self.r.evaluate(self.arm.apply(self.pose, P))
        E = res.E
        if self.smooth > 0 and self.idx:
            # temporal prior: quadratic in the distance from its centre, one initial step = smooth
            d = (P[:, self.idx] - self.centre[self.idx]) / self.arm.step[self.idx]
            if self.weights is None:
                E = E + self.smooth * np.einsum("ki,ki->k", d, d)
            else:
                E = E + np.einsum("ki,ki,i->k", d, d, self.weights)
        i = int(np.argmin(E))
        if E[i] < self.best[0]:
            self.best = (float(E[i]), float(res.error[i]), float(res.occlusion_ratio[i]))
        return E


def track(renderer, rig, frames: Iterable, initial_pose, options: TrackOptions | None = None,
          n_frames: int | None = None, textures=None, rigid=None, root_offset=None,
          still_textures=None) -> Iterator[Progress]:
    """Track the arms over a frame sequence.

    Parameters
    ----------
    renderer : PartRenderer with textures set, built for ``rig`` and the tracking cameras.
    rig : Rig (the subject).
    frames : iterable of ``(frame_number, images)``, images: view name -> (H, W, 3) uint8 RGB.
    initial_pose : (B, 3, 3) pose at the first frame (pre-positioned, never the truth).
    options : TrackOptions.
    n_frames : total count for progress messages (optional).
    textures : ``texture.TextureLearner`` or None.  When given, textures are learned on the first
        frame at ``initial_pose`` and refreshed (at the tracked pose) when the learner says so (7.4);
        otherwise the renderer's textures must already be set.
    rigid : bool or None, skinning used for texture learning; None (default): the renderer's
        (``renderer.rigid``), else ``options.skinning``.
    root_offset : (4, 4) optional world transform of the root bones (static torso placement).
    still_textures : TextureSet or None, beyond the thesis: the capture stills' texture
        (:func:`mocap_addon.texture.still_textures`, learned on the renderer's triangles with the
        renderer's cameras as owners), held in the anchor as ``options.stills`` says.

    Yields
    ------
    Progress after every frame.

    Returns
    -------
    TrackResult (the generator's return value, ``StopIteration.value``).
    """
    opt = options or TrackOptions()
    if rigid is None:
        rigid = bool(getattr(renderer, "rigid", opt.skinning == "rigid"))
    arms = {s: ArmDofs(rig, s, opt.dofs) for s in opt.arms}
    pose = np.array(initial_pose, dtype=np.float64, copy=True)
    params = {s: a.clip(a.params_from_pose(pose)) for s, a in arms.items()}
    prev = None
    torso0 = None
    out, warnings = [], []
    vis_prev = {}
    hist = {}          # part -> criterion per frame (the anchor keyframes' gate)
    arm_hist = {s: [] for s in arms}   # side -> whole-arm criterion per frame (the rescue's reference)
    torso_bones = [rig.bone_index(b) for b in rig.roles.get("root", [])] or [0]
    stages = _stages(opt)
    plates = None
    bank = None
    if opt.background > 0 and hasattr(renderer, "set_background") and hasattr(renderer, "depth_maps"):
        from .background import BackgroundPlates

        plates = BackgroundPlates(renderer.cameras)
    if hasattr(renderer, "set_region"):
        renderer.set_region(opt.region)
    if hasattr(renderer, "set_cross"):
        renderer.set_cross(opt.cross_view)
    edge_weights = {stage: opt.edges * (opt.forearm_edge_gain if stage == "forearm" else 1.0) for stage, _ in stages}
    # the part searches weigh the edge term by the part's visible share (measured in each search)
    by_visibility = opt.edge_visibility and hasattr(renderer, "set_edges")
    edge_now = None

    def set_edges(w):   # the renderer's edge weight, sent when it changes (per stage: forearm_edge_gain)
        nonlocal edge_now
        if hasattr(renderer, "set_edges") and w != edge_now:
            renderer.set_edges(w)
            edge_now = w

    set_edges(opt.edges)
    for index, (frame, images) in enumerate(frames):
        t0 = time.perf_counter()
        renderer.set_frame(images)
        if index == 0 and (textures is not None or plates is not None):
            depth = _depth_maps(renderer, pose, root_offset)  # the pre-positioned puppet, drawn once
            if textures is not None:
                textures.update(frame, skin(rig, pose, rigid=rigid, root_offset=root_offset), images, force=True,
                                depth=depth)
                renderer.set_textures(textures.textures)
                if opt.anchor > 0 and hasattr(renderer, "set_anchor"):
                    bank = _anchor_bank(textures, opt, arms, still_textures)
                    _set_anchor(renderer, bank, opt)
            if plates is not None:
                plates.update(images, depth)
                renderer.set_background(plates.plates, opt.background)
        # constant-velocity prediction in parameter space
        start = {s: params[s].copy() for s in arms}
        if opt.predict and prev is not None:
            start = {s: arms[s].clip(2 * params[s] - prev[s]) for s in arms}
        prev = {s: params[s].copy() for s in arms}
        cur = {s: start[s].copy() for s in arms}
        for s, a in arms.items():
            pose = a.apply(pose, cur[s])[0]
        crit, err, vis = {}, {}, {}
        n_evals = n_calls = 0
        fw = []
        for level, (stage, idx) in enumerate(stages):
            # siblings of this level, least occluded first (7.6)
            sides = list(arms)
            part_ids = [_part_id(f"{stage}_{s}") for s in sides]
            if len(sides) > 1:
                # the first frame renders the label image; later frames reuse the visibility found
                # by the previous frame's search (same quantity, no extra render)
                if all(f"{stage}_{s}" in vis_prev for s in sides):
                    V = np.array([vis_prev[f"{stage}_{s}"] for s in sides])
                else:
                    V = np.asarray(renderer.occlusion_ratios(pose, part_ids, root_offset=root_offset))
                sides = [sides[i] for i in np.argsort(-V, kind="stable")]
            for s in sides:
                a = arms[s]
                free = opt.dofs.free(idx)
                part = f"{stage}_{s}"
                # the searched DOFs' bones: the forearm stage moves the upper arm too when it owns the
                # shoulder twist (DOF 2)
                bones = a.upper if (stage == "upper_arm" or 2 in idx) else a.fore
                masks = [_part_id(part)]
                if stage == "upper_arm" and opt.score_children:
                    masks += [_part_id(f"forearm_{s}"), _part_id(f"hand_{s}")]
                if stage == "forearm" and opt.hand_in_forearm:
                    masks += [_part_id(f"hand_{s}")]
                so = AnnealOptions(**{**opt.search.__dict__, "seed": opt.search.seed + 1000 * index + 10 * level
                                      + (s == "r")})
                alts = None
                if opt.alt_starts and opt.predict and index > 0:
                    # the last pose plus these fractions of the predicted change (the prediction overshoots
                    # when a joint stops)
                    alts = [a.clip(params[s] + w * (start[s] - params[s])) for w in opt.alt_starts]
                ew = edge_weights[stage] if by_visibility and edge_weights[stage] > 0 else None
                if ew is None:
                    set_edges(edge_weights[stage])
                centre = _prior_centre(a, params[s], start[s], cur[s], opt.prior_velocity)
                cur[s], obj, ne, nc = _search_part(renderer, a, pose, cur[s], free, bones, masks, so,
                                                   opt.step_scale, root_offset, stage if opt.scan else None,
                                                   opt.smooth, alts, ew, set_edges, centre)
                n_evals += ne
                n_calls += nc
                pose = a.apply(pose, cur[s])[0]
                crit[part], err[part], vis[part] = obj.best
                if vis[part] < LOW_CONFIDENCE_V:
                    fw.append(f"frame {frame}: {part} mostly hidden (V={vis[part]:.2f}); low confidence")
        set_edges(opt.edges)   # the polish and the torso check: the upper arm's weight
        if opt.polish_evals > 0:
            for s, a in arms.items():
                free = opt.dofs.free(range(5))
                masks = _arm_masks(s)
                so = AnnealOptions(method="nm", max_evals=opt.polish_evals, seed=opt.search.seed)
                cur[s], _, ne, nc = _search_part(renderer, a, pose, cur[s], free, a.upper, masks, so,
                                                 0.5 * opt.step_scale, root_offset)
                n_evals += ne
                n_calls += nc
                pose = a.apply(pose, cur[s])[0]
        rescued, arm_crit = [], {}
        if opt.rescue > 0:
            for s, a in arms.items():
                cur[s], pose, ne, nc, done, arm_crit[s] = _rescue(renderer, a, pose, cur[s], opt, arm_hist[s],
                                                                 root_offset)
                n_evals += ne
                n_calls += nc
                if done:
                    rescued.append(s)
        params = cur
        vis_prev = dict(vis)
        torso = None
        if opt.torso_check and index % max(1, opt.torso_check_every) == 0:
            renderer.begin_part(torso_bones, pose, mask_parts=[_part_id("torso")], root_offset=root_offset)
            r = renderer.evaluate(pose[None])
            renderer.end_part()
            torso = float(r.error[0]) if np.isfinite(r.error[0]) else None
            # the baseline is the first check after the first frame: the first frame is scored against
            # the texture learned from that very frame, about a third of what a static torso scores later
            # (bench/tracker.py: 2.6 then 5.5-9.3 with the torso still; torso_warn_min: bench/TRACKING.md)
            if torso is not None and (index > 0 or textures is None):
                if torso0 is None:
                    torso0 = torso
                elif torso > opt.torso_warn_factor * torso0 and torso > torso0 + opt.torso_warn_min:
                    fw.append(f"frame {frame}: the criterion over the torso rose from {torso0:.1f} to "
                              f"{torso:.1f}; the tracker assumes a static torso (did the subject move?)")
        depth = None
        if textures is not None and index > 0 and textures.due(frame):
            depth = _depth_maps(renderer, pose, root_offset)
            textures.update(frame, skin(rig, pose, rigid=rigid, root_offset=root_offset), images, depth=depth)
            renderer.set_textures(textures.textures)
            # a keyframe is anchored for good: only from a frame whose fit looks as good as usual
            if bank is not None and _steady(crit, hist) and bank.update(textures.textures):
                _set_anchor(renderer, bank, opt)
        for p, c in crit.items():
            hist.setdefault(p, []).append(c)
        if plates is not None and index > 0:
            plates.update(images, _depth_maps(renderer, pose, root_offset) if depth is None else depth)
        fr = FrameResult(frame=int(frame), pose=pose.copy(), params={s: v.copy() for s, v in params.items()},
                         criterion=crit, error=err, visibility=vis,
                         low_confidence={p: v < LOW_CONFIDENCE_V for p, v in vis.items()},
                         torso_criterion=torso, n_evals=n_evals, n_calls=n_calls,
                         seconds=time.perf_counter() - t0, warnings=fw, rescued=tuple(rescued), arm_criterion=arm_crit)
        out.append(fr)
        warnings.extend(fw)
        total = n_frames or 0
        msg = (f"frame {frame}: " + ", ".join(f"{p} E={crit[p]:.1f}" for p in crit)
               + (f", rescued {'+'.join(rescued)}" if rescued else "") + f" ({n_evals} evals, {fr.seconds:.2f} s)")
        yield Progress(index=index, total=total, result=fr, message=msg)
    return TrackResult(frames=out, warnings=warnings, anchor_frames=bank.frames if bank is not None else [])


def run(gen):
    """Drive a :func:`track` generator to the end; returns its :class:`TrackResult`."""
    from .progress import drive

    return drive(gen)
