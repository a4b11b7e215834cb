"""Operators: refine step (thesis ch. 5-6) — the final subject model from the silhouettes."""
import bpy

from ..mocap_addon.errors import MocapError


class MOCAP_OT_refine_silhouettes(bpy.types.Operator):
    """Refine the intermediate model against the subject's silhouettes in every calibrated view"""

    bl_idname = "mocap.refine_silhouettes"
    bl_label = "Refine with Silhouettes"
    bl_description = ("Match the intermediate model's silhouettes to the masks (or automatically segmented "
                      "photos) of the calibrated views and deform skin and skeleton into a new subject model; "
                      "writes per-view overlay images to the output folder")
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        scene = context.scene
        st = getattr(scene, "mocap", None)
        if st is None:
            return False
        has_inter = (st.intermediate_armature is not None and st.intermediate_mesh is not None) or any(
            o.get("mocap_generated") == "intermediate" for o in scene.objects)
        n_views = sum(1 for v in st.views if v.camera is not None and (v.calibrated or v.camera_given))
        return has_inter and n_views >= 2

    def execute(self, context):
        from ..mocap_addon.blender import refine_io

        if context.object is not None and context.object.mode != 'OBJECT':
            bpy.ops.object.mode_set(mode='OBJECT')
        try:
            rep = refine_io.refine_in_scene(context.scene)
        except MocapError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        errs = [v["error_final_px"] for v in rep["views"].values()]
        before = [v["error_intermediate_px"] for v in rep["views"].values()]
        self.report({'INFO'}, f"{rep['subject_armature']}: silhouette error {sum(before) / len(before):.2f} -> "
                              f"{sum(errs) / len(errs):.2f} px over {len(errs)} views, {rep['centres']} "
                              f"correspondences, {rep['seconds']:.1f} s; overlays in the output folder")
        return {'FINISHED'}


classes = (MOCAP_OT_refine_silhouettes,)
