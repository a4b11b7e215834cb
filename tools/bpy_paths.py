"""Locate Blender's own extension tools inside an installed ``bpy`` wheel.

The ``bpy`` module ships the same extension command line Blender uses
(``bpy/<version>/scripts/addons_core/bl_pkg/cli/blender_ext.py``: ``build``, ``validate``,
``install-files``) and the list of valid extension tags
(``bpy/<version>/scripts/modules/_bpy_internal/extensions/tags.py``, which ``blender_ext.py
--valid-tags`` reads directly).  Nothing here imports ``bpy`` (importing it takes a second and
starts Blender); the files are found on disk.

Command line (used by the Makefile)::

    python tools/bpy_paths.py blender_ext     # prints the path of blender_ext.py
    python tools/bpy_paths.py tags            # prints the path of the valid-tags file
    python tools/bpy_paths.py scripts [VENV]  # prints bpy/<version>/scripts (of VENV if given)
"""
from __future__ import annotations

import glob
import importlib.util
import os
import sys

_EXT_CLI = os.path.join("addons_core", "bl_pkg", "cli", "blender_ext.py")
_TAGS = os.path.join("modules", "_bpy_internal", "extensions", "tags.py")


def bpy_package_dir(venv: str | None = None) -> str:
    """Directory of the installed ``bpy`` package.

    Parameters
    ----------
    venv : str or None
        A virtual environment folder (e.g. ``.venv42``); ``None`` means the running interpreter.

    Raises
    ------
    FileNotFoundError
        When no ``bpy`` package is installed there.
    """
    if venv is None:
        spec = importlib.util.find_spec("bpy")
        if spec is None or not spec.origin:
            raise FileNotFoundError(f"bpy is not installed for {sys.executable}")
        return os.path.dirname(spec.origin)
    hits = sorted(glob.glob(os.path.join(venv, "lib", "python3*", "site-packages", "bpy")))
    if not hits:
        raise FileNotFoundError(f"no bpy package in {venv}")
    return hits[-1]


def scripts_dir(venv: str | None = None) -> str:
    """``bpy/<major.minor>/scripts`` of the installed ``bpy`` (see :func:`bpy_package_dir`)."""
    root = bpy_package_dir(venv)
    hits = sorted(glob.glob(os.path.join(root, "[0-9]*.[0-9]*", "scripts")))
    if not hits:
        raise FileNotFoundError(f"no <version>/scripts folder in {root}")
    return hits[-1]


def blender_ext_cli(venv: str | None = None) -> str:
    """Path of Blender's extension command line ``blender_ext.py``."""
    path = os.path.join(scripts_dir(venv), _EXT_CLI)
    if not os.path.isfile(path):
        raise FileNotFoundError(path)
    return path


def valid_tags_file(venv: str | None = None) -> str:
    """Path of Blender's valid-tags list (a Python file ``blender_ext.py --valid-tags`` accepts)."""
    path = os.path.join(scripts_dir(venv), _TAGS)
    if not os.path.isfile(path):
        raise FileNotFoundError(path)
    return path


def main(argv: list[str]) -> int:
    what = argv[0] if argv else ""
    venv = argv[1] if len(argv) > 1 else None
    fn = {"blender_ext": blender_ext_cli, "tags": valid_tags_file, "scripts": scripts_dir}.get(what)
    if fn is None:
        print("usage: bpy_paths.py {blender_ext|tags|scripts} [VENV]", file=sys.stderr)
        return 2
    try:
        print(fn(venv))
    except FileNotFoundError as ex:
        print(f"bpy_paths: not found: {ex}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
