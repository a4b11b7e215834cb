"""Install, enable, use and disable the extension zip the way a user does — in a fresh process.

Run by ``test_install.py`` with the interpreter of the bpy under test (``.venv`` for 5.0.1,
``.venv42`` for 4.2 LTS) and ``BLENDER_USER_RESOURCES`` pointing at an empty folder::

    python tests/blender/install_check.py ZIP [--expect-wheels scipy,cv2] [--provided-by-wheels]

Prints one JSON line (prefixed ``RESULT ``) with what it found and exits 0 when every check
passed; on a failed check it prints the reason and exits 1.  It uses only Blender's own extension
machinery: ``bpy.ops.extensions.package_install_files`` (Edit > Preferences > Get Extensions >
Install from Disk) and ``bpy.ops.preferences.addon_disable``.
"""
import argparse
import glob
import json
import os
import sys

PKG_ID = "markerless_mocap"
REPO = "user_default"
MODULE = f"bl_ext.{REPO}.{PKG_ID}"
RUN_OPERATOR = "add_sample_rig"


class CheckFailed(Exception):
    pass


def check(cond, msg):
    if not cond:
        raise CheckFailed(msg)


def mocap_types(bpy):
    return sorted(n for n in dir(bpy.types) if n.startswith("MOCAP_"))


def use_bundled_modules(site):
    """Import scipy and cv2 and check they come from the wheels Blender installed (``site``) and
    work with Blender's numpy.  Only meaningful where the interpreter has no scipy/cv2 of its own."""
    import numpy as np
    import cv2
    import scipy
    from scipy.optimize import least_squares
    from scipy.spatial import cKDTree

    for mod in (scipy, cv2):
        check(os.path.realpath(mod.__file__).startswith(os.path.realpath(site)),
              f"{mod.__name__} imported from {mod.__file__}, not from the bundled wheel in {site}")
    idx = cKDTree(np.eye(3)).query([0.9, 0.1, 0.0])[1]
    check(idx == 0, f"cKDTree nearest neighbour is {idx}, expected 0")
    fit = least_squares(lambda x: x - 3.0, x0=[0.0])
    check(abs(fit.x[0] - 3.0) < 1e-8, f"least_squares gave {fit.x}")
    R, _ = cv2.Rodrigues(np.array([0.0, 0.0, np.pi / 2]))
    check(np.allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-9), f"cv2.Rodrigues gave {R}")
    return {"numpy": np.__version__, "scipy": scipy.__version__, "cv2": cv2.__version__}


