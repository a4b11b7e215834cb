"""Panels and UI lists (3D View sidebar, tab "Mocap"). One module per workflow step.

Also installs the viewport overlay draw handler (``mocap_addon.blender.overlay``); shaders are
created on first draw, never here.
"""
import importlib

import bpy

# Each module defines ``classes`` (a tuple of bpy classes); order follows the workflow.
_MODULE_NAMES = ("main", "pipeline")


def _classes():
    out = []
    for name in _MODULE_NAMES:
        mod = importlib.import_module(f".{name}", __name__)
        out.extend(getattr(mod, "classes", ()))
    return tuple(out)


classes = _classes()
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    from ..mocap_addon.blender import overlay
    overlay.register()


def unregister():
    from ..mocap_addon.blender import overlay
    overlay.unregister()
    _unregister_classes()
