"""Operators (thin: read properties, call the bridge, report). One module per workflow step."""
import importlib

import bpy

# Each module defines ``classes`` (a tuple of bpy classes); order follows the workflow.
_MODULE_NAMES = ("model", "views", "landmarks", "build", "refine", "track", "export")


def _classes():
    out = []
    for name in _MODULE_NAMES:
        mod = importlib.import_module(f".{name}", __name__)
        out.extend(getattr(mod, "classes", ()))
    return tuple(out)


classes = _classes()
register, unregister = bpy.utils.register_classes_factory(classes)
