"""Bridge for tracking: a take (``jobs.Take``) + the subject .blend -> engine arrays -> keyframes.

:func:`prepare` validates everything before any work starts (views without calibration, a rig
without the needed bone roles, frames missing or of the wrong size, an empty frame range) and
returns a :class:`TrackInputs`.  :func:`run` is a generator (one :class:`~mocap_addon.tracker.
Progress` per frame) that the modal operator, the blocking loop and the batch CLI drive alike; it
writes keyframes every ``chunk`` frames and once more in a ``finally`` block, so a crash or a cancel
mid-run loses no frame already tracked.

Frames come from each view's movie (``cv2.VideoCapture``) or numbered image files; cameras from the
scene's ``mocap_view`` cameras (``cameras.camera_from_blender``) or a view's inline ``camera``.  A
video that is a uniform downscale of the still scales the camera's K (``Camera.scaled``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import bpy
import cv2
import numpy as np

from ..errors import MocapError
from ..progress import drive
from ..joints import ArmDofs, JointConfig
from ..jobs import image_size
from ..tracker import TrackOptions, track
from . import cameras as cam_io
from . import keyframes

SIDES = {"arm_l": "l", "arm_r": "r"}


@dataclass
class TrackInputs:
    """Everything a tracking run needs, validated.

    Attributes
    ----------
    take : jobs.Take.  frames : list of int scene frames.  fps : float (take clock).
    cameras : list of Camera, one per take view, in video-frame pixels.
    arm_obj, mesh_obj : the subject armature / mesh.  rig : Rig read from them (roles per take).
    sides : tuple of "l"/"r".  options : TrackOptions.
    """

    take: object
    frames: list
    fps: float
    cameras: list
    arm_obj: object
    mesh_obj: object
    rig: object
    sides: tuple
    options: TrackOptions
    warnings: list = field(default_factory=list)
    stills: list = field(default_factory=list)
    """(Camera, photo path) of each calibrated still the anchor may use (``TrackOptions.stills``):
    empty when the option is off or the subject was not built from these photos."""


# ------------------------------------------------------------------ frames
class FrameSource:
    """Reads one view's frames as (H, W, 3) uint8 RGB (converted from cv2's BGR here, once)."""

    def __init__(self, view, fps):
        self.view, self.fps = view, fps
        self._cap, self._next = None, None

    def size(self, frame):
        """(w, h) of the source image for ``frame`` without decoding it (None if missing)."""
        if self.view.frames:
            p = self.view.frame_path(frame, self.fps)
            return image_size(p) if os.path.exists(p) else None
        cap = self._open()
        return int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))

    def count(self):
        """Number of frames in the movie (None for image sequences)."""
        if self.view.frames:
            return None
        return int(self._open().get(cv2.CAP_PROP_FRAME_COUNT))

    def _open(self):
        if self._cap is None:
            if not os.path.exists(self.view.video):
                raise MocapError(f"view {self.view.name}: video {self.view.video} does not exist")
            self._cap = cv2.VideoCapture(self.view.video)
            if not self._cap.isOpened():
                raise MocapError(f"view {self.view.name}: cannot open video {self.view.video}")
            self._next = 0
        return self._cap

    def read(self, frame) -> np.ndarray:
        if self.view.frames:
            p = self.view.frame_path(frame, self.fps)
            img = cv2.imread(p, cv2.IMREAD_COLOR)
            if img is None:
                raise MocapError(f"view {self.view.name}: cannot read frame {frame} ({p})")
            return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        cap = self._open()
        idx = self.view.source_frame(frame, self.fps)
        if idx != self._next:
            cap.set(cv2.CAP_PROP_POS_FRAMES, idx)
        ok, img = cap.read()
        if not ok:
            raise MocapError(f"view {self.view.name}: video {self.view.video} has no frame {idx} "
                             f"(scene frame {frame})")
        self._next = idx + 1
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def close(self):
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def iter_frames(sources, names, frames):
    """Yield ``(frame, {view name: image})`` for the tracker."""
    for f in frames:
        yield f, {n: s.read(f) for n, s in zip(names, sources)}


# ------------------------------------------------------------------ validation
def _subject(scene, take):
    from .scene_io import _deform_armature
    arm_obj = None
    if take.rig:
        arm_obj = scene.objects.get(take.rig)
        if arm_obj is None or arm_obj.type != 'ARMATURE':
            raise MocapError(f"take: rig {take.rig!r} is not an armature in the scene", where="take:rig")
    else:
        st = getattr(scene, "mocap", None)
        arm_obj = getattr(st, "subject_armature", None) if st is not None else None
        if arm_obj is None:
            arms = [o for o in scene.objects if o.type == 'ARMATURE' and o.name.endswith("_subject")]
            if len(arms) != 1:
                raise MocapError("no subject rig to track: build the model first, or name the armature "
                                 "with \"rig\" in the take file")
            arm_obj = arms[0]
    meshes = [o for o in scene.objects if o.type == 'MESH' and _deform_armature(o) == arm_obj]
    if not meshes:
        raise MocapError(f"armature {arm_obj.name!r} deforms no mesh; the tracker needs the subject's skin")
    return arm_obj, max(meshes, key=lambda o: len(o.data.vertices))


def prepare(take, scene=None, options: TrackOptions | None = None, fps=None) -> TrackInputs:
    """Validate a take against the scene and gather the inputs (no tracking work yet).

    Raises
    ------
    MocapError naming the view / role / frame that is wrong.
    """
    from .scene_io import rig_from_objects
    scene = scene or bpy.context.scene
    if take.frame_end < take.frame_start:
        raise MocapError(f"take: frame range {take.frame_start}..{take.frame_end} is empty", where="take:frame_end")
    fps = float(fps or take.fps or scene.render.fps / scene.render.fps_base)
    arm_obj, mesh_obj = _subject(scene, take)
    rig = rig_from_objects(arm_obj, mesh_obj)
    for role, bones in (take.bones or {}).items():
        bones = [bones] if isinstance(bones, str) else list(bones)
        for b in bones:
            if b not in rig.bone_names:
                raise MocapError(f"take: bones.{role}: armature {arm_obj.name!r} has no bone {b!r}",
                                 where=f"take:bones.{role}")
        rig.roles[role] = bones
    sides = tuple(SIDES[g] for g in take.track if g in SIDES)
    if not sides:
        raise MocapError(f"take: track {take.track} names no arm; this version tracks arm_l / arm_r")
    opt = options or TrackOptions()
    opt.arms = sides
    if take.limits or take.fixed:
        opt.dofs = JointConfig.from_take(take.limits, take.fixed)
    for s in sides:
        for role in (f"upper_arm_{s}", f"forearm_{s}"):
            if not rig.roles.get(role):
                raise MocapError(f"rig {arm_obj.name!r} has no bone mapped to role {role!r}: map it in the "
                                 f"Model panel's bone roles or with \"bones\": {{\"{role}\": \"<bone name>\"}} "
                                 f"in the take file", where=f"roles.{role}")
        ArmDofs(rig, s, opt.dofs)
    # cameras
    scene_cams = cam_io.view_cameras(scene)
    take.require_views(scene_cams)
    cams = []
    frames = list(range(take.frame_start, take.frame_end + 1))
    for v in take.views:
        src = FrameSource(v, fps)
        first = src.size(frames[0])
        if first is None:
            raise MocapError(f"view {v.name}: frame {frames[0]} is missing ({v.frame_path(frames[0], fps)})")
        if v.camera is not None:
            cam = v.camera.to_camera(first, name=v.name)
        else:
            obj = scene_cams[v.name]
            cam = cam_io.camera_from_blender(obj, scene=scene)
            cam = cam.copy(name=v.name) if cam.name != v.name else cam
        s = v.scale or (first[0] / cam.size[0])
        if abs(cam.size[0] * s - first[0]) > 0.5 or abs(cam.size[1] * s - first[1]) > 0.5:
            raise MocapError(f"view {v.name}: frames are {first[0]}x{first[1]} but the calibrated camera is "
                             f"{cam.size[0]}x{cam.size[1]}" + (f" x scale {v.scale}" if v.scale else "")
                             + "; a video must be a uniform scale of its still (set \"scale\")")
        if abs(s - 1) > 1e-9:
            cam = cam.scaled(s)
        cams.append(cam)
        # every frame present, same size
        if v.frames:
            for f in frames:
                sz = src.size(f)
                if sz is None:
                    raise MocapError(f"view {v.name}: frame {f} is missing ({v.frame_path(f, fps)})")
                if tuple(sz) != tuple(first):
                    raise MocapError(f"view {v.name}: frame {f} is {sz[0]}x{sz[1]}, the others {first[0]}x{first[1]}")
        else:
            n = src.count()
            last = v.source_frame(frames[-1], fps)
            if n and last >= n:
                raise MocapError(f"view {v.name}: video has {n} frames; frame {frames[-1]} needs index {last}")
            src.close()
    stills, warn = still_views(scene, arm_obj) if opt.stills != "off" else ([], None)
    if take.initial_pose == "prepose" and not any(v.landmarks for v in take.views):
        raise MocapError("take: no view has first-frame \"landmarks\" for pre-positioning; mark shoulders, "
                         "elbows and wrists on frame_start, or set \"initial_pose\": \"scene\"")
    return TrackInputs(take=take, frames=frames, fps=fps, cameras=cams, arm_obj=arm_obj, mesh_obj=mesh_obj,
                       rig=rig, sides=sides, options=opt, stills=stills, warnings=[warn] if warn else [])


UNREGISTERED = "the extension is not registered in this process (scene.mocap is missing)"
REGISTER_HINT = "call mocap_addon.blender.batch.ensure_registered() first, or run through batch.py"
"""What tracking says where it needs the scene's settings in a process that has not registered them
(the bpy module without ``register()``)."""


def still_views(scene, arm_obj):
    """The calibrated stills whose photos the subject model was built from: (list of (Camera, path),
    warning or None).

    Only a model made by build-model / refine (``mocap_generated``) has its rest pose in the photos'
    stance; for any other rig the stills are not used (the warning says so)."""
    if arm_obj.get("mocap_generated") not in ("intermediate", "subject"):
        return [], (f"rig {arm_obj.name!r} was not built from the capture photos (build-model): the anchor does "
                    "not use the stills' texture")
    st = getattr(scene, "mocap", None)
    if st is None:   # the bpy module without register(): the views' settings are unreadable
        return [], (f"{UNREGISTERED}, so the calibrated views' photos cannot be read: the anchor does not use "
                    f"the stills' texture; {REGISTER_HINT}")
    out = []
    for v in st.views:
        if v.camera is None or not v.calibrated:
            continue
        # the camera's background image first: Blender remaps its relative path when the .blend is
        # saved elsewhere, which it does not do for the view's path string
        paths = [bpy.path.abspath(b.image.filepath, library=b.image.library)
                 for b in v.camera.data.background_images if b.image is not None and b.image.filepath]
        paths += [bpy.path.abspath(v.image_path)] if v.image_path else []
        path = next((p for p in paths if os.path.isfile(p)), None)
        if path is not None:
            out.append((cam_io.camera_from_blender(v.camera, scene=scene).copy(name=v.name), path))
    return out, (None if out else "no calibrated view has its photo on disk: the anchor does not use the "
                 "stills' texture")


def load_still_textures(inputs: TrackInputs, renderer):
    """The stills' texture for the anchor (:func:`mocap_addon.texture.still_textures`) on the renderer's
    triangles, the subject at its rest pose (the photos' stance), or None (no stills, or none sees
    the arms: a warning is added)."""
    from ..texture import still_textures
    from ..tracker import arm_interest
    if not inputs.stills:
        return None
    rig, names = inputs.rig, [c.name for c in inputs.cameras]
    cams, imgs = [], []
    for cam, path in inputs.stills:
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None or img.shape[:2] != (cam.size[1], cam.size[0]):
            inputs.warnings.append(f"view {cam.name}: photo {path} is unreadable or not the camera's "
                                   f"{cam.size[0]}x{cam.size[1]}; not used for the anchor")
            continue
        cams.append(cam)
        imgs.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    if not cams:
        return None
    # photos far larger than the video cost atlas without adding detail the video can show
    f_video = max(c.K[0, 0] for c in inputs.cameras)
    scales = [min(1.0, 1.5 * f_video / c.K[0, 0]) for c in cams]
    faces = getattr(renderer, "faces", rig.faces)
    try:
        return still_textures(cams, imgs, rig.verts, faces, rig.vertex_parts(),
                              owners=[names.index(c.name) if c.name in names else -1 for c in cams],
                              interest=arm_interest(faces, rig.vertex_parts(), inputs.sides), scales=scales)
    except MocapError as e:
        inputs.warnings.append(str(e))
        return None


# ------------------------------------------------------------------ run
def scene_pose(arm_obj, rig) -> np.ndarray:
    """(B, 3, 3) the armature's current local rotations (``matrix_basis``) in rig bone order."""
    P = np.repeat(np.eye(3)[None], rig.n_bones, axis=0)
    for b, name in enumerate(rig.bone_names):
        pb = arm_obj.pose.bones.get(name)
        if pb is not None:
            P[b] = np.array(pb.matrix_basis.to_3x3())
    return P


