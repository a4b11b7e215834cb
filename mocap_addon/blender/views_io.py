"""Views and landmarks in the scene (``Scene.mocap.views``) <-> photos, cameras, job files, clips.

Bridge code shared by the Views/Landmarks operators and the batch CLI:

* :func:`add_view` — a photo becomes a view: a camera object (R's :mod:`.cameras` bridge) in the
  ``Mocap`` collection with the photo as background image and ``mocap_size`` = photo size.
* :func:`set_landmark` / :func:`clear_landmark` — validated 2D landmark edits.
* :func:`capture_to_scene` / :func:`scene_to_capture` — ``capture.json`` exchange
  (:mod:`mocap_addon.jobs`); a round trip gives identical data (exact imported values are kept
  in ``view.extra`` because Blender float properties are single precision).
* :func:`predict_missing` — project ``Scene.mocap.points3d`` into calibrated views.
* :func:`import_clip_tracks` — Movie Clip Editor tracks named like landmarks -> landmarks.
* :func:`camera_frame_in_region` — the camera frame rectangle in a 3D View region, for the pure
  conversions of :mod:`mocap_addon.viewcoords`.

Every function validates all input before it changes the scene, so a MocapError leaves it unchanged.
"""
from __future__ import annotations

import json
import math
import os

import bpy
import numpy as np

from .. import jobs
from ..camera import Camera, look_at, make_K
from ..errors import MocapError
from ..rig import LANDMARKS
from ..viewcoords import clip_marker_to_pixel, inside_image
from . import cameras

COLLECTION = "Mocap"
DEFAULT_CAMERA_CENTER = (0.0, -5.0, 1.0)
DEFAULT_CAMERA_TARGET = (0.0, 0.0, 1.0)


# ---------------------------------------------------------------------- small helpers
def _state(scene):
    return scene.mocap


def mocap_collection(scene):
    """The ``Mocap`` collection under the scene collection (created when missing)."""
    col = bpy.data.collections.get(COLLECTION)
    if col is None:
        col = bpy.data.collections.new(COLLECTION)
    if col not in scene.collection.children_recursive:
        scene.collection.children.link(col)
    return col


def _abspath(p):
    return os.path.normpath(bpy.path.abspath(p)) if p else ""


def _stored_path(p):
    """Path as stored in the .blend: relative (``//``) when the file is saved, else absolute."""
    if bpy.data.filepath:
        try:
            return bpy.path.relpath(p)
        except ValueError:
            return p
    return p


def _f32(x):
    return float(np.float32(x))


def _short(x):
    """Shortest decimal that reads back to the same single-precision value (clean JSON)."""
    return float(np.format_float_positional(np.float32(x), unique=True, trim='-'))


def _keep(exact, current):
    """``exact`` (a double from an imported file) while the single-precision property still equals it."""
    if exact is not None and _f32(exact) == _f32(current):
        return float(exact)
    return _short(current)


def _extra(obj):
    try:
        return json.loads(obj.extra) if obj.extra else {}
    except ValueError:
        return {}


def ensure_landmarks(view, vocabulary=LANDMARKS):
    """Give ``view.landmarks`` one entry per vocabulary name, in vocabulary order (idempotent)."""
    have = [lm.name for lm in view.landmarks]
    if have[:len(vocabulary)] == list(vocabulary):
        return
    for name in vocabulary:
        if name not in have:
            view.landmarks.add().name = name
    for i, name in enumerate(vocabulary):
        j = [lm.name for lm in view.landmarks].index(name)
        if j != i:
            view.landmarks.move(j, i)


def landmark_names(view):
    return [lm.name for lm in view.landmarks]


def find_view(scene, name):
    """(index, view) of the view called ``name`` or a MocapError listing the views."""
    st = _state(scene)
    for i, v in enumerate(st.views):
        if v.name == name:
            return i, v
    known = ", ".join(v.name for v in st.views) or "none"
    raise MocapError(f"no view named {name!r} (views: {known})")


def require_camera(view):
    """The view's camera object, or a MocapError saying the view has none."""
    cam = view.camera
    if cam is None or cam.type != 'CAMERA' or cam.name not in bpy.data.objects:
        raise MocapError(f"view {view.name} has no camera object; add the view again from its photo "
                         f"or pick a camera in the Views panel")
    return cam


