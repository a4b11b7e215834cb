"""Helpers for ``test_cli.py``: run ``mocap_addon/blender/batch.py`` in a subprocess, edit job files,
and dump a saved .blend's contents (run as a script: ``python cli_util.py dump FILE.blend``).

No bpy at import time: the test process never opens the .blend files itself.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BATCH = os.path.join("mocap_addon", "blender", "batch.py")
HERE = os.path.abspath(__file__)

BOOT = f"""
import importlib, importlib.util, os, sys
ROOT = {ROOT!r}
sys.path.insert(0, ROOT)
spec = importlib.util.spec_from_file_location("markerless_mocap", os.path.join(ROOT, "__init__.py"),
                                              submodule_search_locations=[ROOT])
mod = importlib.util.module_from_spec(spec)
sys.modules["markerless_mocap"] = mod
spec.loader.exec_module(mod)
batch = importlib.import_module("markerless_mocap.mocap_addon.blender.batch")
pipeline = importlib.import_module("markerless_mocap.mocap_addon.blender.pipeline")
output = importlib.import_module("markerless_mocap.mocap_addon.blender.output")
"""
"""Prelude for wrapper scripts: imports the repo root as ``markerless_mocap`` the way ``batch.py`` does
as a script, and binds ``batch``, ``pipeline``, ``output`` so a test can patch them before ``batch.main``."""


def env(resources):
    """The subprocess environment: ``BLENDER_USER_RESOURCES`` sandboxed to ``resources``."""
    e = dict(os.environ)
    e["BLENDER_USER_RESOURCES"] = str(resources)
    e.pop("PYTHONPATH", None)
    return e


def run_cli(args, resources, timeout=240):
    """``python mocap_addon/blender/batch.py ARGS`` from the repo root -> CompletedProcess (text)."""
    return subprocess.run([sys.executable, BATCH] + [str(a) for a in args], cwd=ROOT, env=env(resources),
                          capture_output=True, text=True, timeout=timeout)


def popen_cli(args, resources):
    """Start ``batch.py ARGS`` with stderr piped (line-buffered text) for kill tests."""
    return subprocess.Popen([sys.executable, BATCH] + [str(a) for a in args], cwd=ROOT, env=env(resources),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, bufsize=1)


def run_wrapper(body, resources, tmpdir, timeout=240):
    """Run ``BOOT + body`` as a script (``body`` patches things, then calls ``batch.main``)."""
    path = os.path.join(str(tmpdir), "cli_wrapper_script.py")
    with open(path, "w") as f:
        f.write(BOOT + "\n" + body)
    return subprocess.run([sys.executable, path], cwd=ROOT, env=env(resources), capture_output=True, text=True,
                          timeout=timeout)


def error_lines(stderr):
    """Lines of ``stderr`` our CLI wrote about the failure (progress lines ``[mocap ...]`` and Blender's
    own chatter such as EGL notices are not counted)."""
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("[mocap ")
            and not ln.startswith("EGL Error")]


def edit_json(src, dst, fn):
    """Load job file ``src``, apply ``fn(doc)`` (in place or returning a new doc), write ``dst``."""
    with open(src) as f:
        doc = json.load(f)
    new = fn(doc)
    with open(dst, "w") as f:
        json.dump(doc if new is None else new, f, indent=1)
    return dst


def dump_blend(path, resources, timeout=180):
    """Open ``path`` with bpy in a subprocess and return :func:`_dump`'s dict."""
    r = subprocess.run([sys.executable, HERE, "dump", str(path)], cwd=ROOT, env=env(resources),
                       capture_output=True, text=True, timeout=timeout)
    for ln in r.stdout.splitlines():
        if ln.startswith("DUMP:"):
            return json.loads(ln[5:])
    raise AssertionError(f"dump of {path} failed (rc {r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}")


def tmp_leftovers(folder):
    """Temporary files a save left in ``folder`` (``.tmp-*``)."""
    return sorted(n for n in os.listdir(folder) if n.startswith(".tmp-"))


# ---------------------------------------------------------------------------- the dump (in bpy)
def _fcurve_frames(obj):
    """``{"data_path[index]": [frames]}`` of ``obj``'s action (layered actions on >= 4.4, else legacy)."""
    ad = obj.animation_data
    if not ad or not ad.action:
        return {}
    act = ad.action
    fcs = []
    if hasattr(act, "layers") and len(act.layers):
        slot = getattr(ad, "action_slot", None)
        for layer in act.layers:
            for strip in layer.strips:
                for cb in strip.channelbags:
                    if slot is None or cb.slot == slot:
                        fcs += list(cb.fcurves)
    elif hasattr(act, "fcurves"):
        fcs = list(act.fcurves)
    return {f"{fc.data_path}[{fc.array_index}]": [float(k.co[0]) for k in fc.keyframe_points] for fc in fcs}


def _dump(path):
    import bpy
    import numpy as np

    sys.path.insert(0, ROOT)
    from mocap_addon.rig import load_sample_rig

    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(path))
    sample = load_sample_rig()
    res = {"collections": {c.name: sorted(o.name for o in c.all_objects) for c in bpy.data.collections},
           "objects": {}, "images": {i.name: i.filepath for i in bpy.data.images if i.filepath}}
    for o in bpy.data.objects:
        d = {"type": o.type, "mocap_view": o.get("mocap_view"), "parent": o.parent.name if o.parent else None,
             "collections": sorted(c.name for c in o.users_collection)}
        if o.type == "CAMERA":
            d["backgrounds"] = [b.image.filepath if b.image else None for b in o.data.background_images]
            d["backgrounds_exist"] = [bool(b.image) and os.path.isfile(bpy.path.abspath(b.image.filepath))
                                      for b in o.data.background_images]
        elif o.type == "MESH":
            co = np.empty(len(o.data.vertices) * 3)
            o.data.vertices.foreach_get("co", co)
            co = co.reshape(-1, 3)
            d["n_verts"] = len(co)
            d["armature"] = [m.object.name for m in o.modifiers if m.type == 'ARMATURE' and m.object]
            if len(co) == len(sample.verts):
                world = np.asarray(o.matrix_world)
                cw = co @ world[:3, :3].T + world[:3, 3]
                d["max_dev_from_sample_m"] = float(np.abs(cw - sample.verts).max())
        elif o.type == "ARMATURE":
            fc = _fcurve_frames(o)
            d["n_fcurves"] = len(fc)
            d["keyed_frames"] = sorted({f for v in fc.values() for f in v})
            d["keyed_bones"] = sorted({k.split('"')[1] for k in fc if k.startswith("pose.bones[")})
        res["objects"][o.name] = d
    return res


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "dump":
    print("DUMP:" + json.dumps(_dump(sys.argv[2])), flush=True)
