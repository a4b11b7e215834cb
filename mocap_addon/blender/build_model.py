"""Bridge: build the intermediate subject model in a Blender scene (thesis ch. 4).

The same code serves the operator ``mocap.build_intermediate_model`` and the batch command
``build-model`` (ARCHITECTURE.md section 7)::

    scene + capture (jobs.Capture or the scene's own views)  ->  arrays
    -> calibrate.calibrate (cameras + 3D landmarks)            (engine)
    -> stance.build_intermediate (stance fit + RBF warp)       (engine)
    -> solved cameras written to the views' camera objects (photo as background image),
       a NEW ``<generic>_intermediate`` armature + mesh in the ``Mocap`` collection,
       per-view / per-landmark reprojection errors into the scene state and the report.

The user's generic model is read, never modified.

Public API
----------
``capture_views(capture, estimate_focal=True, given_cameras='fixed') -> list[calibrate.View]``
``build_intermediate_in_scene(scene, capture=None, arm_obj=None, mesh_obj=None, bundle=True,
stance=True, estimate_focal=True, given_cameras='fixed', progress=None) -> dict``
``build_model_in_scene(scene, capture, stage='intermediate', bundle=True, stance=True,
progress=None, output_dir=None) -> dict`` (the batch CLI's entry; ``stage='full'`` continues
with the silhouette refinement when that bridge is available).
"""
from __future__ import annotations

import json
import time

import bpy
import numpy as np

from ..calibrate import View, calibrate
from ..camera import make_K, undistort_pixels
from ..errors import MocapError
from ..stance import build_intermediate

__all__ = ["capture_views", "build_intermediate_in_scene", "build_model_in_scene", "remove_generated"]


def _say(progress, msg):
    if progress is not None:
        progress(msg)


def capture_views(capture, estimate_focal=True, given_cameras="fixed"):
    """Engine :class:`~mocap_addon.calibrate.View` list from a :class:`mocap_addon.jobs.Capture`.

    Parameters
    ----------
    capture : jobs.Capture (absolute paths; ``view.size`` known or readable from the image header).
    estimate_focal : bool — when False a view without a focal length is an error.
    given_cameras : ``'fixed'`` (setup 1: the given cameras are used as they are) or
        ``'initial'`` (setup 2: they initialise the loop).

    Pixels are undistorted here, once, with the view's ``dist`` (ARCHITECTURE.md section 3).
    """
    from .. import jobs

    if given_cameras not in ("fixed", "initial"):
        raise MocapError(f"given_cameras must be 'fixed' or 'initial', not {given_cameras!r}")
    out = []
    for cv in capture.views:
        size = tuple(cv.size) if cv.size and all(cv.size) else jobs.image_size(cv.image) if cv.image else None
        if not size:
            raise MocapError(f"view {cv.name}: the photo size is unknown (image {cv.image!r} unreadable)",
                             where=cv.name)
        names, px = cv.landmark_arrays()
        cam = None
        f = cv.focal_pixels() if cv.size else (None if cv.focal_px is None else float(cv.focal_px))
        if f is None and cv.focal_mm is not None and cv.sensor_width_mm:
            f = float(cv.focal_mm) / float(cv.sensor_width_mm) * size[0]
        if cv.camera is not None:
            cam = cv.camera.to_camera(size, name=cv.name)
            f = cam.focal if f is None else f
        dist = cv.dist if cv.dist is not None else (cam.dist.tolist() if cam is not None and np.any(cam.dist) else None)
        if dist is not None and np.any(dist):
            if f is None:
                raise MocapError(f"view {cv.name}: lens distortion is given but no focal length; give focal_px "
                                 f"(or focal_mm + sensor_width_mm) to undistort its landmarks", where=cv.name)
            K = cam.K if cam is not None else make_K(f, size, cv.principal_point)
            px = undistort_pixels(px, K, dist)
        if f is None and not estimate_focal:
            raise MocapError(f"view {cv.name} has no focal length and focal estimation is off; give focal_px "
                             f"or focal_mm + sensor_width_mm", where=cv.name)
        # an estimated focal with a given camera keeps the camera's own K
        use_mm = f is None and cv.focal_mm is not None
        out.append(View(name=cv.name, landmarks=(names, px), size=size, focal_px=f,
                        principal_point=tuple(cv.principal_point) if cv.principal_point else None,
                        focal_mm=cv.focal_mm if use_mm else None,
                        sensor_width_mm=cv.sensor_width_mm if use_mm else None,
                        camera=cam, fixed=cam is not None and given_cameras == "fixed"))
    return out