def initial_pose(inputs: TrackInputs, images=None):
    """Starting pose at ``frame_start``: pre-positioned from the take's landmarks, or the scene's."""
    scene = bpy.context.scene
    scene.frame_set(inputs.frames[0])
    pose0 = scene_pose(inputs.arm_obj, inputs.rig)
    if inputs.take.initial_pose == "scene":
        return pose0, None
    from ..prepose import prepose
    lms = {v.name: v.landmarks for v in inputs.take.views if v.landmarks}
    res = prepose(inputs.rig, inputs.cameras, lms, pose0, inputs.sides, inputs.options.dofs)
    return res.pose, res


OCCLUSION_PENALTY = 20.0
"""Occlusion penalty used for tracking (intensity units for a fully hidden part).  Lower than the
renderer's default 40: on the bench footage a forearm that truly folds behind the body scored worse
at its true pose than at a visible wrong pose with 40 (bench/tracker.py, --penalty; before the anchor
texture). With the anchor keyframes, 8 annealing seeds of bench/tracker.py gave a sum of the six mean
errors of 107.2 / 93.9 / 102.4 / 75.4 / 92.9 / 89.5 deg at 4 / 10 / 15 / 20 / 25 / 30 (a noisy
curve: the tracker is chaotic), and the 160x120 clip of
tests/blender/test_track_gpu.py a mean right elbow error over 4 seeds of 3.30 / 3.01 / 4.42 deg at
10 / 20 / 30 (bench/TRACKING.md)."""


