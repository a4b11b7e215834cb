"""Operators: views step (photos -> camera views), capture.json import/export, videos for tracking."""
import bpy
from bpy.props import EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..mocap_addon.blender import views_io
from ..mocap_addon.errors import MocapError


def _view_name_arg(op, context):
    """The view named by ``op.view`` or the active view."""
    st = context.scene.mocap
    if op.view:
        return views_io.find_view(context.scene, op.view)[1]
    if 0 <= st.active_view_index < len(st.views):
        return st.views[st.active_view_index]
    raise MocapError("no view selected; add a view first")


class _Guard:
    """Mixin: run ``self.run(context)`` turning MocapError into a report and CANCELLED."""

    def execute(self, context):
        try:
            msg = self.run(context)
        except MocapError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        if msg:
            self.report({'INFO'}, msg)
            context.scene.mocap.last_report = msg
        return {'FINISHED'}


class MOCAP_OT_add_view(_Guard, bpy.types.Operator, ImportHelper):
    bl_idname = "mocap.add_view"
    bl_label = "Add View"
    bl_description = "Add a view from a photo: a camera with the photo as background and its resolution"
    bl_options = {'REGISTER', 'UNDO'}

    filter_glob: StringProperty(default="*.png;*.jpg;*.jpeg;*.tif;*.tiff;*.exr;*.bmp", options={'HIDDEN'})
    name: StringProperty(name="Name", description="View name (default: the file name)")
    focal_mode: EnumProperty(name="Focal length", items=(
        ('ESTIMATE', "Estimate", "Estimate during calibration"),
        ('MM', "mm", "Focal length and sensor width in mm"),
        ('PX', "px", "Focal length in pixels")), default='ESTIMATE')
    focal_mm: FloatProperty(name="Focal (mm)", default=50.0, min=0.1)
    sensor_width_mm: FloatProperty(name="Sensor width (mm)", default=36.0, min=0.1)
    focal_px: FloatProperty(name="Focal (px)", default=1000.0, min=0.1)
    mask: StringProperty(name="Mask", subtype='FILE_PATH', description="Optional silhouette mask image")

    def run(self, context):
        view = views_io.add_view(context.scene, self.filepath, name=self.name, focal_mode=self.focal_mode,
                                 focal_mm=self.focal_mm, sensor_width_mm=self.sensor_width_mm,
                                 focal_px=self.focal_px, mask_path=self.mask)
        views_io.activate_view(context.scene, view)
        return f"added view {view.name} ({view.width}x{view.height})"


class MOCAP_OT_remove_view(_Guard, bpy.types.Operator):
    bl_idname = "mocap.remove_view"
    bl_label = "Remove View"
    bl_description = "Remove a view and its camera"
    bl_options = {'REGISTER', 'UNDO'}

    view: StringProperty(name="View", description="View name (default: the active view)")

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    def run(self, context):
        v = _view_name_arg(self, context)
        name = v.name
        views_io.remove_view(context.scene, name)
        return f"removed view {name}"


class MOCAP_OT_move_view(_Guard, bpy.types.Operator):
    bl_idname = "mocap.move_view"
    bl_label = "Move View"
    bl_description = "Move a view up or down in the list"
    bl_options = {'REGISTER', 'UNDO'}

    view: StringProperty(name="View")
    direction: EnumProperty(items=(('UP', "Up", ""), ('DOWN', "Down", "")), default='UP')

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 1

    def run(self, context):
        v = _view_name_arg(self, context)
        views_io.move_view(context.scene, v.name, -1 if self.direction == 'UP' else 1)


class MOCAP_OT_rename_view(_Guard, bpy.types.Operator):
    bl_idname = "mocap.rename_view"
    bl_label = "Rename View"
    bl_description = "Rename a view (and its camera where the name is free)"
    bl_options = {'REGISTER', 'UNDO'}

    view: StringProperty(name="View")
    new_name: StringProperty(name="New name")

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    def invoke(self, context, event):
        v = context.scene.mocap.views[context.scene.mocap.active_view_index]
        self.view = self.new_name = v.name
        return context.window_manager.invoke_props_dialog(self)

    def run(self, context):
        v = _view_name_arg(self, context)
        old = v.name
        views_io.rename_view(context.scene, old, self.new_name)
        return f"renamed view {old} to {self.new_name.strip()}"


class MOCAP_OT_set_active_view(_Guard, bpy.types.Operator):
    bl_idname = "mocap.set_active_view"
    bl_label = "Look Through View"
    bl_description = "Make the view's camera the scene camera, with its photo's resolution"
    bl_options = {'REGISTER', 'UNDO'}

    view: StringProperty(name="View")

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    def run(self, context):
        v = _view_name_arg(self, context)
        views_io.activate_view(context.scene, v)
        if not bpy.app.background and context.area and context.area.type == 'VIEW_3D':
            context.space_data.region_3d.view_perspective = 'CAMERA'
        return None


class MOCAP_OT_update_view_camera(_Guard, bpy.types.Operator):
    bl_idname = "mocap.update_view_camera"
    bl_label = "Apply Focal Length"
    bl_description = "Set the view camera's lens from the view's focal length and principal point"
    bl_options = {'REGISTER', 'UNDO'}

    view: StringProperty(name="View")

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    def run(self, context):
        v = _view_name_arg(self, context)
        views_io.require_camera(v)
        views_io.update_view_camera(context.scene, v)
        return f"view {v.name}: camera lens updated"