def remove_generated(name):
    """Delete earlier pipeline outputs called ``name`` / ``name_body`` (re-running the build)."""
    for nm in (f"{name}_body", name):
        obj = bpy.data.objects.get(nm)
        if obj is not None and (obj.get("mocap_generated") or nm.endswith(("_intermediate", "_intermediate_body"))):
            data = obj.data
            bpy.data.objects.remove(obj, do_unlink=True)
            if data is not None and data.users == 0:
                if isinstance(data, bpy.types.Mesh):
                    bpy.data.meshes.remove(data)
                elif isinstance(data, bpy.types.Armature):
                    bpy.data.armatures.remove(data)


def _model_points(rig, capture):
    lms = dict(rig.landmarks)
    if capture is not None and getattr(capture, "model_landmarks", None):
        for n, i in capture.model_landmarks.items():
            if not 0 <= int(i) < len(rig.verts):
                raise MocapError(f"model_landmarks.{n}: vertex {i} does not exist on the mesh "
                                 f"({len(rig.verts)} vertices)", where=f"model_landmarks.{n}")
            lms[n] = int(i)
    if not lms:
        raise MocapError(f"the generic mesh has no landmark vertices; assign them in the Landmarks panel or give "
                         f"model_landmarks in the capture file")
    return lms, {n: rig.verts[i].copy() for n, i in lms.items()}


def _state(scene):
    return getattr(scene, "mocap", None)