def make_renderer(inputs: TrackInputs):
    """The GPU renderer (``gpu_render.GPUPartRenderer``) for the subject and the tracking cameras, skinned
    as the take's ``tracking.skinning`` says."""
    from .gpu_render import GPUPartRenderer
    return GPUPartRenderer(inputs.rig, inputs.cameras, rigid=inputs.options.skinning == "rigid",
                           occlusion_penalty=OCCLUSION_PENALTY)


def run(inputs: TrackInputs, renderer=None, chunk=10, texture_every=1, keyer=None):
    """Track and key, as a generator of Progress; returns the :class:`~mocap_addon.tracker.TrackResult`.

    Parameters
    ----------
    inputs : from :func:`prepare`.
    renderer : PartRenderer (default :func:`make_renderer`).
    chunk : keyframes are written every ``chunk`` frames (and at the end / on error / on close).
    texture_every : refresh the textures every N frames (thesis 7.4: "every few frames"); 1 measured
        best on the bench (right arm over 120 frames: elbow 3.4 vs 13.1 deg with 5).
    keyer : callable(list of FrameResult) writing keys (default: keys on ``inputs.arm_obj``).
    """
    from ..texture import TextureLearner
    rig = inputs.rig
    renderer = renderer or make_renderer(inputs)
    names = [c.name for c in inputs.cameras]
    sources = [FrameSource(v, inputs.fps) for v in inputs.take.views]
    pose0, pre = initial_pose(inputs)
    faces = getattr(renderer, "faces", rig.faces)      # the GPU renderer draws a decimated mesh
    learner = TextureLearner(inputs.cameras, faces, rig.vertex_parts(), every=texture_every)
    keyer = keyer or (lambda frs: write_results(inputs.arm_obj, rig, frs, inputs.sides))
    pending = []
    stills = load_still_textures(inputs, renderer) if inputs.options.anchor > 0 else None
    gen = track(renderer, rig, iter_frames(sources, names, inputs.frames), pose0, inputs.options,
                n_frames=len(inputs.frames), textures=learner, still_textures=stills)
    result = None
    try:
        while True:
            try:
                p = next(gen)
            except StopIteration as stop:
                result = stop.value
                break
            pending.append(p.result)
            if len(pending) >= chunk:
                keyer(pending)
                pending = []
            yield p
    finally:
        if pending:
            keyer(pending)
        gen.close()
        for s in sources:
            s.close()
    if result is not None:
        result.prepose = pre
    return result