def view_size(view):
    """(w, h) of the view's photo (MocapError if unknown)."""
    if view.width > 0 and view.height > 0:
        return view.width, view.height
    raise MocapError(f"view {view.name}: photo size unknown; set its photo")


def load_image(path):
    """Load (or reuse) a Blender image for ``path``; MocapError if missing or unreadable.

    Returns
    -------
    (bpy.types.Image, (w, h))
    """
    ap = _abspath(path)
    if not ap or not os.path.isfile(ap):
        raise MocapError(f"image file not found: {path}")
    size = jobs.image_size(ap)
    if size is None:
        raise MocapError(f"cannot read image file {path}")
    img = bpy.data.images.load(ap, check_existing=True)
    img.filepath = _stored_path(ap)
    return img, size


def set_background(cam_obj, image):
    """Show ``image`` as the camera's only mocap background image (stretched to the frame)."""
    data = cam_obj.data
    bg = None
    for b in data.background_images:
        if b.source == 'IMAGE':
            bg = b
            break
    if bg is None:
        bg = data.background_images.new()
    bg.source = 'IMAGE'
    bg.image = image
    bg.frame_method = 'STRETCH'
    bg.alpha = 1.0
    bg.display_depth = 'BACK'
    data.show_background_images = True


def _view_K(view, size):
    w, _ = size
    if view.focal_mode == 'PX':
        f = view.focal_px
    elif view.focal_mode == 'MM':
        f = view.focal_mm / view.sensor_width_mm * w
    else:
        f = 50.0 / 36.0 * w
    pp = tuple(view.principal_point) if view.use_principal_point else None
    return make_K(f, size, pp)


def update_view_camera(scene, view, camera=None, keep_pose=True):
    """Create or update the view's camera object from its photo size and focal settings.

    ``camera`` (engine Camera) gives the full camera; otherwise intrinsics follow the view's focal
    settings and an existing camera keeps its pose (a new one stands 5 m in front of the origin).
    """
    size = view_size(view)
    obj = view.camera
    if camera is None:
        K = _view_K(view, size)
        if obj is not None and keep_pose:
            cur = cameras.camera_from_blender(obj, size=size)
            R, t = cur.R, cur.t
        else:
            R, t = look_at(DEFAULT_CAMERA_CENTER, DEFAULT_CAMERA_TARGET)
        camera = Camera(K=K, R=R, t=t, size=size, dist=np.asarray(view.dist, float), name=view.name)
    else:
        camera = camera.copy(size=size, name=view.name)
    obj = cameras.camera_to_blender(camera, name=view.name, collection=mocap_collection(scene), obj=obj,
                                    scene=scene)
    obj["mocap_view"] = view.name
    view.camera = obj
    return obj