class MOCAP_OT_attach_video(_Guard, bpy.types.Operator, ImportHelper):
    bl_idname = "mocap.attach_video"
    bl_label = "Attach Video"
    bl_description = "Attach the video of the same camera to a view (a Movie Clip) for tracking"
    bl_options = {'REGISTER', 'UNDO'}

    filter_glob: StringProperty(default="*.mp4;*.mov;*.avi;*.mkv;*.webm;*.png;*.jpg", options={'HIDDEN'})
    view: StringProperty(name="View")
    frames: StringProperty(name="Frames pattern", description="Numbered images instead of a movie, "
                                                              "e.g. //cam1/frame_%04d.png")
    time_offset_s: FloatProperty(name="Time offset (s)")
    fps: FloatProperty(name="fps", min=0.0, description="0 = scene fps")
    scale: FloatProperty(name="Scale", min=0.0, description="Video pixels per photo pixel (0 = from sizes)")

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    def run(self, context):
        v = _view_name_arg(self, context)
        views_io.attach_video(context.scene, v.name, filepath="" if self.frames else self.filepath,
                              frames=self.frames, time_offset_s=self.time_offset_s, fps=self.fps, scale=self.scale)
        what = v.clip.name if v.clip else v.frames_path
        return f"view {v.name}: video {what}"


class MOCAP_OT_import_capture(_Guard, bpy.types.Operator, ImportHelper):
    bl_idname = "mocap.import_capture"
    bl_label = "Import capture.json"
    bl_description = "Import views and 2D landmarks from a capture.json job file"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    def run(self, context):
        names = views_io.import_capture(context.scene, self.filepath)
        return f"imported {len(names)} view(s): {', '.join(names)}"


class MOCAP_OT_export_capture(_Guard, bpy.types.Operator, ExportHelper):
    bl_idname = "mocap.export_capture"
    bl_label = "Export capture.json"
    bl_description = "Write the views and placed landmarks as a capture.json job file"
    bl_options = {'REGISTER'}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    @classmethod
    def poll(cls, context):
        return len(context.scene.mocap.views) > 0

    def run(self, context):
        cap = views_io.export_capture(context.scene, self.filepath)
        return f"wrote {len(cap.views)} view(s) to {self.filepath}"


# ---------------------------------------------------------------------- model (generic rig) choice
class MOCAP_OT_pick_model(_Guard, bpy.types.Operator):
    bl_idname = "mocap.pick_model"
    bl_label = "Use Generic Model"
    bl_description = ("Use an armature and the mesh it deforms as the generic model (default: the only "
                      "armature deforming a mesh, or the selection) and resolve its bone roles")
    bl_options = {'REGISTER', 'UNDO'}

    armature: StringProperty(name="Armature", description="Armature object name (default: automatic)")
    mesh: StringProperty(name="Mesh", description="Mesh object name (default: the one the armature deforms)")

    def run(self, context):
        from ..mocap_addon.blender import model_io
        objs = context.scene.objects
        arm = objs.get(self.armature) if self.armature else None
        mesh = objs.get(self.mesh) if self.mesh else None
        if self.armature and (arm is None or arm.type != 'ARMATURE'):
            raise MocapError(f"no armature named {self.armature!r} in the scene")
        if self.mesh and (mesh is None or mesh.type != 'MESH'):
            raise MocapError(f"no mesh named {self.mesh!r} in the scene")
        if arm is None and mesh is None and not self.armature and not self.mesh:
            act = context.active_object
            if act is not None and act.type == 'ARMATURE':
                arm = act
            elif act is not None and act.type == 'MESH' and act.find_armature() is not None:
                mesh = act
            elif context.scene.mocap.armature is not None:
                arm = context.scene.mocap.armature
        arm, mesh = model_io.pick_model(context.scene, arm, mesh)
        resolved, missing = model_io.refresh_roles(context.scene)
        msg = f"generic model {arm.name} + {mesh.name}: {len(resolved)}/{len(resolved) + len(missing)} roles"
        return msg + (f"; missing {', '.join(missing)}" if missing else "")


class MOCAP_OT_resolve_roles(_Guard, bpy.types.Operator):
    bl_idname = "mocap.resolve_roles"
    bl_label = "Resolve Roles"
    bl_description = "Map bone roles automatically (sample/MakeHuman, Rigify FK, Mixamo, MPFB); keeps manual entries"
    bl_options = {'REGISTER', 'UNDO'}

    keep_manual: bpy.props.BoolProperty(name="Keep manual entries", default=True)

    @classmethod
    def poll(cls, context):
        return context.scene.mocap.armature is not None

    def run(self, context):
        from ..mocap_addon.blender import model_io
        resolved, missing = model_io.refresh_roles(context.scene, keep_user=self.keep_manual)
        return f"{len(resolved)} roles mapped" + (f"; missing {', '.join(missing)}" if missing else "")


class MOCAP_OT_set_role(_Guard, bpy.types.Operator):
    bl_idname = "mocap.set_role"
    bl_label = "Map Role"
    bl_description = "Map a bone role to bone(s) of the generic armature"
    bl_options = {'REGISTER', 'UNDO'}

    role: StringProperty(name="Role")
    bones: StringProperty(name="Bones", description="Bone name(s), comma-separated, in order")

    @classmethod
    def poll(cls, context):
        return context.scene.mocap.armature is not None

    def run(self, context):
        from ..mocap_addon.blender import model_io
        names = model_io.set_role(context.scene, self.role, self.bones)
        return f"role {self.role} = {', '.join(names)}"


classes = (MOCAP_OT_pick_model, MOCAP_OT_resolve_roles, MOCAP_OT_set_role, MOCAP_OT_add_view, MOCAP_OT_remove_view, MOCAP_OT_move_view, MOCAP_OT_rename_view,
           MOCAP_OT_set_active_view, MOCAP_OT_update_view_camera, MOCAP_OT_attach_video,
           MOCAP_OT_import_capture, MOCAP_OT_export_capture)
