"""Test helper: load the repository root as the extension package and register it once.

The repo root is the extension package (``__init__.py`` registers properties, operators, panels);
tests import it under the name ``markerless_mocap`` the way Blender's extension loader would.
"""
import importlib
import os

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PKG = "markerless_mocap"


def addon():
    """The registered extension package module (imported and registered on first call)."""
    import bpy  # noqa: F401 - bpy first, so the sandboxed user resources apply

    from mocap_addon.blender.batch import ROOT_PACKAGE, load_root_package

    assert ROOT_PACKAGE == PKG
    mod = load_root_package()  # the same loader the batch CLI uses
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