# ---------------------------------------------------------------------- views
def add_view(scene, image_path, name="", focal_mode='ESTIMATE', focal_mm=None, sensor_width_mm=None,
             focal_px=None, principal_point=None, mask_path="", camera=None):
    """Add a view from a photo.

    Parameters
    ----------
    scene : bpy.types.Scene
    image_path : str, the photo (``//`` relative paths allowed).
    name : str, view name (default the file stem; must be unique).
    focal_mode : 'ESTIMATE' | 'MM' | 'PX' with ``focal_mm`` + ``sensor_width_mm`` or ``focal_px``.
    principal_point : (cx, cy) OpenCV pixels, optional.
    mask_path : str, optional silhouette mask (same size as the photo).
    camera : engine Camera, optional: a given camera (``camera_given`` is set).

    Returns
    -------
    MOCAP_PG_view (the new view, made active).
    """
    st = _state(scene)
    ap = _abspath(image_path)
    if not ap or not os.path.isfile(ap):
        raise MocapError(f"image file not found: {image_path}")
    size = jobs.image_size(ap)
    if size is None:
        raise MocapError(f"cannot read image file {image_path}")
    name = name or os.path.splitext(os.path.basename(ap))[0]
    if any(v.name == name for v in st.views):
        raise MocapError(f"a view named {name!r} already exists; choose another name")
    if mask_path:
        mp = _abspath(mask_path)
        if not os.path.isfile(mp):
            raise MocapError(f"view {name}: mask file not found: {mask_path}")
        ms = jobs.image_size(mp)
        if ms != size:
            raise MocapError(f"view {name}: mask is {ms} but the photo is {size[0]}x{size[1]}")
    if focal_mode == 'PX' and not (focal_px and focal_px > 0):
        raise MocapError(f"view {name}: focal length in px must be > 0")
    if focal_mode == 'MM' and not (focal_mm and focal_mm > 0 and sensor_width_mm and sensor_width_mm > 0):
        raise MocapError(f"view {name}: focal length and sensor width in mm must be > 0")
    image, _ = load_image(ap)

    view = st.views.add()
    view.name = name
    view.image_path = _stored_path(ap)
    view.mask_path = _stored_path(_abspath(mask_path)) if mask_path else ""
    view.width, view.height = size
    view.focal_mode = focal_mode
    if focal_px:
        view.focal_px = focal_px
    if focal_mm:
        view.focal_mm = focal_mm
    if sensor_width_mm:
        view.sensor_width_mm = sensor_width_mm
    if principal_point is not None:
        view.use_principal_point = True
        view.principal_point = principal_point
    ensure_landmarks(view)
    view.camera_given = camera is not None
    obj = update_view_camera(scene, view, camera=camera, keep_pose=False)
    set_background(obj, image)
    st.active_view_index = len(st.views) - 1
    return view


def activate_view(scene, view):
    """Make the view's camera the scene camera and switch the render resolution to its photo."""
    obj = require_camera(view)
    cameras.use_view_resolution(scene, obj, make_active=True)
    st = _state(scene)
    st.active_view_index = list(st.views).index(view)


def rename_view(scene, old, new):
    """Rename a view (and its camera object where the name is free)."""
    _, view = find_view(scene, old)
    new = new.strip()
    if not new:
        raise MocapError("a view name must not be empty")
    if new != old and any(v.name == new for v in _state(scene).views):
        raise MocapError(f"a view named {new!r} already exists")
    view.name = new
    if view.camera is not None:
        view.camera["mocap_view"] = new
        if new not in bpy.data.objects:
            view.camera.name = new
    return view


def remove_view(scene, name, delete_camera=True):
    """Remove a view; its camera object too (if nothing else uses it)."""
    i, view = find_view(scene, name)
    st = _state(scene)
    obj = view.camera
    st.views.remove(i)
    if delete_camera and obj is not None and obj.users <= 2:
        data = obj.data
        bpy.data.objects.remove(obj)
        if data is not None and data.users == 0:
            bpy.data.cameras.remove(data)
    st.active_view_index = min(st.active_view_index, len(st.views) - 1)


def move_view(scene, name, direction):
    """Move a view up (-1) or down (+1) in the list."""
    i, _ = find_view(scene, name)
    st = _state(scene)
    j = i + int(direction)
    if not 0 <= j < len(st.views):
        return i
    st.views.move(i, j)
    if st.active_view_index == i:
        st.active_view_index = j
    return j


def attach_video(scene, name, filepath="", frames="", time_offset_s=0.0, fps=0.0, scale=0.0):
    """Attach a movie (as a Movie Clip) or a numbered frames pattern to a view, for tracking."""
    _, view = find_view(scene, name)
    if bool(filepath) == bool(frames):
        raise MocapError(f"view {name}: give a video file or a frames pattern (one of them)")
    if filepath:
        ap = _abspath(filepath)
        if not os.path.isfile(ap):
            raise MocapError(f"view {name}: video file not found: {filepath}")
        clip = bpy.data.movieclips.load(ap, check_existing=True)
        if clip.size[0] == 0 or clip.size[1] == 0:
            bpy.data.movieclips.remove(clip)
            raise MocapError(f"view {name}: cannot read {filepath} as a video")
        if view.width and view.height:
            a_v, a_p = clip.size[0] / clip.size[1], view.width / view.height
            if abs(a_v - a_p) > 0.01 * a_p:
                raise MocapError(f"view {name}: video {clip.size[0]}x{clip.size[1]} does not have the photo's "
                                 f"aspect ratio ({view.width}x{view.height}); a view's video must be a uniform "
                                 f"scale of its photo")
        clip.filepath = _stored_path(ap)
        view.clip = clip
        view.frames_path = ""
    else:
        try:
            frames % 1
        except (TypeError, ValueError):
            raise MocapError(f"view {name}: {frames!r} is not a frame pattern (e.g. //cam1/frame_%04d.png)") from None
        view.frames_path = frames
        view.clip = None
    view.time_offset_s = time_offset_s
    view.video_fps = fps
    view.video_scale = scale
    return view


