"""Job files: ``capture.json`` (model building) and ``take.json`` (tracking), ARCHITECTURE.md section 6.

Parse, validate and write the batch contract. Every problem raises :class:`~.errors.MocapError` with a
message naming the file, the key and the problem, e.g.::

    capture.json: views[2].landmarks.elbow_x: unknown landmark name (known: head_top, nose_tip, ...)

and ``err.where == "capture.json:views[2].landmarks.elbow_x"``.

Paths inside a job file are relative to the job file; after loading every path is absolute.
:func:`write_capture` / :func:`write_take` write them relative to the new file again, so
``load -> write -> load`` gives identical dataclasses and ``write -> load -> write`` identical text.

Public API
----------
``load_capture(path, vocabulary=LANDMARKS, check_files=True) -> Capture``
``load_take(path, vocabulary=LANDMARKS, check_files=True, probe_video=True) -> Take``
``write_capture(path, capture)`` / ``write_take(path, take)``
``capture_from_dict(d, base_dir, source)`` / ``capture_to_dict(capture, base_dir)`` (same for take)
``Take.require_views(names)`` (view names that match no camera -> MocapError)
``TakeView.source_frame(frame, take_fps)`` (scene frame -> video index / frame-file number)
``image_size(path)`` (cheap PNG/JPEG header read)
"""
from __future__ import annotations

import glob
import json
import math
import os
import struct
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .camera import Camera, make_K
from .errors import MocapError
from .rig import LANDMARKS, ROLES

CAPTURE_FORMAT = "markerless-mocap/capture@1"
TAKE_FORMAT = "markerless-mocap/take@1"

TRACK_GROUPS = {
    "arm_l": ("upper_arm_l", "forearm_l", "hand_l"),
    "arm_r": ("upper_arm_r", "forearm_r", "hand_r"),
    "leg_l": ("thigh_l", "shin_l", "foot_l"),
    "leg_r": ("thigh_r", "shin_r", "foot_r"),
    "spine": ("spine",),
    "root": ("root",),
}
"""Names allowed in a take's ``"track"`` list -> the bone roles they move (ARCHITECTURE.md section 5)."""

INITIAL_POSES = ("prepose", "scene")


