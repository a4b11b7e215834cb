"""Overlay PNGs of the demo: landmarks on the photos, the tracked mesh over video frames.

(The silhouette overlays, thesis figs. 6.7/6.8, are written by the refinement stage itself.)
"""
from __future__ import annotations

import os

import numpy as np

import bpy

from ..camera import Camera
from ..jobs import load_capture, load_take
from ..rig import PARTS


def _read_rgb(path):
    import cv2

    img = cv2.imread(path, cv2.IMREAD_COLOR)
    return None if img is None else img  # BGR, drawn with cv2 and written back as BGR


def landmark_overlays(capture_path, build_rep, out_dir) -> list:
    """Per still view: clicked landmarks (green), reprojected 3D landmarks (red) and error lines."""
    import cv2

    cap = load_capture(capture_path)
    cams = {k: Camera.from_dict(v, name=k) for k, v in build_rep["calibration"]["cameras"].items()}
    pts = {k: np.asarray(v, float) for k, v in build_rep.get("points3d", {}).items()}
    os.makedirs(out_dir, exist_ok=True)
    written = []
    for v in cap.views:
        img = _read_rgb(v.image)
        cam = cams.get(v.name)
        if img is None or cam is None:
            continue
        for name, (x, y) in v.landmarks.items():
            p = (int(round(x)), int(round(y)))
            if name in pts:
                q = cam.project(pts[name][None])[0]
                if np.all(np.isfinite(q)):
                    cv2.line(img, p, (int(round(q[0])), int(round(q[1]))), (0, 255, 255), 1, cv2.LINE_AA)
                    cv2.circle(img, (int(round(q[0])), int(round(q[1]))), 3, (0, 0, 255), 1, cv2.LINE_AA)
            cv2.drawMarker(img, p, (0, 200, 0), cv2.MARKER_CROSS, 7, 1, cv2.LINE_AA)
            cv2.putText(img, name, (p[0] + 4, p[1] - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (255, 255, 255), 1, cv2.LINE_AA)
        written.append(_write_captioned(img, f"{v.name}: + clicked, o reprojected", (6, 14), 0.45,
                                        os.path.join(out_dir, f"landmarks_{v.name}.png")))
    return written


def _write_captioned(img, caption, origin, scale, path):
    """Write ``img`` (BGR) to ``path`` with a white caption at ``origin`` (px); returns ``path``."""
    import cv2

    cv2.putText(img, caption, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.imwrite(path, img)
    return path


def _part_colours():
    rng = np.random.default_rng(7)
    return (rng.uniform(60, 255, size=(len(PARTS), 3))).astype(np.uint8)


def tracked_mesh_overlays(scene, take_path, out_dir, n_frames=4) -> list:
    """The keyframed subject mesh (coloured by body part, half transparent) over a few video frames."""
    import cv2

    from . import scene_io
    from .cameras import view_cameras

    st = scene.mocap
    arm, mesh = st.subject_armature, st.subject_mesh
    if arm is None or mesh is None:
        return []
    rig = scene_io.rig_from_objects(arm, mesh)
    faces = rig.faces
    part = rig.vertex_parts()[faces[:, 0]]
    colours = _part_colours()
    take = load_take(take_path)
    cams = view_cameras(scene)
    frames = np.unique(np.linspace(take.frame_start, take.frame_end, n_frames).round().astype(int))
    os.makedirs(out_dir, exist_ok=True)
    written = []
    for f in frames:
        scene.frame_set(int(f))
        V = scene_io.evaluated_verts(mesh)
        for tv in take.views:
            obj = cams.get(tv.name)
            if obj is None or not tv.frames:
                continue
            img = _read_rgb(tv.frame_path(int(f), take.fps or tv.fps or 25.0))
            if img is None:
                continue
            h, w = img.shape[:2]
            from .cameras import camera_from_blender

            cam = camera_from_blender(obj)
            cam = cam.scaled(w / cam.size[0])
            uv, z = cam.project(V, with_depth=True)
            tri_z = z[faces].mean(axis=1)
            order = np.argsort(-tri_z)  # painter's algorithm: far to near
            layer = img.copy()
            pts = np.round(uv[faces[order]] * 16).astype(np.int32)
            ok = np.all(np.isfinite(uv[faces[order]]).reshape(len(order), -1), axis=1)
            for c in range(len(PARTS)):
                sel = ok & (part[order] == c)
                if np.any(sel):
                    cv2.fillPoly(layer, list(pts[sel]), tuple(int(x) for x in colours[c]), lineType=cv2.LINE_AA,
                                 shift=4)
            out = cv2.addWeighted(img, 0.5, layer, 0.5, 0)
            written.append(_write_captioned(out, f"{tv.name} frame {f}: tracked model", (4, 12), 0.38,
                                            os.path.join(out_dir, f"tracked_{tv.name}_{int(f):04d}.png")))
    return written