# ---------------------------------------------------------------------- landmarks
def _landmark(view, name):
    for lm in view.landmarks:
        if lm.name == name:
            return lm
    raise MocapError(f"unknown landmark name {name!r} (known: {', '.join(landmark_names(view) or LANDMARKS)})")


def set_landmark(view, name, pixel, state='PLACED'):
    """Store a landmark's pixel in a view (OpenCV photo pixels), validated.

    Raises MocapError for an unknown name, a non-finite pixel or one outside the photo.
    """
    lm = _landmark(view, name)
    x, y = (float(pixel[0]), float(pixel[1]))
    if not (math.isfinite(x) and math.isfinite(y)):
        raise MocapError(f"view {view.name}: landmark {name}: pixel ({x}, {y}) is not a number")
    size = view_size(view)
    if not inside_image((x, y), size):
        raise MocapError(f"view {view.name}: landmark {name}: pixel ({x:.1f}, {y:.1f}) is outside the "
                         f"{size[0]}x{size[1]} photo")
    lm.x, lm.y = x, y
    lm.state = state
    return lm


def clear_landmark(view, name):
    lm = _landmark(view, name)
    lm.state = 'MISSING'
    lm.error_px = -1.0
    return lm


def next_missing(view, start):
    """Index of the next MISSING landmark after ``start`` (wrapping), or ``start`` if none."""
    n = len(view.landmarks)
    for k in range(1, n + 1):
        i = (start + k) % n
        if view.landmarks[i].state == 'MISSING':
            return i
    return start


def placed(view, states=('PLACED',)):
    """(names, (N, 2) float64 pixels) of the view's landmarks in ``states``."""
    lms = [lm for lm in view.landmarks if lm.state in states]
    return [lm.name for lm in lms], np.array([(lm.x, lm.y) for lm in lms], dtype=np.float64).reshape(-1, 2)


def points3d(scene):
    """dict landmark name -> (3,) float64 world point from ``Scene.mocap.points3d``."""
    return {p.name: np.array(p.co, dtype=np.float64) for p in _state(scene).points3d}


def set_points3d(scene, points, errors=None):
    """Replace ``Scene.mocap.points3d`` (``points``: dict name -> (3,) metres; ``errors``: name -> px).

    The build operator calls this after calibration + reconstruction.
    """
    st = _state(scene)
    st.points3d.clear()
    for name, X in points.items():
        p = st.points3d.add()
        p.name = name
        p.co = [float(c) for c in X]
        p.error_px = float(errors.get(name, -1.0)) if errors else -1.0


def predict_missing(scene, min_calibrated=2):
    """Project reconstructed 3D landmarks into calibrated views where they are missing.

    Landmarks already PREDICTED are updated; PLACED ones keep their pixel but get ``error_px``.

    Returns
    -------
    dict view name -> number of landmarks predicted.
    """
    st = _state(scene)
    cal = [v for v in st.views if v.calibrated]
    for v in cal:
        require_camera(v)
    if len(cal) < min_calibrated:
        raise MocapError(f"{len(cal)} view(s) calibrated; predicting landmarks needs at least {min_calibrated} "
                         f"(run Build model first)")
    pts = points3d(scene)
    if not pts:
        raise MocapError("no reconstructed 3D landmarks yet; run Build model first")
    plans = []
    for v in cal:  # compute everything first, then write
        cam = cameras.camera_from_blender(v.camera, size=view_size(v))
        names = [n for n in landmark_names(v) if n in pts]
        if not names:
            continue
        uv, z = cam.project(np.array([pts[n] for n in names]), with_depth=True, distort=True)
        plans.append((v, names, uv, z, cam.size))
    out = {}
    for v, names, uv, z, size in plans:
        k = 0
        for n, p, d in zip(names, uv, z):
            lm = _landmark(v, n)
            ok = d > 0 and np.all(np.isfinite(p)) and inside_image(p, size)
            if lm.state == 'PLACED':
                lm.error_px = float(np.hypot(*(p - (lm.x, lm.y)))) if ok else -1.0
            elif ok:
                lm.x, lm.y = float(p[0]), float(p[1])
                lm.state = 'PREDICTED'
                lm.error_px = -1.0
                k += 1
        out[v.name] = k
    return out