# ---------------------------------------------------------------------- dataclasses
@dataclass
class CameraSpec:
    """An inline camera of a job file (``"camera": {"K", "R", "t", "dist"}``), OpenCV convention.

    Attributes
    ----------
    K : (3, 3) float64 intrinsics, pixels.  R : (3, 3) float64 world -> camera.
    t : (3,) float64 metres.  dist : (5,) float64 or None (``[k1, k2, p1, p2, k3]``).
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    dist: Optional[np.ndarray] = None

    def to_camera(self, size, name="") -> Camera:
        """A :class:`~.camera.Camera` for an image of ``size = (w, h)`` pixels."""
        return Camera(K=self.K, R=self.R, t=self.t, size=tuple(size), dist=self.dist, name=name)

    def to_dict(self) -> dict:
        d = {"K": self.K.tolist(), "R": self.R.tolist(), "t": self.t.tolist()}
        if self.dist is not None:
            d["dist"] = self.dist.tolist()
        return d

    def __eq__(self, other):
        if not isinstance(other, CameraSpec):
            return NotImplemented
        same_dist = (self.dist is None and other.dist is None) or (
            self.dist is not None and other.dist is not None and np.array_equal(self.dist, other.dist))
        return (np.array_equal(self.K, other.K) and np.array_equal(self.R, other.R)
                and np.array_equal(self.t, other.t) and same_dist)


@dataclass
class CaptureView:
    """One still of a capture.

    Attributes
    ----------
    name : str, unique within the capture.
    image : str, absolute path of the photo.
    mask : str or None, absolute path of the mask (white = subject).
    focal_px : float or None.  focal_mm, sensor_width_mm : float or None (both or neither).
    principal_point : (cx, cy) floats or None, OpenCV pixels.
    dist : list of 5 floats or None.
    landmarks : dict name -> (x, y) floats, OpenCV pixels (centre of top-left pixel = (0, 0)).
    camera : CameraSpec or None (fixes or initialises the camera).
    size : (w, h) ints or None, read from the image header; not serialised.
    """

    name: str
    image: str
    mask: Optional[str] = None
    focal_px: Optional[float] = None
    focal_mm: Optional[float] = None
    sensor_width_mm: Optional[float] = None
    principal_point: Optional[tuple] = None
    dist: Optional[list] = None
    landmarks: dict = field(default_factory=dict)
    camera: Optional[CameraSpec] = None
    size: Optional[tuple] = field(default=None, compare=False)

    def focal_pixels(self) -> Optional[float]:
        """Focal length in pixels from ``focal_px`` or ``focal_mm / sensor_width_mm * width``; None if absent."""
        if self.focal_px is not None:
            return float(self.focal_px)
        if self.focal_mm is not None and self.size is not None:
            return float(self.focal_mm) / float(self.sensor_width_mm) * self.size[0]
        return None

    def landmark_arrays(self, order=None):
        """``(names list[str], pixels (N, 2) float64)`` in vocabulary order (or ``order``)."""
        names = [n for n in (order or LANDMARKS) if n in self.landmarks]
        names += [n for n in self.landmarks if n not in names]
        px = np.array([self.landmarks[n] for n in names], dtype=np.float64).reshape(-1, 2)
        return names, px

    def initial_K(self) -> Optional[np.ndarray]:
        """(3, 3) intrinsics from the given focal length / principal point, or None without a focal."""
        f = self.focal_pixels()
        if f is None or self.size is None:
            return None
        return make_K(f, self.size, self.principal_point)


@dataclass
class Capture:
    """A parsed ``capture.json``.  ``path`` is the absolute job-file path (None if built in memory)."""

    views: list
    model_landmarks: dict = field(default_factory=dict)
    subject_height_m: Optional[float] = None
    rig: Optional[str] = None
    mesh: Optional[str] = None
    path: Optional[str] = field(default=None, compare=False)

    def view(self, name) -> CaptureView:
        for v in self.views:
            if v.name == name:
                return v
        raise MocapError(f"{_fname(self.path)}: views: no view named {name!r}")

    @property
    def view_names(self):
        return [v.name for v in self.views]


@dataclass
class TakeView:
    """One video of a take.

    Attributes
    ----------
    name : str, refers to a calibrated view (camera with ``mocap_view``) unless ``camera`` is given.
    video : str or None, absolute path of a movie file.
    frames : str or None, absolute printf pattern of numbered images (``.../frame_%04d.png``).
    time_offset_s : float, this video's clock minus the take's.
    fps : float or None (default: the take's / scene's fps).
    scale : float or None, video pixels per still pixel (uniform downscale).
    landmarks : dict name -> (x, y) on the frame at ``frame_start``, video pixels.
    camera : CameraSpec or None.
    n_frames : int or None, frames found when the file was probed; not serialised.
    """

    name: str
    video: Optional[str] = None
    frames: Optional[str] = None
    time_offset_s: Optional[float] = None
    fps: Optional[float] = None
    scale: Optional[float] = None
    landmarks: dict = field(default_factory=dict)
    camera: Optional[CameraSpec] = None
    n_frames: Optional[int] = field(default=None, compare=False)

    def source_frame(self, frame, take_fps) -> int:
        """Index of the source image for scene ``frame`` (Blender frame numbers, frame 1 = time 0).

        Take time ``t = (frame - 1) / take_fps``; this video's time ``t + time_offset_s``; its
        0-based frame ``round(tv * fps)``.  For a movie the return value is that 0-based index, for
        a ``frames`` pattern the 1-based file number (so with no offset frame ``f`` reads file ``f``).
        """
        fps = self.fps or take_fps
        tv = (frame - 1) / float(take_fps) + (self.time_offset_s or 0.0)
        idx = int(round(tv * fps))
        return idx if self.video else idx + 1

    def frame_path(self, frame, take_fps) -> str:
        """Image path for scene ``frame`` (``frames`` views only)."""
        if not self.frames:
            raise MocapError(f"view {self.name} has a video, not a frames pattern")
        return self.frames % self.source_frame(frame, take_fps)


@dataclass
class Take:
    """A parsed ``take.json``.

    ``bones``: role -> list of bone names (a single name in the file becomes a one-element list and
    is written back as a string).  ``limits``: joint -> {axis: (lo_deg, hi_deg)} (optional DOF limits
    block, interpreted by the tracker).  ``fixed``: joints held at their start pose.  ``tracking``: tracker
    options (``mocap_addon.tracker.TrackOptions.from_dict`` keys but ``arms`` and ``dofs``, which the
    take's ``track``, ``limits`` and ``fixed`` give), e.g. ``{"edges": 0.5, "edge_visibility": true}``;
    the CLI's flags override them.
    """

    views: list
    frame_start: int
    frame_end: int
    track: list = field(default_factory=lambda: ["arm_l", "arm_r"])
    bones: dict = field(default_factory=dict)
    rig: Optional[str] = None
    initial_pose: str = "prepose"
    fps: Optional[float] = None
    limits: dict = field(default_factory=dict)
    fixed: list = field(default_factory=list)
    tracking: dict = field(default_factory=dict)
    path: Optional[str] = field(default=None, compare=False)

    @property
    def n_frames(self) -> int:
        return self.frame_end - self.frame_start + 1

    @property
    def view_names(self):
        return [v.name for v in self.views]

    def roles(self) -> list:
        """Bone roles moved by the ``track`` groups, in order."""
        out = []
        for g in self.track:
            out += [r for r in TRACK_GROUPS[g] if r not in out]
        return out

    def require_views(self, available):
        """Raise MocapError for a view that has no inline camera and matches no name in ``available``."""
        available = list(available)
        for i, v in enumerate(self.views):
            if v.camera is None and v.name not in available:
                known = ", ".join(available) or "none"
                raise MocapError(f"{_fname(self.path)}: views[{i}].name: view {v.name!r} matches no calibrated "
                                 f"camera in the scene (cameras: {known}) and has no inline \"camera\"",
                                 where=f"{_fname(self.path)}:views[{i}].name")


# ---------------------------------------------------------------------- validation helpers
def _fname(path):
    return os.path.basename(path) if path else "<job>"


class _Ctx:
    """Error factory carrying the file name and base directory."""

    def __init__(self, source, base_dir):
        self.file = _fname(source)
        self.base = base_dir

    def err(self, key, problem):
        return MocapError(f"{self.file}: {key}: {problem}" if key else f"{self.file}: {problem}",
                          where=f"{self.file}:{key}" if key else self.file)

    def obj(self, d, key, required, optional):
        if not isinstance(d, dict):
            raise self.err(key, f"must be an object, got {_tname(d)}")
        for k in d:
            if k not in required and k not in optional:
                allowed = ", ".join(list(required) + list(optional))
                raise self.err(_join(key, k), f"unknown key (allowed here: {allowed})")
        for k in required:
            if k not in d:
                raise self.err(_join(key, k), "missing required key")
        return d

    def num(self, v, key, positive=False, finite=True):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(key, f"must be a number, got {_tname(v)}")
        if finite and not math.isfinite(v):
            raise self.err(key, f"must be finite, got {v}")
        if positive and not v > 0:
            raise self.err(key, f"must be > 0, got {v}")
        return float(v)

    def int_(self, v, key, minimum=None):
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            else:
                raise self.err(key, f"must be an integer, got {_tname(v)} {v!r}")
        if minimum is not None and v < minimum:
            raise self.err(key, f"must be >= {minimum}, got {v}")
        return int(v)

    def str_(self, v, key, nonempty=True):
        if not isinstance(v, str):
            raise self.err(key, f"must be a string, got {_tname(v)}")
        if nonempty and not v.strip():
            raise self.err(key, "must not be empty")
        return v

    def vec(self, v, key, n):
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.err(key, f"must be a list of {n} numbers, got {_short(v)}")
        return [self.num(x, f"{key}[{i}]") for i, x in enumerate(v)]

    def mat(self, v, key, rows, cols):
        if not isinstance(v, (list, tuple)) or len(v) != rows:
            raise self.err(key, f"must be a {rows}x{cols} list of lists, got {_short(v)}")
        return np.array([self.vec(r, f"{key}[{i}]", cols) for i, r in enumerate(v)], dtype=np.float64)

    def path(self, v, key, must_exist=True, what="file"):
        self.str_(v, key)
        p = os.path.normpath(os.path.join(self.base, os.path.expanduser(v)))
        if must_exist and not os.path.isfile(p):
            raise self.err(key, f"{what} not found: {v!r} (looked for {p})")
        return p


def _join(key, k):
    return f"{key}.{k}" if key else k


def _tname(v):
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean",
            type(None): "null"}.get(type(v), type(v).__name__)


def _short(v):
    s = json.dumps(v) if not isinstance(v, float) else repr(v)
    return s if len(s) < 60 else s[:57] + "..."


def _format(ctx, d, expected):
    if "format" not in d:
        raise ctx.err("format", f"missing required key (expected {expected!r})")
    if d["format"] != expected:
        raise ctx.err("format", f"is {d['format']!r}; expected {expected!r}")


def _landmarks(ctx, d, key, vocabulary, size=None):
    if not isinstance(d, dict):
        raise ctx.err(key, f"must be an object name -> [x, y], got {_tname(d)}")
    out = {}
    for name, xy in d.items():
        k = f"{key}.{name}"
        if name not in vocabulary:
            raise ctx.err(k, f"unknown landmark name (known: {', '.join(vocabulary)})")
        x, y = ctx.vec(xy, k, 2)
        if size is not None:
            w, h = size
            if not (-0.5 <= x <= w - 0.5 and -0.5 <= y <= h - 0.5):
                raise ctx.err(k, f"pixel ({x:g}, {y:g}) is outside the {w}x{h} image")
        out[name] = (x, y)
    return out


def _camera(ctx, d, key):
    ctx.obj(d, key, ("K", "R", "t"), ("dist",))
    K = ctx.mat(d["K"], f"{key}.K", 3, 3)
    R = ctx.mat(d["R"], f"{key}.R", 3, 3)
    if abs(np.linalg.det(R) - 1.0) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
        raise ctx.err(f"{key}.R", "is not a rotation matrix (R R^T != I or det != 1)")
    if not K[0, 0] > 0 or not K[1, 1] > 0:
        raise ctx.err(f"{key}.K", "focal lengths K[0][0] and K[1][1] must be > 0")
    t = np.array(ctx.vec(d["t"], f"{key}.t", 3))
    dist = None
    if "dist" in d:
        dist = np.array(_dist(ctx, d["dist"], f"{key}.dist"))
    return CameraSpec(K=K, R=R, t=t, dist=dist)


def _dist(ctx, v, key):
    if not isinstance(v, (list, tuple)) or not 4 <= len(v) <= 5:
        raise ctx.err(key, f"must be a list of 4 or 5 numbers [k1, k2, p1, p2(, k3)], got {_short(v)}")
    return [ctx.num(x, f"{key}[{i}]") for i, x in enumerate(v)]


def _unique_names(ctx, views):
    seen = {}
    for i, v in enumerate(views):
        if v.name in seen:
            raise ctx.err(f"views[{i}].name", f"duplicate view name {v.name!r} (also views[{seen[v.name]}])")
        seen[v.name] = i


def image_size(path):
    """(width, height) of a PNG or JPEG from its header (any other format through cv2); None if unreadable."""
    try:
        with open(path, "rb") as f:
            head = f.read(26)
            if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
                w, h = struct.unpack(">II", head[16:24])
                return int(w), int(h)
            if head[:2] == b"\xff\xd8":
                f.seek(2)
                while True:
                    b = f.read(1)
                    while b and b != b"\xff":
                        b = f.read(1)
                    while b == b"\xff":
                        b = f.read(1)
                    if not b:
                        break
                    marker = b[0]
                    if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                        continue
                    (seglen,) = struct.unpack(">H", f.read(2))
                    if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                        h, w = struct.unpack(">xHH", f.read(5))
                        return int(w), int(h)
                    f.seek(seglen - 2, 1)
    except (OSError, struct.error):
        return None
    try:
        import cv2
        img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    except Exception:  # noqa: BLE001 - cv2 missing or undecodable: treated as unreadable
        return None
    return None if img is None else (int(img.shape[1]), int(img.shape[0]))


# ---------------------------------------------------------------------- capture
_CAPTURE_TOP_REQ = ("format", "views")
_CAPTURE_TOP_OPT = ("model_landmarks", "subject_height_m", "rig", "mesh")
_CAPTURE_VIEW_REQ = ("name", "image")
_CAPTURE_VIEW_OPT = ("mask", "focal_px", "focal_mm", "sensor_width_mm", "principal_point", "dist", "landmarks",
                     "camera")


def capture_from_dict(d, base_dir=".", source=None, vocabulary=LANDMARKS, check_files=True) -> Capture:
    """Validate a capture document (already JSON-decoded) and resolve its paths against ``base_dir``."""
    ctx = _Ctx(source, base_dir)
    ctx.obj(d, "", _CAPTURE_TOP_REQ, _CAPTURE_TOP_OPT)
    _format(ctx, d, CAPTURE_FORMAT)
    if not isinstance(d["views"], list):
        raise ctx.err("views", f"must be a list of views, got {_tname(d['views'])}")
    if not d["views"]:
        raise ctx.err("views", "is empty; a capture needs at least one view (calibration needs two or more)")
    views = []
    for i, vd in enumerate(d["views"]):
        key = f"views[{i}]"
        ctx.obj(vd, key, _CAPTURE_VIEW_REQ, _CAPTURE_VIEW_OPT)
        name = ctx.str_(vd["name"], f"{key}.name")
        image = ctx.path(vd["image"], f"{key}.image", check_files, "image file")
        size = image_size(image) if check_files else None
        if check_files and size is None:
            raise ctx.err(f"{key}.image", f"cannot be read as an image: {vd['image']!r}")
        v = CaptureView(name=name, image=image, size=size)
        if "mask" in vd:
            v.mask = ctx.path(vd["mask"], f"{key}.mask", check_files, "mask file")
            if check_files:
                msize = image_size(v.mask)
                if msize is None:
                    raise ctx.err(f"{key}.mask", f"cannot be read as an image: {vd['mask']!r}")
                if msize != size:
                    raise ctx.err(f"{key}.mask", f"is {msize[0]}x{msize[1]} but the image is {size[0]}x{size[1]}")
        if "focal_px" in vd:
            if "focal_mm" in vd or "sensor_width_mm" in vd:
                raise ctx.err(f"{key}.focal_px", "give either focal_px or focal_mm + sensor_width_mm, not both")
            v.focal_px = ctx.num(vd["focal_px"], f"{key}.focal_px", positive=True)
        if ("focal_mm" in vd) != ("sensor_width_mm" in vd):
            have, miss = ("focal_mm", "sensor_width_mm") if "focal_mm" in vd else ("sensor_width_mm", "focal_mm")
            raise ctx.err(f"{key}.{miss}", f"missing: {have} needs {miss}")
        if "focal_mm" in vd:
            v.focal_mm = ctx.num(vd["focal_mm"], f"{key}.focal_mm", positive=True)
            v.sensor_width_mm = ctx.num(vd["sensor_width_mm"], f"{key}.sensor_width_mm", positive=True)
        if "principal_point" in vd:
            v.principal_point = tuple(ctx.vec(vd["principal_point"], f"{key}.principal_point", 2))
        if "dist" in vd:
            v.dist = _dist(ctx, vd["dist"], f"{key}.dist")
        if "landmarks" in vd:
            v.landmarks = _landmarks(ctx, vd["landmarks"], f"{key}.landmarks", vocabulary, size)
        if "camera" in vd:
            v.camera = _camera(ctx, vd["camera"], f"{key}.camera")
        views.append(v)
    _unique_names(ctx, views)
    cap = Capture(views=views, path=os.path.abspath(source) if source else None)
    if "model_landmarks" in d:
        ml = d["model_landmarks"]
        if not isinstance(ml, dict):
            raise ctx.err("model_landmarks", f"must be an object name -> vertex index, got {_tname(ml)}")
        for name, idx in ml.items():
            if name not in vocabulary:
                raise ctx.err(f"model_landmarks.{name}", f"unknown landmark name (known: {', '.join(vocabulary)})")
            cap.model_landmarks[name] = ctx.int_(idx, f"model_landmarks.{name}", minimum=0)
    if "subject_height_m" in d:
        h = ctx.num(d["subject_height_m"], "subject_height_m", positive=True)
        if not 0.3 <= h <= 3.0:
            raise ctx.err("subject_height_m", f"{h:g} m is not a human height (expected metres, 0.3-3.0)")
        cap.subject_height_m = h
    for k in ("rig", "mesh"):
        if k in d:
            setattr(cap, k, ctx.str_(d[k], k))
    return cap


def intrinsics_to_dict(v: CaptureView) -> dict:
    """The optional intrinsics keys of a capture view as JSON values (``focal_px``, ``focal_mm``,
    ``sensor_width_mm``, ``principal_point``, ``dist``), only those that are set, in documented order."""
    out = {}
    for k in ("focal_px", "focal_mm", "sensor_width_mm"):
        if getattr(v, k) is not None:
            out[k] = float(getattr(v, k))
    if v.principal_point is not None:
        out["principal_point"] = [float(x) for x in v.principal_point]
    if v.dist is not None:
        out["dist"] = [float(x) for x in v.dist]
    return out


def capture_to_dict(capture: Capture, base_dir=".") -> dict:
    """The JSON document of ``capture`` with paths relative to ``base_dir`` (keys in the documented order)."""
    views = []
    for v in capture.views:
        vd = {"name": v.name, "image": _rel(v.image, base_dir)}
        if v.mask is not None:
            vd["mask"] = _rel(v.mask, base_dir)
        vd.update(intrinsics_to_dict(v))
        if v.landmarks:
            vd["landmarks"] = {n: [float(xy[0]), float(xy[1])] for n, xy in v.landmarks.items()}
        if v.camera is not None:
            vd["camera"] = v.camera.to_dict()
        views.append(vd)
    d = {"format": CAPTURE_FORMAT, "views": views}
    if capture.model_landmarks:
        d["model_landmarks"] = {n: int(i) for n, i in capture.model_landmarks.items()}
    if capture.subject_height_m is not None:
        d["subject_height_m"] = float(capture.subject_height_m)
    for k in ("rig", "mesh"):
        if getattr(capture, k) is not None:
            d[k] = getattr(capture, k)
    return d


def load_capture(path, vocabulary=LANDMARKS, check_files=True) -> Capture:
    """Read and validate ``capture.json``.

    Parameters
    ----------
    path : str, the job file.
    vocabulary : sequence of allowed landmark names (default the 32 of ARCHITECTURE.md section 4).
    check_files : bool, require images/masks to exist and be readable; landmark pixels are then checked
        against the image size.

    Raises
    ------
    MocapError naming the file, the key and the problem.
    """
    return capture_from_dict(_read_json(path), os.path.dirname(os.path.abspath(path)), path, vocabulary,
                             check_files)


def write_capture(path, capture: Capture):
    """Write ``capture`` to ``path`` (temporary file + rename), paths relative to ``path``'s folder."""
    _write_json(path, capture_to_dict(capture, os.path.dirname(os.path.abspath(path))))


# ---------------------------------------------------------------------- take
_TAKE_TOP_REQ = ("format", "views", "frame_start", "frame_end")
_TAKE_TOP_OPT = ("track", "bones", "rig", "initial_pose", "fps", "limits", "fixed", "tracking")
_TAKE_VIEW_REQ = ("name",)
_TAKE_VIEW_OPT = ("video", "frames", "time_offset_s", "fps", "scale", "landmarks", "camera")


def _probe_video(ctx, path, key):
    try:
        import cv2
    except ImportError:  # pragma: no cover - cv2 is a declared dependency
        return None
    cap = cv2.VideoCapture(path)
    try:
        if not cap.isOpened():
            raise ctx.err(key, f"cannot be read as a video: {path}")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        ok, _ = cap.read()
        if not ok:
            raise ctx.err(key, f"video has zero readable frames: {path}")
        return n if n > 0 else None
    finally:
        cap.release()


def take_from_dict(d, base_dir=".", source=None, vocabulary=LANDMARKS, check_files=True, probe_video=True) -> Take:
    """Validate a take document (already JSON-decoded) and resolve its paths against ``base_dir``."""
    ctx = _Ctx(source, base_dir)
    ctx.obj(d, "", _TAKE_TOP_REQ, _TAKE_TOP_OPT)
    _format(ctx, d, TAKE_FORMAT)
    fs = ctx.int_(d["frame_start"], "frame_start")
    fe = ctx.int_(d["frame_end"], "frame_end")
    if fe < fs:
        raise ctx.err("frame_end", f"{fe} is before frame_start {fs} (zero frames to track)")
    take = Take(views=[], frame_start=fs, frame_end=fe, path=os.path.abspath(source) if source else None)
    if "fps" in d:
        take.fps = ctx.num(d["fps"], "fps", positive=True)
    if not isinstance(d["views"], list):
        raise ctx.err("views", f"must be a list of views, got {_tname(d['views'])}")
    if not d["views"]:
        raise ctx.err("views", "is empty; tracking needs at least one view")
    for i, vd in enumerate(d["views"]):
        key = f"views[{i}]"
        ctx.obj(vd, key, _TAKE_VIEW_REQ, _TAKE_VIEW_OPT)
        v = TakeView(name=ctx.str_(vd["name"], f"{key}.name"))
        if ("video" in vd) == ("frames" in vd):
            raise ctx.err(key, "needs exactly one of \"video\" (a movie file) or \"frames\" (an image pattern)")
        for k in ("time_offset_s",):
            if k in vd:
                setattr(v, k, ctx.num(vd[k], f"{key}.{k}"))
        for k in ("fps", "scale"):
            if k in vd:
                setattr(v, k, ctx.num(vd[k], f"{key}.{k}", positive=True))
        if "video" in vd:
            v.video = ctx.path(vd["video"], f"{key}.video", check_files, "video file")
            if check_files and probe_video:
                v.n_frames = _probe_video(ctx, v.video, f"{key}.video")
        else:
            pat = ctx.str_(vd["frames"], f"{key}.frames")
            try:
                pat % 1
            except (TypeError, ValueError):
                raise ctx.err(f"{key}.frames", f"{pat!r} is not a frame pattern (use e.g. \"frame_%04d.png\")") \
                    from None
            v.frames = os.path.normpath(os.path.join(base_dir, pat))
            if check_files:
                fps = take.fps or 24.0
                numbers = [v.source_frame(f, fps) for f in range(fs, fe + 1)]
                found = sum(os.path.isfile(v.frames % n) for n in numbers)
                if found == 0:
                    any_file = glob.glob(os.path.join(os.path.dirname(v.frames), "*"))
                    extra = f"; the folder has {len(any_file)} files" if any_file else "; the folder is empty or missing"
                    raise ctx.err(f"{key}.frames", f"{pat!r} matches no file for frames {fs}-{fe} "
                                                   f"(zero frames){extra}")
                v.n_frames = found
        if "landmarks" in vd:
            v.landmarks = _landmarks(ctx, vd["landmarks"], f"{key}.landmarks", vocabulary)
        if "camera" in vd:
            v.camera = _camera(ctx, vd["camera"], f"{key}.camera")
        take.views.append(v)
    _unique_names(ctx, take.views)
    if "track" in d:
        tr = d["track"]
        if not isinstance(tr, list) or not tr:
            raise ctx.err("track", f"must be a non-empty list of {', '.join(TRACK_GROUPS)}, got {_short(tr)}")
        for j, g in enumerate(tr):
            if g not in TRACK_GROUPS:
                raise ctx.err(f"track[{j}]", f"unknown body group {g!r} (known: {', '.join(TRACK_GROUPS)})")
        take.track = list(dict.fromkeys(tr))
    if "bones" in d:
        b = d["bones"]
        if not isinstance(b, dict):
            raise ctx.err("bones", f"must be an object role -> bone name(s), got {_tname(b)}")
        for role, names in b.items():
            k = f"bones.{role}"
            if role not in ROLES:
                raise ctx.err(k, f"unknown bone role (known: {', '.join(ROLES)})")
            if isinstance(names, str):
                names = [names]
            if not isinstance(names, list) or not names:
                raise ctx.err(k, "must be a bone name or a non-empty list of bone names")
            take.bones[role] = [ctx.str_(n, f"{k}[{j}]") for j, n in enumerate(names)]
    if "rig" in d:
        take.rig = ctx.str_(d["rig"], "rig")
    if "initial_pose" in d:
        ip = d["initial_pose"]
        if ip not in INITIAL_POSES:
            raise ctx.err("initial_pose", f"must be one of {', '.join(INITIAL_POSES)}, got {_short(ip)}")
        take.initial_pose = ip
    if "limits" in d:
        lim = d["limits"]
        if not isinstance(lim, dict):
            raise ctx.err("limits", f"must be an object joint -> {{axis: [lo_deg, hi_deg]}}, got {_tname(lim)}")
        for joint, axes in lim.items():
            if not isinstance(axes, dict):
                raise ctx.err(f"limits.{joint}", f"must be an object axis -> [lo_deg, hi_deg], got {_tname(axes)}")
            take.limits[joint] = {}
            for ax, lohi in axes.items():
                lo, hi = ctx.vec(lohi, f"limits.{joint}.{ax}", 2)
                if lo > hi:
                    raise ctx.err(f"limits.{joint}.{ax}", f"lower limit {lo:g} is above upper limit {hi:g}")
                take.limits[joint][ax] = (lo, hi)
    if "fixed" in d:
        fx = d["fixed"]
        if not isinstance(fx, list):
            raise ctx.err("fixed", f"must be a list of joint names, got {_tname(fx)}")
        take.fixed = [ctx.str_(n, f"fixed[{j}]") for j, n in enumerate(fx)]
    if take.limits or take.fixed:
        _check_joints(ctx, take)
    if "tracking" in d:
        tr = d["tracking"]
        if not isinstance(tr, dict):
            raise ctx.err("tracking", f"must be an object of tracker options, got {_tname(tr)}")
        for k, instead in (("arms", '"track"'), ("dofs", '"limits" and "fixed"')):
            if k in tr:
                raise ctx.err(f"tracking.{k}", f"is set by the take's {instead}, not here")
        if "search" in tr and not isinstance(tr["search"], dict):
            raise ctx.err("tracking.search", f"must be an object of search options (method, max_evals, ...), "
                                             f"got {_tname(tr['search'])}")
        take.tracking = dict(tr)
        _check_tracking(ctx, take)
    return take


def _check_tracking(ctx, take):
    """The take's ``tracking`` options as the tracker reads them (names, ranges)."""
    from .tracker import TrackOptions

    try:
        TrackOptions.from_dict(take.tracking)
    except MocapError as e:
        raise _in_file(ctx, e, "tracking") from None
    except (TypeError, ValueError) as e:   # a value of the wrong kind the tracker's parser did not name
        raise ctx.err("tracking", f"an option has a value of the wrong kind ({e})") from None


def _check_joints(ctx, take):
    """Joint / axis names of ``limits`` and ``fixed`` as the tracker's :mod:`.joints` knows them."""
    try:
        from .joints import JointConfig
    except ImportError:  # pragma: no cover - tracker not in this build
        return
    try:
        JointConfig.from_take(take.limits, take.fixed)
    except MocapError as e:
        raise _in_file(ctx, e, "limits") from None


def _in_file(ctx, e, default_key):
    """An engine's MocapError ``e`` located in the job file: its key (``e.where``, else ``default_key``)
    not repeated at the start of the message."""
    key = e.where or default_key
    msg = str(e)
    return ctx.err(key, msg[len(key):].lstrip(": ") if msg.startswith(key) else msg)


def take_to_dict(take: Take, base_dir=".") -> dict:
    """The JSON document of ``take`` with paths relative to ``base_dir``."""
    views = []
    for v in take.views:
        vd = {"name": v.name}
        if v.video is not None:
            vd["video"] = _rel(v.video, base_dir)
        if v.frames is not None:
            vd["frames"] = _rel(v.frames, base_dir)
        for k in ("time_offset_s", "fps", "scale"):
            if getattr(v, k) is not None:
                vd[k] = float(getattr(v, k))
        if v.landmarks:
            vd["landmarks"] = {n: [float(xy[0]), float(xy[1])] for n, xy in v.landmarks.items()}
        if v.camera is not None:
            vd["camera"] = v.camera.to_dict()
        views.append(vd)
    d = {"format": TAKE_FORMAT, "views": views, "frame_start": int(take.frame_start),
         "frame_end": int(take.frame_end), "track": list(take.track)}
    if take.bones:
        d["bones"] = {r: (b[0] if len(b) == 1 else list(b)) for r, b in take.bones.items()}
    if take.rig is not None:
        d["rig"] = take.rig
    if take.initial_pose != "prepose":
        d["initial_pose"] = take.initial_pose
    if take.fps is not None:
        d["fps"] = float(take.fps)
    if take.limits:
        d["limits"] = {j: {a: [float(lo), float(hi)] for a, (lo, hi) in ax.items()} for j, ax in take.limits.items()}
    if take.fixed:
        d["fixed"] = list(take.fixed)
    if take.tracking:
        d["tracking"] = dict(take.tracking)
    return d


def load_take(path, vocabulary=LANDMARKS, check_files=True, probe_video=True) -> Take:
    """Read and validate ``take.json`` (see :func:`load_capture`); ``probe_video`` opens each movie with cv2
    and rejects unreadable ones or ones with zero frames."""
    return take_from_dict(_read_json(path), os.path.dirname(os.path.abspath(path)), path, vocabulary,
                          check_files, probe_video)


def write_take(path, take: Take):
    """Write ``take`` to ``path`` (temporary file + rename), paths relative to ``path``'s folder."""
    _write_json(path, take_to_dict(take, os.path.dirname(os.path.abspath(path))))


# ---------------------------------------------------------------------- io
def _rel(p, base_dir):
    try:
        r = os.path.relpath(p, os.path.abspath(base_dir))
    except ValueError:  # different drive on Windows
        r = p
    return r.replace(os.sep, "/")


def _read_json(path):
    name = _fname(path)
    if not os.path.isfile(path):
        raise MocapError(f"{name}: job file not found: {path}", where=name)
    try:
        with open(path, "r", encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise MocapError(f"{name}: line {e.lineno} column {e.colno}: not valid JSON ({e.msg})", where=name) from None
    except (OSError, UnicodeDecodeError) as e:
        raise MocapError(f"{name}: cannot read the job file ({e})", where=name) from None


def _write_json(path, doc):
    path = os.path.abspath(path)
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(doc, f, indent=2, allow_nan=False)
        f.write("\n")
    os.replace(tmp, path)
