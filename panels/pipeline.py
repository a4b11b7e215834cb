"""Panels of the Mocap sidebar tab: Build model, Silhouettes, Track, Export (workflow order)."""
import bpy

from . import status
from .main import _Base, draw_status, op_button


def _missing_step(layout, idname, what):
    if not status.operator_available(idname):
        layout.label(text=f"{what} is not available in this build", icon='INFO')


class MOCAP_PT_build(_Base, bpy.types.Panel):
    bl_label = "Build Model"
    bl_idname = "MOCAP_PT_build"
    bl_order = 3

    def draw(self, context):
        st = context.scene.mocap
        layout = self.layout
        draw_status(layout, *status.build_status(context.scene))
        col = layout.column()
        col.use_property_split = True
        col.prop(st, "subject_height_m")
        col.prop(st, "estimate_focal")
        col.prop(st, "bundle_adjust")
        col.prop(st, "stance_fit")
        op_button(layout, "mocap.build_intermediate_model", icon='MOD_MESHDEFORM')
        _missing_step(layout, "mocap.build_intermediate_model", "Calibration")


class MOCAP_PT_silhouettes(_Base, bpy.types.Panel):
    bl_label = "Silhouettes"
    bl_idname = "MOCAP_PT_silhouettes"
    bl_order = 4

    def draw(self, context):
        st = context.scene.mocap
        layout = self.layout
        draw_status(layout, *status.silhouettes_status(context.scene))
        col = layout.column()
        col.use_property_split = True
        col.prop(st, "silhouette_source")
        col.prop(st, "refine_iterations")
        op_button(layout, "mocap.refine_silhouettes", icon='MOD_SMOOTH')
        _missing_step(layout, "mocap.refine_silhouettes", "Silhouette refinement")


class MOCAP_PT_track(_Base, bpy.types.Panel):
    bl_label = "Track"
    bl_idname = "MOCAP_PT_track"
    bl_order = 5

    def draw(self, context):
        st = context.scene.mocap
        layout = self.layout
        draw_status(layout, *status.track_status(context.scene))
        row = layout.row(align=True)
        row.prop(st, "frame_start")
        row.prop(st, "frame_end")
        row = layout.row(align=True)
        row.prop(st, "track_arm_l", toggle=True)
        row.prop(st, "track_arm_r", toggle=True)
        col = layout.column()
        col.use_property_split = True
        col.prop(st, "initial_pose")
        col.prop(st, "apply_to_generic")
        op_button(layout, "mocap.track", icon='ANIM')
        _missing_step(layout, "mocap.track", "Tracking")
        layout.label(text="Assumes the torso stays still during the take", icon='INFO')


class MOCAP_PT_export(_Base, bpy.types.Panel):
    bl_label = "Export"
    bl_idname = "MOCAP_PT_export"
    bl_order = 6

    def draw(self, context):
        st = context.scene.mocap
        layout = self.layout
        draw_status(layout, *status.export_status(context.scene))
        col = layout.column()
        col.use_property_split = True
        col.prop(st, "export_format")
        col.prop(st, "output_dir")
        op_button(layout, "mocap.export", icon='EXPORT', format=st.export_format.lower())
        if st.last_report:
            layout.label(text=st.last_report)


classes = (MOCAP_PT_build, MOCAP_PT_silhouettes, MOCAP_PT_track, MOCAP_PT_export)