def import_clip_tracks(view, clip=None, frame=None):
    """Landmarks from a Movie Clip's tracks whose names are landmark names.

    Parameters
    ----------
    view : MOCAP_PG_view (photo size must be known).
    clip : bpy.types.MovieClip (default ``view.clip``).
    frame : int, clip frame to read the markers at (default the clip's start frame).

    Returns
    -------
    (imported names, skipped track names)
    """
    clip = clip or view.clip
    if clip is None:
        raise MocapError(f"view {view.name} has no video clip; attach one or pick a clip")
    size = view_size(view)
    frame = clip.frame_start if frame is None else int(frame)
    vocab = set(landmark_names(view))
    todo, skipped = [], []
    for tr in clip.tracking.tracks:
        if tr.name not in vocab:
            skipped.append(tr.name)
            continue
        m = tr.markers.find_frame(frame, exact=True)
        if m is None or m.mute:
            skipped.append(tr.name)
            continue
        px = clip_marker_to_pixel(tuple(m.co), tuple(clip.size), size)
        if not inside_image(px, size):
            skipped.append(tr.name)
            continue
        todo.append((tr.name, px))
    if not todo:
        raise MocapError(f"clip {clip.name}: no track named like a landmark has a marker at frame {frame} "
                         f"(tracks: {', '.join(t.name for t in clip.tracking.tracks) or 'none'})")
    for name, px in todo:
        set_landmark(view, name, px)
    return [n for n, _ in todo], skipped


def camera_frame_in_region(scene, cam_obj, region, rv3d):
    """(x_left, y_bottom, x_right, y_top) of ``cam_obj``'s frame in ``region`` (region pixels, +y up)."""
    from bpy_extras.view3d_utils import location_3d_to_region_2d
    from ..viewcoords import frame_from_corners

    corners = [cam_obj.matrix_world @ c for c in cam_obj.data.view_frame(scene=scene)]
    pts = [location_3d_to_region_2d(region, rv3d, c) for c in corners]
    if any(p is None for p in pts):
        return None
    return frame_from_corners([(p.x, p.y) for p in pts])


# ---------------------------------------------------------------------- capture.json exchange
def scene_to_capture(scene) -> jobs.Capture:
    """The scene's views and landmarks as a :class:`mocap_addon.jobs.Capture` (absolute paths).

    Exported landmarks are the PLACED ones (predictions are suggestions, not data); the camera is
    exported only for views whose camera was given (``camera_given``).
    """
    st = _state(scene)
    views = []
    for v in st.views:
        ex = _extra(v)
        cv = jobs.CaptureView(name=v.name, image=_abspath(v.image_path),
                              mask=_abspath(v.mask_path) or None, size=(v.width, v.height))
        if v.focal_mode == 'PX':
            cv.focal_px = _keep(ex.get("focal_px"), v.focal_px)
        elif v.focal_mode == 'MM':
            cv.focal_mm = _keep(ex.get("focal_mm"), v.focal_mm)
            cv.sensor_width_mm = _keep(ex.get("sensor_width_mm"), v.sensor_width_mm)
        if v.use_principal_point:
            pp = ex.get("principal_point") or [None, None]
            cv.principal_point = (_keep(pp[0], v.principal_point[0]), _keep(pp[1], v.principal_point[1]))
        exd = ex.get("dist")
        if exd is not None:
            vals = [_keep(e, c) for e, c in zip(exd, v.dist)]
            if len(exd) == 4 and v.dist[4] != 0:
                vals.append(_short(v.dist[4]))
            cv.dist = vals
        elif any(v.dist):
            cv.dist = [_short(c) for c in v.dist]
        exl = ex.get("landmarks", {})
        for lm in v.landmarks:
            if lm.state != 'PLACED':
                continue
            e = exl.get(lm.name) or (None, None)
            cv.landmarks[lm.name] = (_keep(e[0], lm.x), _keep(e[1], lm.y))
        if v.camera_given:
            require_camera(v)
            cv.camera = _given_camera(v, ex.get("camera"))
        views.append(cv)
    sx = _extra(st)
    cap = jobs.Capture(views=views, model_landmarks=dict(sx.get("model_landmarks", {})))
    if st.subject_height_m > 0:
        cap.subject_height_m = _keep(sx.get("subject_height_m"), st.subject_height_m)
    cap.rig = st.armature.name if st.armature is not None else sx.get("rig")
    cap.mesh = st.mesh.name if st.mesh is not None else sx.get("mesh")
    return cap


