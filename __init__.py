# SPDX-License-Identifier: GPL-3.0-or-later
"""Markerless Mocap — Blender extension entry point: registration only."""

_modules = None


def _load():
    global _modules
    if _modules is None:
        from . import properties, operators, panels
        from .mocap_addon.blender import cli
        _modules = (properties, operators, panels, cli)
    return _modules


def register():
    for m in _load():
        m.register()


def unregister():
    for m in reversed(_load()):
        m.unregister()
