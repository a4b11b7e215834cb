"""Engine :class:`~mocap_addon.camera.Camera` <-> Blender camera objects (ARCHITECTURE.md section 3).

Conventions
-----------
* Engine (OpenCV): ``x_cam = R @ X + t``, the camera looks along +Z, +x right, +y down; pixel
  (0, 0) is the centre of the top-left pixel.
* Blender: a camera object looks along its local -Z with local +Y up, so the object's world
  rotation is ``R.T @ diag(1, -1, -1)`` and its location the camera centre ``-R.T @ t``.
* Intrinsics: Blender's frustum is fixed by ``lens`` (mm), the sensor size along the *fit* axis
  (``sensor_width`` for AUTO/HORIZONTAL, ``sensor_height`` for VERTICAL; AUTO means horizontal when
  ``w >= h``), and ``shift_x/shift_y`` in units of the fit-axis image size.  With ``S`` = fit-axis
  size in pixels (``w`` or ``h``)::

      f_px = lens / sensor * S
      cx   = w / 2 - 0.5 - shift_x * S        (OpenCV pixel centres)
      cy   = h / 2 - 0.5 + shift_y * S

  Pixels are square (``fx == fy``); ``pixel_aspect`` is left at 1.

Each view's image size lives on its camera object as ID properties ``mocap_size = [w, h]`` and
``mocap_view = name``; :func:`use_view_resolution` switches the scene's render resolution to it.
"""
from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from ..camera import Camera
from ..errors import MocapError

FLIP = np.diag([1.0, -1.0, -1.0])
"""OpenCV camera axes -> Blender camera axes (and back: it is its own inverse)."""

DEFAULT_SENSOR_MM = 36.0


def _fit_axis(cam_data, w, h):
    """('HORIZONTAL' | 'VERTICAL', sensor size mm) that Blender uses for an image ``w x h``."""
    fit = cam_data.sensor_fit
    if fit == 'AUTO':
        fit = 'HORIZONTAL' if w >= h else 'VERTICAL'
        return fit, cam_data.sensor_width
    if fit == 'HORIZONTAL':
        return fit, cam_data.sensor_width
    return fit, cam_data.sensor_height


def camera_to_blender(cam: Camera, name=None, collection=None, obj=None, scene=None,
                      set_resolution=False):
    """Create (or update) a Blender camera object that projects exactly like ``cam``.

    Parameters
    ----------
    cam : Camera
        OpenCV camera; ``fx`` and ``fy`` should be equal (their mean is used otherwise).
    name : str, optional
        Object / camera-data name and the ``mocap_view`` property (default ``cam.name`` or
        ``"View"``).  Blender may append ``.001`` to the object name if it is taken; the view name in
        ``mocap_view`` is always exact.
    collection : bpy.types.Collection, optional
        Where a new object is linked (default the active scene's collection).
    obj : bpy.types.Object, optional
        Existing camera object to update in place instead of creating one.
    scene : bpy.types.Scene, optional
        Scene whose render resolution is set to ``cam.size`` when ``set_resolution`` is true
        (default ``bpy.context.scene``).
    set_resolution : bool
        Also switch the scene's render resolution (see :func:`use_view_resolution`).

    Returns
    -------
    bpy.types.Object
        The camera object; its ``matrix_world`` has no scale.
    """
    name = name or cam.name or "View"
    if obj is None:
        data = bpy.data.cameras.new(name)
        obj = bpy.data.objects.new(name, data)
        if collection is None:
            collection = (scene or bpy.context.scene).collection
        collection.objects.link(obj)
    elif obj.type != 'CAMERA':
        raise MocapError(f"object {obj.name!r} is a {obj.type.lower()}, not a camera")
    data = obj.data
    w, h = cam.size
    fx, fy = cam.K[0, 0], cam.K[1, 1]
    f = 0.5 * (fx + fy)
    data.type = 'PERSP'
    data.lens_unit = 'MILLIMETERS'
    # Fit along the larger image side with a 36 mm sensor (Blender's default look); the other
    # sensor dimension follows the aspect ratio so the camera frame draws the right shape.
    if w >= h:
        data.sensor_fit = 'HORIZONTAL'
        data.sensor_width = DEFAULT_SENSOR_MM
        data.sensor_height = DEFAULT_SENSOR_MM * h / w
        S, sensor = w, data.sensor_width
    else:
        data.sensor_fit = 'VERTICAL'
        data.sensor_height = DEFAULT_SENSOR_MM
        data.sensor_width = DEFAULT_SENSOR_MM * w / h
        S, sensor = h, data.sensor_height
    data.lens = f * sensor / S
    data.shift_x = (w / 2.0 - 0.5 - cam.K[0, 2]) / S
    data.shift_y = (cam.K[1, 2] - (h / 2.0 - 0.5)) / S
    # keep the clip range sensible for a person-sized scene (never clip the subject)
    data.clip_start = min(data.clip_start, 0.05)
    data.clip_end = max(data.clip_end, 1000.0)

    M = np.eye(4)
    M[:3, :3] = cam.R.T @ FLIP
    M[:3, 3] = cam.center
    obj.matrix_world = Matrix(M.tolist())
    obj["mocap_size"] = [int(w), int(h)]
    obj["mocap_view"] = name
    if np.any(cam.dist):
        obj["mocap_dist"] = [float(x) for x in cam.dist]
    elif "mocap_dist" in obj:
        del obj["mocap_dist"]
    if set_resolution:
        use_view_resolution(scene or bpy.context.scene, obj)
    return obj


