"""Test helper: load the repository root as the extension package and register it once.

The repo root is the extension package (``__init__.py`` registers properties, operators, panels);
tests import it under the name ``markerless_mocap`` the way Blender's extension loader would.
"""
import importlib.util
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PKG = "markerless_mocap"


def addon():
    """The registered extension package module (imported and registered on first call)."""
    import bpy  # noqa: F401 - bpy first, so the sandboxed user resources apply

    mod = sys.modules.get(PKG)
    if mod is None:
        spec = importlib.util.spec_from_file_location(PKG, os.path.join(ROOT, "__init__.py"),
                                                      submodule_search_locations=[ROOT])
        mod = importlib.util.module_from_spec(spec)
        sys.modules[PKG] = mod
        spec.loader.exec_module(mod)
    if not getattr(mod, "_test_registered", False):
        mod.register()
        mod._test_registered = True
    return mod


def submodule(name):
    """``markerless_mocap.<name>`` after registration (e.g. ``"mocap_addon.blender.views_io"``)."""
    addon()
    return importlib.import_module(f"{PKG}.{name}")


def fresh_scene():
    """Empty the current file (factory settings keep the registered classes) and return the scene."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene
