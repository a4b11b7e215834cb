"""Shared pytest set-up.

* ``tests/engine``: plain numpy/scipy/cv2, must not import bpy.
* ``tests/blender``: the ``bpy`` module, with ``BLENDER_USER_RESOURCES`` sandboxed to a temporary
  folder (set before bpy is first imported) so nothing touches the developer's Blender config.
* Artifacts a person may want to look at go to ``artifacts/`` (``ARTIFACTS`` fixture).
"""
import atexit
import os
import shutil
import sys
import tempfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ARTIFACTS_DIR = os.path.join(ROOT, "artifacts")

# Always a fresh, empty folder (never the developer's own Blender config, even if their shell sets
# BLENDER_USER_RESOURCES); MOCAP_TEST_USER_RESOURCES names a folder to keep for debugging.
if os.environ.get("MOCAP_TEST_USER_RESOURCES"):
    os.environ["BLENDER_USER_RESOURCES"] = os.environ["MOCAP_TEST_USER_RESOURCES"]
else:
    _sandbox = tempfile.mkdtemp(prefix="mocap_blender_user_")
    os.environ["BLENDER_USER_RESOURCES"] = _sandbox
    atexit.register(shutil.rmtree, _sandbox, ignore_errors=True)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


@pytest.fixture(scope="session")
def artifacts():
    os.makedirs(ARTIFACTS_DIR, exist_ok=True)
    return ARTIFACTS_DIR


@pytest.fixture(scope="session")
def sample_rig():
    from mocap_addon.rig import load_sample_rig
    return load_sample_rig()