def build_intermediate_in_scene(scene, capture=None, arm_obj=None, mesh_obj=None, bundle=True, stance=True,
                                estimate_focal=True, given_cameras="fixed", progress=None, import_views=True):
    """Calibrate, reconstruct and build ``<generic>_intermediate`` in ``scene``.

    Parameters
    ----------
    scene : bpy.types.Scene
    capture : jobs.Capture, optional — default the scene's own views (``views_io.scene_to_capture``).
        A capture from a file is first imported into the scene (views, cameras with the photos as
        background images) when ``import_views``.
    arm_obj, mesh_obj : the generic model (default ``Scene.mocap.armature/mesh``, else the capture's
        ``rig``/``mesh``, else the only deforming armature).
    bundle, stance, estimate_focal, given_cameras : see :func:`mocap_addon.calibrate.calibrate`,
        :func:`mocap_addon.stance.build_intermediate`, :func:`capture_views`.

    Returns
    -------
    dict: ``calibration`` (CalibrationResult), ``rig`` (subject Rig), ``armature``, ``mesh`` (new
    objects), ``cameras`` (view -> camera object), ``report`` (JSON-ready dict).
    """
    from . import rig_builder, scene_io, views_io

    t0 = time.perf_counter()
    st = _state(scene)
    if capture is None:
        capture = views_io.scene_to_capture(scene)
    elif import_views:
        views_io.capture_to_scene(scene, capture)
    if not capture.views:
        raise MocapError("no views: add the photos in the Views panel (or give a capture.json)")
    if arm_obj is None and st is not None and getattr(st, "armature", None) is not None:
        arm_obj = st.armature
        mesh_obj = mesh_obj or getattr(st, "mesh", None)
    if arm_obj is None or mesh_obj is None:
        arm_obj, mesh_obj = scene_io.find_generic_model(scene, rig=capture.rig if arm_obj is None else arm_obj.name,
                                                        mesh=capture.mesh if mesh_obj is None else mesh_obj.name)
    _say(progress, f"reading the generic model {arm_obj.name}")
    rig = scene_io.rig_from_objects(arm_obj, mesh_obj)
    lms, model_points = _model_points(rig, capture)
    rig.landmarks = lms
    views = capture_views(capture, estimate_focal=estimate_focal, given_cameras=given_cameras)
    height = capture.subject_height_m
    if height is None and st is not None and getattr(st, "subject_height_m", 0) > 0:
        height = float(st.subject_height_m)
    _say(progress, f"calibrating {len(views)} views from {len(model_points)} model landmarks")
    res = calibrate(views, model_points, subject_height_m=height, model_height_m=rig.height(), bundle=bundle)
    _say(progress, f"calibrated: mean reprojection error {res.mean_error:.2f} px ({len(res.history)} iterations, "
                   f"{res.stop_reason})")
    subject, info = build_intermediate(rig, res.points, stance=stance, name=f"{arm_obj.name}_intermediate")
    _say(progress, "building the intermediate model")

    # -------- write back: cameras (through views_io -> cameras.camera_to_blender), errors, points
    cams_out = {}
    if st is not None and hasattr(views_io, "store_calibration"):
        views_io.store_calibration(scene, res.cameras, points=res.points, view_errors=res.view_errors,
                                   landmark_errors=res.residuals, focal_estimated=bool(res.focal_estimated))
        for v in st.views:
            if v.name in res.cameras and v.camera is not None:
                cams_out[v.name] = v.camera
    else:   # no Scene.mocap (registration missing): plain camera objects in the Mocap collection
        from .cameras import camera_to_blender

        col = views_io.mocap_collection(scene)
        for name, cam in res.cameras.items():
            obj = next((o for o in scene.objects if o.type == 'CAMERA' and o.get("mocap_view") == name), None)
            cams_out[name] = camera_to_blender(cam, name=name, collection=col, obj=obj, scene=scene)
    for cv in capture.views:   # the photo as each camera's background image
        obj = cams_out.get(cv.name)
        if obj is not None and cv.image and not any(b.image for b in obj.data.background_images):
            try:
                img, _ = views_io.load_image(cv.image)
                views_io.set_background(obj, img)
            except MocapError:
                pass

    # -------- the new intermediate model (the generic one is untouched)
    name = f"{arm_obj.name}_intermediate"
    remove_generated(name)
    col = views_io.mocap_collection(scene)
    new_arm, new_mesh = rig_builder.build_rig_objects(subject, name=name, collection=col, scene=scene,
                                                      generated="intermediate")
    new_mesh["mocap_landmarks"] = json.dumps({k: int(v) for k, v in subject.landmarks.items()})
    if info.get("pose") is not None:
        # the subject rig's rest IS the fitted stance; keep the generic-rig pose that produced it
        # (local rotations in the generic rig's rest frames, quaternions w x y z) for retargeting
        from scipy.spatial.transform import Rotation

        q = Rotation.from_matrix(info["pose"]).as_quat()[:, [3, 0, 1, 2]]
        new_arm["mocap_stance_pose"] = json.dumps({b: [round(float(x), 8) for x in q[i]]
                                                   for i, b in enumerate(rig.bone_names)
                                                   if not np.allclose(q[i], [1, 0, 0, 0])})
    if st is not None:
        for k, v in (("intermediate_armature", new_arm), ("intermediate_mesh", new_mesh)):
            if hasattr(st, k):
                setattr(st, k, v)
        if hasattr(st, "last_report"):
            st.last_report = (f"Intermediate model: {len(res.cameras)} views calibrated, "
                              f"{res.mean_error:.2f} px mean reprojection error")
    report = {"calibration": res.to_report(),
              "intermediate": {"armature": new_arm.name, "mesh": new_mesh.name, "stance_fit": bool(stance),
                               "stance": info.get("stance"), "bones": info.get("bones"),
                               "timings_s": info.get("time_s")},
              "generic": {"armature": arm_obj.name, "mesh": mesh_obj.name, "untouched": True},
              "points3d": {k: [float(x) for x in v] for k, v in res.points.items()},
              "given": res.given, "warnings": list(res.warnings),
              "timings_s": {"total": time.perf_counter() - t0, **res.timings}}
    _say(progress, f"created {new_arm.name} and {new_mesh.name}")
    return {"calibration": res, "rig": subject, "armature": new_arm, "mesh": new_mesh, "cameras": cams_out,
            "report": _jsonable(report)}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None          # report.json is strict JSON (no NaN / Infinity)
    return x


def build_model_in_scene(scene, capture, stage="intermediate", bundle=True, stance=True, progress=None,
                         output_dir=None):
    """The batch CLI's ``build-model``: the intermediate model, then (``stage`` not intermediate)
    the silhouette refinement when its bridge (``refine_io.refine_in_scene``) is available."""
    res = build_intermediate_in_scene(scene, capture, bundle=bundle, stance=stance, progress=progress)
    report = res["report"]
    report["stages_run"] = ["intermediate"]
    if str(stage).lower() not in ("intermediate",):
        try:
            from . import refine_io
        except ImportError:
            refine_io = None
        fn = getattr(refine_io, "refine_in_scene", None) if refine_io is not None else None
        if fn is None:
            report.setdefault("warnings", []).append("the silhouette refinement stage is not available in this "
                                                     "build; only the intermediate model was made")
        else:
            _say(progress, "refining with silhouettes")
            rep = fn(scene, output_dir=output_dir, progress=progress)
            report["refine"] = _jsonable(rep) if isinstance(rep, dict) else rep
            report["stages_run"].append("refine")
    res["report"] = report
    return res