def view_size(obj, size=None, scene=None):
    """(w, h) image size of a camera object: ``size`` if given, else ``mocap_size``, else the
    render resolution of ``scene`` (default ``bpy.context.scene``) at its percentage."""
    if size is not None:
        return int(size[0]), int(size[1])
    if "mocap_size" in obj:
        s = obj["mocap_size"]
        return int(s[0]), int(s[1])
    r = (scene or bpy.context.scene).render
    p = r.resolution_percentage / 100.0
    return int(round(r.resolution_x * p)), int(round(r.resolution_y * p))


def camera_from_blender(obj, size=None, scene=None) -> Camera:
    """Read a Blender camera object as an engine :class:`Camera`.

    Parameters
    ----------
    obj : bpy.types.Object
        A perspective camera.  Its world matrix may carry scale/parenting; only its rotation
        and position are used.
    size : (int, int), optional
        Image (w, h); default the object's ``mocap_size`` or the scene's render resolution.
    scene : bpy.types.Scene, optional
        Used only for the fallback size.

    Returns
    -------
    Camera
        ``name`` = the ``mocap_view`` property (or the object name); ``dist`` from ``mocap_dist``.
    """
    if obj is None or obj.type != 'CAMERA':
        raise MocapError(f"{getattr(obj, 'name', obj)!r} is not a camera object")
    data = obj.data
    if data.type != 'PERSP':
        raise MocapError(f"camera {obj.name!r} is {data.type.lower()}; only perspective cameras are supported")
    w, h = view_size(obj, size, scene)
    fit, sensor = _fit_axis(data, w, h)
    S = w if fit == 'HORIZONTAL' else h
    f = data.lens / sensor * S
    cx = w / 2.0 - 0.5 - data.shift_x * S
    cy = h / 2.0 - 0.5 + data.shift_y * S
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    M = np.array(obj.matrix_world, dtype=np.float64)
    A = M[:3, :3]
    # remove scale/shear: nearest rotation (polar decomposition)
    U, _, Vt = np.linalg.svd(A)
    Rb = U @ Vt
    if np.linalg.det(Rb) < 0:
        raise MocapError(f"camera {obj.name!r} has a mirrored (negative-scale) transform")
    R = (Rb @ FLIP).T
    C = M[:3, 3]
    dist = np.asarray(obj["mocap_dist"], float) if "mocap_dist" in obj else None
    name = str(obj.get("mocap_view", obj.name))
    return Camera(K=K, R=R, t=-R @ C, size=(w, h), dist=dist, name=name)


def use_view_resolution(scene, obj, make_active=False):
    """Switch ``scene``'s render resolution to the view's image size (``mocap_size``).

    Sets ``resolution_x/y``, ``resolution_percentage = 100`` and square pixels; with
    ``make_active`` also makes ``obj`` the scene camera.  Does nothing to the resolution for a
    camera without ``mocap_size``.

    Returns
    -------
    (int, int) or None : the size set.
    """
    if make_active:
        scene.camera = obj
    if "mocap_size" not in obj:
        return None
    w, h = view_size(obj)
    r = scene.render
    r.resolution_x, r.resolution_y = w, h
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    return w, h


def view_cameras(scene=None):
    """Camera objects of ``scene`` (default context scene) that carry ``mocap_view``, by view name.

    Returns
    -------
    dict str -> bpy.types.Object
    """
    scene = scene or bpy.context.scene
    return {str(o["mocap_view"]): o for o in scene.objects if o.type == 'CAMERA' and "mocap_view" in o}