def write_results(arm_obj, rig, frame_results, sides):
    """Key the tracked arm bones and the per-part criterion curves for a list of FrameResult."""
    if not frame_results:
        return
    bones = {}
    for s in sides:
        a = ArmDofs(rig, s)
        bones.update({b: rig.bone_names[b] for b in a.bones})
    frames = [fr.frame for fr in frame_results]
    poses = np.array([fr.pose for fr in frame_results])
    props = {}
    for part in frame_results[0].criterion:
        props[part] = [fr.criterion.get(part, np.nan) for fr in frame_results]
    keyframes.write_pose_keys(arm_obj, frames, poses, bones, props=props)


def generic_rig(scene, what):
    """The scene's generic rig (``scene.mocap.armature``, the Model panel's) for keying the tracked
    rotations onto it too; ``what`` names the setting in the error (the CLI flag or the panel's)."""
    st = getattr(scene, "mocap", None)
    if st is None:
        raise MocapError(f"{what}: {UNREGISTERED}; {REGISTER_HINT}")
    generic = getattr(st, "armature", None)
    if generic is None:
        raise MocapError(f"{what}: the scene names no generic rig (Model panel)")
    return generic


def keyer_for(inputs: TrackInputs, generic=None):
    """The keyer of :func:`run`: keys the subject rig and, when given, the ``generic`` rig object too
    (the same local rotations on bones of the same names)."""
    def keyer(frs):
        write_results(inputs.arm_obj, inputs.rig, frs, inputs.sides)
        if generic is not None:
            write_results(generic, inputs.rig, frs, inputs.sides)
    return keyer


