"""The extension installs, enables, works and disables the way a user installs it.

Each test builds the zip with Blender's builder (``blender_ext.py build``, as ``make build``),
then runs ``install_check.py`` in a FRESH interpreter (the bpy module under test) with its own empty
``BLENDER_USER_RESOURCES``: Blender's "Install from Disk" operator installs and enables it, every
operator / panel / property group the package declares (its own ``classes`` tuples, so the test
follows as classes are added) must be registered, ``mocap.add_sample_rig`` runs, and after
disabling nothing of ours is left registered.  A subprocess keeps other tests' bpy state clean.

Variants:

* bpy 5.0.1, zip without wheels — always runs (fast, offline).
* bpy 5.0.1, linux-x64 zip with the bundled scipy / opencv wheels — runs when they are cached in
  ``./wheels`` (``make test`` fetches them); checks Blender installed them.
* bpy 4.2 LTS (``.venv42``, from ``make test-compat``), linux-x64 zip with wheels; ``.venv42`` has
  no scipy / cv2 of its own and Blender 4.2's numpy 1.24.3, so the extension must run on the
  bundled wheels.  Skips when ``.venv42`` does not exist.
"""
import json
import os
import subprocess
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ext_build  # noqa: E402
from ext_build import ROOT  # noqa: E402

CHECK = os.path.join(os.path.dirname(os.path.abspath(__file__)), "install_check.py")
PY42 = os.path.abspath(os.environ.get("MOCAP_COMPAT_PYTHON")
                       or os.path.join(ROOT, ".venv42", "bin", "python"))

needs_wheels = pytest.mark.skipif(
    not ext_build.linux_wheels_cached(),
    reason="linux-x64 wheels not cached in ./wheels (make test / make wheels fetch them)")


@pytest.fixture(scope="module")
def zip_plain(tmp_path_factory):
    return ext_build.build_zip(str(tmp_path_factory.mktemp("build_plain")), wheels="none")


@pytest.fixture(scope="module")
def zip_linux(tmp_path_factory):
    return ext_build.build_zip(str(tmp_path_factory.mktemp("build_linux")), wheels="linux-x64")


def run_install_check(python, zip_path, tmp_path, *extra):
    """Run install_check.py under ``python`` in a sandbox; return its RESULT dict."""
    user = tmp_path / "blender_user"
    user.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([python, CHECK, zip_path, *extra], capture_output=True, text=True,
                          env=env, timeout=300, cwd=str(tmp_path))
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"install check failed under {python}:\n{out[-6000:]}"
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert lines, out
    return json.loads(lines[-1][len("RESULT "):])


def _common(info):
    assert "mocap.add_sample_rig" in info["operators"]
    assert "MOCAP_PG_state" in info["property_groups"]
    assert info["ran"]["operator"] == "mocap.add_sample_rig"
    assert info["ran"]["bones"] > 0 and info["ran"]["vertices"] > 0


def test_install_enable_disable_bpy50(zip_plain, tmp_path):
    info = run_install_check(sys.executable, zip_plain, tmp_path)
    assert info["blender"].startswith("5.0")
    assert info["cli_registered"] is True  # Blender >= 4.2 has register_cli_command
    _common(info)


@needs_wheels
def test_install_with_bundled_wheels_bpy50(zip_linux, tmp_path):
    info = run_install_check(sys.executable, zip_linux, tmp_path, "--expect-wheels", "scipy,cv2")
    assert info["blender"].startswith("5.0")
    got = " ".join(info["wheels_installed"])
    assert "scipy-" in got and "opencv_contrib_python_headless-" in got
    _common(info)


@pytest.mark.skipif(not os.path.exists(PY42),
                    reason=".venv42 (bpy 4.2.23) not created; run `make test-compat` to test 4.2 LTS")
@needs_wheels
def test_install_enable_disable_bpy42(zip_linux, tmp_path):
    info = run_install_check(PY42, zip_linux, tmp_path, "--expect-wheels", "scipy,cv2",
                             "--provided-by-wheels")
    assert info["blender"].startswith("4.2")
    assert info["bundled_modules"]["numpy"].startswith("1.24")
    _common(info)


def test_install_check_catches_leftovers(tmp_path):
    """Control: a package whose unregister() forgets its classes fails the same check."""
    src = ext_build.copy_source(str(tmp_path / "src"), wheels="none")
    init = os.path.join(src, "__init__.py")
    with open(init, encoding="utf-8") as fh:
        text = fh.read()
    with open(init, "w", encoding="utf-8") as fh:
        fh.write(text + "\n\ndef unregister():  # test control: leaves everything registered\n"
                        "    pass\n")
    out = tmp_path / "dist"
    out.mkdir()
    proc = ext_build.run_ext(["build", "--valid-tags", ext_build.bpy_paths.valid_tags_file(),
                              "--source-dir", src, "--output-dir", str(out)])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (zip_path,) = [str(p) for p in out.glob("*.zip")]
    user = tmp_path / "blender_user"
    user.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    proc = subprocess.run([sys.executable, CHECK, zip_path], capture_output=True, text=True,
                          env=env, timeout=300, cwd=str(tmp_path))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "still registered after disable" in proc.stdout