def _given_camera(view, exact):
    cam = cameras.camera_from_blender(view.camera, size=view_size(view))
    if exact is not None:
        spec = jobs.CameraSpec(K=np.array(exact["K"], float), R=np.array(exact["R"], float),
                               t=np.array(exact["t"], float),
                               dist=np.array(exact["dist"], float) if "dist" in exact else None)
        if (np.allclose(spec.K, cam.K, atol=1e-3) and np.allclose(spec.R, cam.R, atol=1e-5)
                and np.allclose(spec.t, cam.t, atol=1e-5)):
            return spec
    return jobs.CameraSpec(K=cam.K, R=cam.R, t=cam.t, dist=cam.dist if np.any(cam.dist) else None)


def capture_to_scene(scene, capture: jobs.Capture):
    """Add (or update, matched by name) the capture's views and landmarks in the scene.

    Returns
    -------
    list of the view names imported.
    """
    st = _state(scene)
    for cv in capture.views:  # validate before changing anything
        if not os.path.isfile(cv.image):
            raise MocapError(f"view {cv.name}: image file not found: {cv.image}")
    for cv in capture.views:
        focal_mode = 'PX' if cv.focal_px else ('MM' if cv.focal_mm else 'ESTIMATE')
        cam = None
        if cv.camera is not None:
            size = cv.size or jobs.image_size(cv.image)
            cam = cv.camera.to_camera(size, name=cv.name)
        existing = next((v for v in st.views if v.name == cv.name), None)
        if existing is None:
            view = add_view(scene, cv.image, name=cv.name, focal_mode=focal_mode, focal_mm=cv.focal_mm,
                            sensor_width_mm=cv.sensor_width_mm, focal_px=cv.focal_px,
                            principal_point=cv.principal_point, mask_path=cv.mask or "", camera=cam)
        else:
            view = existing
            image, size = load_image(cv.image)
            view.image_path = _stored_path(cv.image)
            view.width, view.height = size
            view.mask_path = _stored_path(cv.mask) if cv.mask else ""
            view.focal_mode = focal_mode
            for k in ("focal_px", "focal_mm", "sensor_width_mm"):
                if getattr(cv, k):
                    setattr(view, k, getattr(cv, k))
            view.use_principal_point = cv.principal_point is not None
            if cv.principal_point is not None:
                view.principal_point = cv.principal_point
            view.camera_given = cam is not None
            ensure_landmarks(view)
            set_background(update_view_camera(scene, view, camera=cam), image)
        view.dist = list(cv.dist or [0.0] * 5) + [0.0] * (5 - len(cv.dist or [0.0] * 5))
        if cam is not None and cv.dist:
            view.camera["mocap_dist"] = [float(x) for x in view.dist]
        for lm in view.landmarks:
            lm.state, lm.error_px = 'MISSING', -1.0
        for name, xy in cv.landmarks.items():
            set_landmark(view, name, xy)
        ex = {"landmarks": {n: [float(a), float(b)] for n, (a, b) in cv.landmarks.items()}}
        ex.update(jobs.intrinsics_to_dict(cv))
        if cv.camera is not None:
            ex["camera"] = cv.camera.to_dict()
        view.extra = json.dumps(ex)
    sx = _extra(st)
    if capture.model_landmarks:
        sx["model_landmarks"] = dict(capture.model_landmarks)
        if st.mesh is not None:
            merge_mesh_landmarks(st.mesh, capture.model_landmarks)
    if capture.subject_height_m is not None:
        st.subject_height_m = capture.subject_height_m
        sx["subject_height_m"] = capture.subject_height_m
    for k, ptr in (("rig", "armature"), ("mesh", "mesh")):
        name = getattr(capture, k)
        if name is not None:
            sx[k] = name
            obj = bpy.data.objects.get(name)
            if obj is not None and obj.type == ('ARMATURE' if k == "rig" else 'MESH'):
                setattr(st, ptr, obj)
    st.extra = json.dumps(sx)
    return [cv.name for cv in capture.views]


