"""Operators: build step — calibrate the cameras from the body and build the intermediate model."""
import json
import os

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty

from ..mocap_addon.errors import MocapError


def _st(context):
    return getattr(context.scene, "mocap", None)


def _placed_views(st):
    """Number of views with at least one placed landmark (read defensively)."""
    n = 0
    for v in getattr(st, "views", ()):
        if any(getattr(lm, "state", "") == 'PLACED' for lm in getattr(v, "landmarks", ())):
            n += 1
    return n


class MOCAP_OT_build_intermediate_model(bpy.types.Operator):
    bl_idname = "mocap.build_intermediate_model"
    bl_label = "Build Intermediate Model"
    bl_description = ("Calibrate the cameras from the landmarks (thesis ch. 4: POSIT / triangulation loop, "
                      "optional bundle adjustment), write them to the view cameras, and create a new "
                      "'<generic>_intermediate' mesh and armature warped onto the subject (the generic model "
                      "stays untouched)")
    bl_options = {'REGISTER', 'UNDO'}

    capture_path: StringProperty(name="Capture file", subtype='FILE_PATH', default="",
                                 description="Optional capture.json to read views and landmarks from "
                                             "(default: the scene's views)")
    bundle_adjust: EnumProperty(name="Bundle adjustment", items=(
        ('SCENE', "From scene", "Use the Build panel setting"), ('ON', "On", ""), ('OFF', "Off", "")),
        default='SCENE')
    stance_fit: EnumProperty(name="Stance fit", items=(
        ('SCENE', "From scene", "Use the Build panel setting"), ('ON', "On", ""), ('OFF', "Off", "")),
        default='SCENE')
    given_cameras: EnumProperty(name="Given cameras", items=(
        ('FIXED', "Fixed", "Cameras given for every view are used as they are (one triangulation)"),
        ('INITIAL', "Initial", "Given cameras only initialise the calibration loop")), default='FIXED')
    report_path: StringProperty(name="Report", subtype='FILE_PATH', default="",
                                description="Optional report.json to write (per-view / per-landmark errors)")

    @classmethod
    def poll(cls, context):
        st = _st(context)
        if context.scene is None or st is None:
            return False
        if context.mode != 'OBJECT':
            return False
        return len(getattr(st, "views", ())) >= 2 and _placed_views(st) >= 2

    def _flag(self, value, st, attr, default=True):
        if value == 'ON':
            return True
        if value == 'OFF':
            return False
        return bool(getattr(st, attr, default))

    def execute(self, context):
        from ..mocap_addon.blender import build_model

        scene = context.scene
        st = _st(context)
        try:
            capture = None
            if self.capture_path:
                from ..mocap_addon import jobs

                capture = jobs.load_capture(bpy.path.abspath(self.capture_path))
            res = build_model.build_intermediate_in_scene(
                scene, capture=capture, bundle=self._flag(self.bundle_adjust, st, "bundle_adjust"),
                stance=self._flag(self.stance_fit, st, "stance_fit"),
                estimate_focal=bool(getattr(st, "estimate_focal", True)),
                given_cameras=self.given_cameras.lower())
        except MocapError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        cal = res["calibration"]
        for w in cal.warnings:
            self.report({'WARNING'}, w)
        worst = max(cal.view_errors, key=cal.view_errors.get)
        msg = (f"{len(cal.cameras)} views calibrated (setup {cal.setup}), {cal.mean_error:.2f} px mean "
               f"reprojection error (worst {worst}: {cal.view_errors[worst]:.2f} px); created "
               f"{res['armature'].name}")
        if st is not None and hasattr(st, "last_report"):
            st.last_report = msg
        if self.report_path:
            path = bpy.path.abspath(self.report_path)
            os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
            with open(path, "w") as f:
                json.dump({"command": "build_intermediate_model", **res["report"]}, f, indent=1)
        scene["mocap_build_report"] = json.dumps({"views": cal.view_errors, "landmarks": cal.landmark_errors,
                                                  "mean_px": cal.mean_error, "setup": cal.setup})
        self.report({'INFO'}, msg)
        return {'FINISHED'}


classes = (MOCAP_OT_build_intermediate_model,)
