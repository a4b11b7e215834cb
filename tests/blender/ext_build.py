"""Helpers for the packaging tests: build the extension zip with Blender's own builder.

Not a test module (pytest collects ``test_*.py`` only); imported by ``test_manifest.py`` and
``test_install.py``.  Nothing here imports ``bpy``: Blender's ``blender_ext.py`` runs as a
subprocess, the way ``make build`` runs it.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "tools"))

import bpy_paths  # noqa: E402  (tools/bpy_paths.py)
import fetch_wheels  # noqa: E402  (tools/fetch_wheels.py)

# Top-level entries never copied into the scratch source tree (environments, caches, outputs).
# tests/, bench/, tools/ ARE copied, so the manifest's exclude patterns are really exercised.
_SKIP_TOP = {".git", ".venv", ".venv42", "wheels", "dist", "out", "build", "artifacts",
             ".pytest_cache", ".cache", ".gl", "shared"}


def run_ext(args: list[str], venv: str | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run Blender's ``blender_ext.py ARGS`` (of ``venv``'s bpy, default the running one)."""
    cmd = [sys.executable, bpy_paths.blender_ext_cli(venv), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def copy_source(dst: str, wheels: str = "none") -> str:
    """Copy the extension source into ``dst`` and set its manifest's wheel list.

    Parameters
    ----------
    dst : str
        Empty or non-existing folder.
    wheels : {"none", "linux-x64"}
        ``"none"``: build without bundled wheels (fast, offline).  ``"linux-x64"``: keep the
        manifest's linux wheels, linked from the ``./wheels`` cache (they must be there).

    Returns
    -------
    str
        ``dst``.
    """
    def ignore(directory, names):
        skip = {n for n in names if n == "__pycache__" or n.endswith(".pyc")}
        if os.path.abspath(directory) == ROOT:
            skip |= {n for n in names if n in _SKIP_TOP}
        return skip

    shutil.copytree(ROOT, dst, ignore=ignore, dirs_exist_ok=True)
    manifest = os.path.join(dst, "blender_manifest.toml")
    with open(manifest, encoding="utf-8") as fh:
        listed = fetch_wheels.manifest_wheels(fh.read())
    keep = []
    if wheels == "linux-x64":
        keep = [os.path.basename(w) for w in listed
                if fetch_wheels.wheel_platform(os.path.basename(w)) == "linux-x64"]
        os.makedirs(os.path.join(dst, "wheels"), exist_ok=True)
        for name in keep:
            src = os.path.join(ROOT, "wheels", name)
            if not os.path.isfile(src):
                raise FileNotFoundError(f"{src} (run `make wheels`)")
            os.symlink(src, os.path.join(dst, "wheels", name))
    elif wheels != "none":
        raise ValueError(wheels)
    fetch_wheels.write_manifest_wheels(keep, path=manifest)
    return dst


def linux_wheels_cached() -> bool:
    """True when every linux-x64 wheel the manifest lists is in ``./wheels``."""
    with open(os.path.join(ROOT, "blender_manifest.toml"), encoding="utf-8") as fh:
        listed = [os.path.basename(w) for w in fetch_wheels.manifest_wheels(fh.read())]
    linux = [w for w in listed if fetch_wheels.wheel_platform(w) == "linux-x64"]
    return bool(linux) and all(os.path.isfile(os.path.join(ROOT, "wheels", w)) for w in linux)


def build_zip(tmpdir: str, wheels: str = "none") -> str:
    """Build the extension zip with Blender's builder from a scratch copy; return its path.

    With ``wheels="linux-x64"`` the build uses ``--split-platforms`` (as ``make build`` does)
    and returns the linux-x64 zip.

    Raises
    ------
    AssertionError
        With the builder's output, when the build fails.
    """
    src = copy_source(os.path.join(tmpdir, "src"), wheels=wheels)
    out = os.path.join(tmpdir, "dist")
    os.makedirs(out, exist_ok=True)
    args = ["build", "--valid-tags", bpy_paths.valid_tags_file(), "--source-dir", src,
            "--output-dir", out]
    if wheels != "none":
        args.append("--split-platforms")
    proc = run_ext(args)
    assert proc.returncode == 0, f"blender_ext build failed:\n{proc.stdout}\n{proc.stderr}"
    zips = sorted(f for f in os.listdir(out) if f.endswith(".zip"))
    if wheels == "linux-x64":
        zips = [z for z in zips if re.search(r"linux_x64\.zip$", z)]
    assert len(zips) == 1, f"expected one zip, got {zips}"
    return os.path.join(out, zips[0])