# ------------------------------------------------------------------ report + one-call entry
METHOD_NAMES = {"anneal": "sa", "sa": "sa", "nelder-mead": "nm", "nm": "nm", "cmaes": "cmaes"}


def report(inputs: TrackInputs, result, seconds=None) -> dict:
    """report.json section for a tracking run: per-frame criterion, visibility, flags, joint angles
    (ARCHITECTURE.md section 5 definitions, degrees), evaluations and timings, warnings."""
    from ..angles import arm_angles
    frames = []
    for fr in result.frames:
        frames.append({
            "frame": fr.frame,
            "criterion": {k: round(float(v), 4) for k, v in fr.criterion.items()},
            "error": {k: (None if not np.isfinite(v) else round(float(v), 4)) for k, v in fr.error.items()},
            "visibility": {k: round(float(v), 4) for k, v in fr.visibility.items()},
            "low_confidence": [k for k, v in fr.low_confidence.items() if v],
            "torso_criterion": fr.torso_criterion,
            "angles_deg": {s: {k: round(v, 3) for k, v in arm_angles(inputs.rig, fr.pose, s).items()}
                           for s in inputs.sides},
            "rescued": list(fr.rescued),
            "arm_criterion": {s: (None if not np.isfinite(v) else round(float(v), 4))
                              for s, v in fr.arm_criterion.items()},
            "evaluations": fr.n_evals, "renderer_passes": fr.n_calls, "seconds": round(fr.seconds, 4)})
    n = max(len(result.frames), 1)
    out = {"tracking": {
        "method": inputs.options.search.method, "max_evals_per_part": inputs.options.search.max_evals,
        "background_weight": inputs.options.background, "anchor_weight": inputs.options.anchor,
        "anchor_keyframes": inputs.options.anchor_keyframes, "anchor_frames": list(result.anchor_frames),
        "region_weight": inputs.options.region, "stills": inputs.options.stills,
        "anchor_detail": inputs.options.anchor_detail, "edge_weight": inputs.options.edges,
        "forearm_edge_weight": inputs.options.edges * inputs.options.forearm_edge_gain,
        "edge_weight_by_visibility": inputs.options.edge_visibility,
        "cross_view_weight": inputs.options.cross_view,
        "skinning": inputs.options.skinning,
        "start_scan": inputs.options.scan,
        "still_views": [c.name for c, _ in inputs.stills],
        "smooth": inputs.options.smooth, "prior_velocity": inputs.options.prior_velocity,
        "rescue": inputs.options.rescue, "rescue_evals": inputs.options.rescue_evals,
        "frames_rescued": {s: sum(s in f.rescued for f in result.frames) for s in inputs.sides},
        "twist_in_forearm": inputs.options.twist_in_forearm,
        "arms": list(inputs.sides), "views": [c.name for c in inputs.cameras],
        "frame_start": inputs.frames[0], "frame_end": inputs.frames[-1], "frames_tracked": len(result.frames),
        "cancelled": bool(result.cancelled), "static_torso_assumed": True,
        "initial_pose": inputs.take.initial_pose,
        "evaluations_per_frame": sum(f.n_evals for f in result.frames) / n,
        "seconds_per_frame": sum(f.seconds for f in result.frames) / n,
        "frames": frames}, "warnings": list(inputs.warnings) + list(result.warnings)}
    if result.prepose is not None:
        pr = result.prepose
        out["tracking"]["prepose"] = {"rms_px": pr.rms_px, "per_landmark_px": pr.per_landmark_px,
                                      "torso_px": pr.torso_px, "landmarks": pr.used}
    if seconds is not None:
        out["tracking"]["seconds"] = seconds
    return out


