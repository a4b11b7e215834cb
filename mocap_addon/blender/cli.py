"""Registers the batch commands as ``blender -c markerless_mocap ...`` (Blender >= 4.2)."""
import bpy

_handle = None


def _run(argv):
    from . import batch
    return batch.main(list(argv))


def register():
    global _handle
    if hasattr(bpy.utils, "register_cli_command"):
        _handle = bpy.utils.register_cli_command("markerless_mocap", _run)


def unregister():
    global _handle
    if _handle is not None and hasattr(bpy.utils, "unregister_cli_command"):
        bpy.utils.unregister_cli_command(_handle)
    _handle = None
