"""Writing outputs safely: .blend files and reports go to a temporary file that is renamed into place,
so a killed run never leaves a half-written file at the output path."""
from __future__ import annotations

import json
import os
import tempfile

import numpy as np

import bpy


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, (set, tuple)):
        return list(o)
    if hasattr(o, "to_dict"):
        return o.to_dict()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def to_json(data) -> str:
    """``data`` as the indented JSON of the reports (numpy values converted; no NaN)."""
    return json.dumps(data, indent=1, default=_json_default, allow_nan=False)


def _default_mode() -> int:
    """Permission bits a plain ``open(path, "w")`` would give (0666 less the umask)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def write_json_atomic(path: str, data) -> str:
    """Write ``data`` as indented JSON to ``path`` via a temporary file + rename."""
    path = os.path.abspath(path)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=os.path.dirname(path))
    try:
        os.chmod(tmp, _default_mode())  # mkstemp makes 0600; a report is an ordinary output file
        with os.fdopen(fd, "w") as f:
            f.write(to_json(data))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def save_blend_atomic(path: str) -> str:
    """Save the current Blender data to ``path`` (temporary file in the same folder, then rename).

    Relative image paths are remapped for the final location (same folder as the temporary file).
    """
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    _make_paths_relative(folder)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".blend", dir=folder)
    os.close(fd)
    try:
        prefs = bpy.context.preferences.filepaths
        old = prefs.save_version
        prefs.save_version = 0
        try:
            bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True, relative_remap=True, compress=True)
        finally:
            prefs.save_version = old
        os.replace(tmp, path)
    except BaseException:
        for p in (tmp, tmp + "1"):
            if os.path.exists(p):
                os.unlink(p)
        raise
    return path


def _make_paths_relative(folder: str) -> None:
    """Store image and movie-clip paths relative to the output folder (``//...``)."""
    for coll in (bpy.data.images, bpy.data.movieclips):
        for item in coll:
            fp = getattr(item, "filepath", "")
            if not fp or fp.startswith("//") or getattr(item, "packed_file", None) is not None:
                continue
            absp = os.path.abspath(bpy.path.abspath(fp))
            try:
                rel = os.path.relpath(absp, folder)
            except ValueError:  # another drive on Windows
                continue
            item.filepath = "//" + rel.replace(os.sep, "/")
