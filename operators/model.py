"""Operators: model step (the generic model)."""
import bpy

from ..mocap_addon.errors import MocapError


class MOCAP_OT_add_sample_rig(bpy.types.Operator):
    """Add the embedded MakeHuman body (CC0) as a rigged generic model."""

    bl_idname = "mocap.add_sample_rig"
    bl_label = "Add Sample Rig"
    bl_description = ("Add the embedded MakeHuman body (CC0, rigged, with the 32 default landmarks) "
                      "to the 'Mocap Generic' collection as the generic model")
    bl_options = {'REGISTER', 'UNDO'}

    use_active_collection: bpy.props.BoolProperty(
        name="Active Collection", default=False,
        description="Add to the active collection instead of 'Mocap Generic'")

    @classmethod
    def poll(cls, context):
        return context.scene is not None and (context.mode == 'OBJECT')

    def execute(self, context):
        from ..mocap_addon.blender import rig_builder

        scene = context.scene
        collection = None
        if self.use_active_collection and context.collection is not None:
            collection = context.collection
        try:
            arm, mesh = rig_builder.add_sample_rig(scene, collection=collection)
        except MocapError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        for o in context.selected_objects:
            o.select_set(False)
        arm.select_set(True)
        mesh.select_set(True)
        context.view_layer.objects.active = arm
        self.report({'INFO'}, f"Added {arm.name} ({len(mesh.data.vertices)} vertices, "
                              f"{len(arm.data.bones)} bones)")
        return {'FINISHED'}


classes = (MOCAP_OT_add_sample_rig,)