def mesh_landmarks(mesh_obj):
    """dict landmark name -> vertex index from the mesh's ``mocap_landmarks`` custom property."""
    raw = mesh_obj.get("mocap_landmarks")
    if raw is None:
        return {}
    if isinstance(raw, str):
        try:
            return {k: int(v) for k, v in json.loads(raw).items()}
        except ValueError:
            return {}
    return {k: int(v) for k, v in raw.items()}


def merge_mesh_landmarks(mesh_obj, mapping):
    """Set landmark vertices on the mesh (``mocap_landmarks`` JSON), validating the indices."""
    n = len(mesh_obj.data.vertices)
    for name, idx in mapping.items():
        if name not in LANDMARKS:
            raise MocapError(f"unknown landmark name {name!r}")
        if not 0 <= int(idx) < n:
            raise MocapError(f"landmark {name}: vertex {idx} does not exist on mesh {mesh_obj.name} ({n} vertices)")
    cur = mesh_landmarks(mesh_obj)
    cur.update({k: int(v) for k, v in mapping.items()})
    mesh_obj["mocap_landmarks"] = json.dumps(cur)
    return cur


def record_model_landmark(scene, name, index):
    """Remember an explicit vertex assignment so capture export writes it as ``model_landmarks``."""
    st = _state(scene)
    sx = _extra(st)
    sx.setdefault("model_landmarks", {})[name] = int(index)
    st.extra = json.dumps(sx)


def import_capture(scene, path):
    """Load and validate ``capture.json`` and put it in the scene; returns the view names."""
    return capture_to_scene(scene, jobs.load_capture(_abspath(path)))


def export_capture(scene, path):
    """Write the scene's views and landmarks as ``capture.json`` (paths relative to it)."""
    cap = scene_to_capture(scene)
    if not cap.views:
        raise MocapError("no views to export; add a view first")
    jobs.write_capture(_abspath(path), cap)
    return cap


# ---------------------------------------------------------------------- calibration results
def store_calibration(scene, cams, points=None, view_errors=None, landmark_errors=None, focal_estimated=False):
    """Write a calibration back to the scene (the build operator and the batch CLI share this).

    Parameters
    ----------
    cams : dict view name -> engine Camera (solved); each view's camera object is updated in place
        (``mocap_view`` / ``mocap_size`` kept) and the view marked ``calibrated``.
    points : dict landmark name -> (3,) world metres -> ``Scene.mocap.points3d``.
    view_errors : dict view name -> mean reprojection error (px) -> ``view.reprojection_error_px``;
        their mean -> ``Scene.mocap.calibration_error_px``.
    landmark_errors : dict view name -> {landmark: px} -> ``landmark.error_px``.
    focal_estimated : bool -> ``Scene.mocap.focal_estimated``.
    """
    st = _state(scene)
    targets = [(find_view(scene, name)[1], cam) for name, cam in cams.items()]  # validate names first
    for view, cam in targets:
        obj = update_view_camera(scene, view, camera=cam)
        if np.any(cam.dist):
            obj["mocap_dist"] = [float(x) for x in cam.dist]
        view.calibrated = True
    view_errors = view_errors or {}
    for v in st.views:
        if v.name in view_errors:
            v.reprojection_error_px = float(view_errors[v.name])
        for lm in v.landmarks:
            e = (landmark_errors or {}).get(v.name, {}).get(lm.name)
            if e is not None:
                lm.error_px = float(e)
    errs = [float(e) for e in view_errors.values()]
    st.calibration_error_px = float(np.mean(errs)) if errs else -1.0
    st.focal_estimated = bool(focal_estimated)
    if points is not None:
        set_points3d(scene, points)