def run(zip_path, expect_wheels, provided_by_wheels=False):
    import bpy
    import addon_utils  # noqa: F401  (Blender's add-on machinery; import proves it is there)

    info = {"blender": ".".join(map(str, bpy.app.version)), "python": sys.version.split()[0]}
    user = os.environ.get("BLENDER_USER_RESOURCES", "")
    check(user and os.path.isdir(user), "BLENDER_USER_RESOURCES must name an existing folder")
    repos = {r.module: r.directory for r in bpy.context.preferences.extensions.repos}
    check(REPO in repos, f"no '{REPO}' extension repository (have {sorted(repos)})")
    check(os.path.realpath(repos[REPO]).startswith(os.path.realpath(user)),
          f"user repository {repos[REPO]} is not inside the sandbox {user}")

    check(mocap_types(bpy) == [], f"MOCAP_ classes registered before install: {mocap_types(bpy)}")
    check(not hasattr(bpy.types.Scene, "mocap"), "Scene.mocap exists before install")

    # -- install + enable, as "Install from Disk" does ------------------------------------------
    result = bpy.ops.extensions.package_install_files(
        filepath=os.path.abspath(zip_path), repo=REPO, enable_on_install=True)
    check(result == {'FINISHED'}, f"package_install_files returned {result}")
    installed = os.path.join(repos[REPO], PKG_ID)
    check(os.path.isfile(os.path.join(installed, "blender_manifest.toml")),
          f"nothing installed at {installed}")
    check(MODULE in bpy.context.preferences.addons, f"{MODULE} not enabled after install")
    pkg = sys.modules.get(MODULE)
    check(pkg is not None, f"{MODULE} not imported after enabling")
    check(not os.path.isdir(os.path.join(installed, "tests")), "tests/ was installed")

    # -- everything the package declares got registered ------------------------------------------
    ops = list(pkg.operators.classes)
    panels = list(pkg.panels.classes)
    props = list(pkg.properties.classes)
    check(len(ops) >= 1, "the package declares no operators")
    check(len(props) >= 1, "the package declares no property groups")
    declared = ops + panels + props
    missing = [c.__name__ for c in declared if not c.is_registered]
    check(not missing, f"declared but not registered: {missing}")
    op_ids = []
    for cls in ops:
        cat, _, name = cls.bl_idname.partition(".")
        check(cat == "mocap", f"{cls.__name__}.bl_idname {cls.bl_idname!r} is not mocap.*")
        getattr(bpy.ops.mocap, name).get_rna_type()  # raises if not reachable through bpy.ops
        op_ids.append(cls.bl_idname)
    check(sorted(op_ids) == sorted(f"mocap.{n}" for n in dir(bpy.ops.mocap)),
          f"bpy.ops.mocap {sorted(dir(bpy.ops.mocap))} != declared {sorted(op_ids)}")
    for cls in panels:
        check(hasattr(bpy.types, cls.__name__), f"panel {cls.__name__} not in bpy.types")
    prop = bpy.types.Scene.bl_rna.properties.get("mocap")
    check(prop is not None and prop.type == 'POINTER', "Scene.mocap pointer not registered")
    check(prop.fixed_type.identifier in {c.__name__ for c in props},
          f"Scene.mocap points to {prop.fixed_type.identifier}")
    check(bpy.context.scene.mocap is not None, "scene.mocap not readable")
    cli = pkg.mocap_addon.blender.cli
    if hasattr(bpy.utils, "register_cli_command"):
        check(cli._handle is not None, "CLI command not registered (Blender has register_cli_command)")
    info.update(operators=sorted(op_ids), panels=sorted(c.__name__ for c in panels),
                property_groups=sorted(c.__name__ for c in props),
                cli_registered=cli._handle is not None)

    # -- bundled wheels were installed by Blender ------------------------------------------------
    if expect_wheels:
        site = glob.glob(os.path.join(user, "extensions", ".local", "lib", "python3*", "site-packages"))
        check(site, "no extensions/.local site-packages: Blender installed no wheels")
        found = sorted(os.listdir(site[0]))
        for mod in expect_wheels:
            check(mod in found, f"bundled module {mod} not installed into {site[0]} ({found})")
        check("numpy" not in found, "numpy was installed from the extension (never bundle it)")
        info["wheels_installed"] = [f for f in found if f.endswith(".dist-info")]
        if provided_by_wheels:
            info["bundled_modules"] = use_bundled_modules(site[0])

    # -- one operator, as a button press ---------------------------------------------------------
    check(RUN_OPERATOR in dir(bpy.ops.mocap), f"mocap.{RUN_OPERATOR} is not registered")
    before = {o.name for o in bpy.data.objects}
    op = getattr(bpy.ops.mocap, RUN_OPERATOR)
    check(op.poll(), f"mocap.{RUN_OPERATOR}.poll() is False in a default scene")
    result = op()
    check(result == {'FINISHED'}, f"mocap.{RUN_OPERATOR} returned {result}")
    new = [bpy.data.objects[n] for n in {o.name for o in bpy.data.objects} - before]
    arms = [o for o in new if o.type == 'ARMATURE']
    meshes = [o for o in new if o.type == 'MESH']
    check(len(arms) == 1 and len(meshes) == 1, f"expected one new armature + mesh, got {new}")
    mesh = meshes[0]
    check(any(m.type == 'ARMATURE' and m.object == arms[0] for m in mesh.modifiers),
          "the new mesh is not deformed by the new armature")
    info["ran"] = {"operator": f"mocap.{RUN_OPERATOR}", "bones": len(arms[0].data.bones),
                   "vertices": len(mesh.data.vertices)}

    # -- disable: nothing left behind ------------------------------------------------------------
    bpy.ops.preferences.addon_disable(module=MODULE)
    check(MODULE not in bpy.context.preferences.addons, f"{MODULE} still enabled")
    still = [c.__name__ for c in declared if c.is_registered]
    check(not still, f"still registered after disable: {still}")
    check(mocap_types(bpy) == [], f"MOCAP_ types left in bpy.types: {mocap_types(bpy)}")
    check(dir(bpy.ops.mocap) == [], f"operators left in bpy.ops.mocap: {dir(bpy.ops.mocap)}")
    check("mocap" not in bpy.types.Scene.bl_rna.properties, "Scene.mocap left after disable")
    check(cli._handle is None, "CLI command left registered after disable")
    return info


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("zip")
    ap.add_argument("--expect-wheels", default="",
                    help="comma-separated modules Blender must have installed from bundled wheels")
    ap.add_argument("--provided-by-wheels", action="store_true",
                    help="also import the --expect-wheels modules and check they come from the "
                         "bundled wheels (use with an interpreter that has no scipy/cv2)")
    args = ap.parse_args(argv)
    expect = [m for m in args.expect_wheels.split(",") if m]
    try:
        info = run(args.zip, expect, args.provided_by_wheels)
    except CheckFailed as ex:
        print(f"CHECK FAILED: {ex}", flush=True)
        return 1
    print("RESULT " + json.dumps(info), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
