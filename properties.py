"""Scene.mocap property tree (MOCAP_PG_*)."""
import bpy


class MOCAP_PG_state(bpy.types.PropertyGroup):
    """Per-scene Markerless Mocap state."""

    output_dir: bpy.props.StringProperty(name="Output folder", subtype='DIR_PATH', default="//mocap_out")


classes = (MOCAP_PG_state,)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.mocap = bpy.props.PointerProperty(type=MOCAP_PG_state)


def unregister():
    del bpy.types.Scene.mocap
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
