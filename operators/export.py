"""Operators: export step (BVH / FBX of the tracked subject rig)."""
import bpy
from bpy_extras.io_utils import ExportHelper

from ..mocap_addon.errors import MocapError


class MOCAP_OT_export(bpy.types.Operator, ExportHelper):
    """Export the tracked rig's action with Blender's BVH or FBX exporter"""

    bl_idname = "mocap.export"
    bl_label = "Export Motion"
    bl_description = "Export the tracked subject rig's keyframes as BVH or FBX"
    bl_options = {'REGISTER'}

    filename_ext = ".bvh"
    filter_glob: bpy.props.StringProperty(default="*.bvh;*.fbx", options={'HIDDEN'})
    format: bpy.props.EnumProperty(name="Format", items=(('bvh', "BVH", "Biovision hierarchy"),
                                                         ('fbx', "FBX", "Autodesk FBX with the mesh")),
                                   default='bvh')
    rig: bpy.props.StringProperty(name="Rig", description="Armature to export (empty: the subject rig)")

    @classmethod
    def poll(cls, context):
        return any(o.type == 'ARMATURE' for o in context.scene.objects)

    def check(self, context):
        self.filename_ext = "." + self.format
        return super().check(context)

    def execute(self, context):
        from ..mocap_addon.blender.export import export_action

        try:
            info = export_action(context.scene, self.filepath, self.format, rig_name=self.rig or None)
        except MocapError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Exported {info['rig']} frames {info['frame_start']}-{info['frame_end']} to {info['path']}")
        return {'FINISHED'}


classes = (MOCAP_OT_export,)