def track_in_scene(scene, take, method=None, frame_range=None, apply_to_generic=False, progress=None,
                   options: TrackOptions | None = None, renderer=None) -> dict:
    """Blocking tracking run (batch CLI): validate, pre-position, track, key; returns the report dict.

    Parameters
    ----------
    scene : bpy Scene holding the subject rig and the ``mocap_view`` cameras.
    take : jobs.Take.  method : "anneal" | "nelder-mead" | "cmaes" (or sa/nm), default the options'.
    frame_range : (start, end) overriding the take's.  apply_to_generic : also key the generic rig
        (same local rotations on bones of the same names).  progress : callable(str) per frame.
    """
    import time
    opt = options or TrackOptions()
    if method:
        if method not in METHOD_NAMES:
            raise MocapError(f"--method {method!r}: use anneal, nelder-mead or cmaes")
        opt.search.method = METHOD_NAMES[method]
    if frame_range:
        take.frame_start, take.frame_end = int(frame_range[0]), int(frame_range[1])
    inputs = prepare(take, scene, opt)
    generic = generic_rig(scene, "--apply-to-generic") if apply_to_generic else None
    t0 = time.perf_counter()
    result = drive(run(inputs, renderer=renderer, keyer=keyer_for(inputs, generic)),
                   (lambda p: progress(f"[{p.index + 1}/{len(inputs.frames)}] {p.message}")) if progress else None)
    return report(inputs, result, time.perf_counter() - t0)
