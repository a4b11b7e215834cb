"""ARCHITECTURE.md §1: the engine (``mocap_addon/*.py``, not ``mocap_addon/blender/``) never
imports bpy / gpu / mathutils / bmesh and never imports from outside its package."""
import ast
import glob
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ENGINE = sorted(glob.glob(os.path.join(ROOT, "mocap_addon", "*.py")))
BLENDER_MODULES = {"bpy", "gpu", "mathutils", "bmesh", "bpy_extras", "bl_math", "blf", "aud"}


def test_engine_sources_do_not_import_blender():
    problems = []
    for path in ENGINE:
        name = os.path.relpath(path, ROOT)
        tree = ast.parse(open(path, encoding="utf-8").read(), filename=name)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] in BLENDER_MODULES:
                        problems.append(f"{name}:{node.lineno}: import {alias.name}")
            elif isinstance(node, ast.ImportFrom):
                if node.level == 0 and (node.module or "").split(".")[0] in BLENDER_MODULES:
                    problems.append(f"{name}:{node.lineno}: from {node.module} import ...")
                if node.level >= 2:
                    problems.append(f"{name}:{node.lineno}: relative import from outside the engine")
                if node.level == 1 and (node.module or "").split(".")[0] == "blender":
                    problems.append(f"{name}:{node.lineno}: engine imports the bridge")
    assert problems == []


def test_engine_imports_without_blender():
    """Importing every engine module in a fresh interpreter loads no Blender module."""
    mods = [f"mocap_addon.{os.path.splitext(os.path.basename(p))[0]}" for p in ENGINE
            if not p.endswith("__init__.py")]
    code = ("import importlib, sys\n"
            f"for m in {mods!r}: importlib.import_module(m)\n"
            f"bad = sorted(set(sys.modules) & set({sorted(BLENDER_MODULES)!r}))\n"
            "print('LOADED', bad)\n"
            "sys.exit(1 if bad else 0)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
