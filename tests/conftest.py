"""Shared pytest set-up.

* ``tests/engine``: plain numpy/scipy/cv2, must not import bpy.
* ``tests/blender``: the ``bpy`` module, with ``BLENDER_USER_RESOURCES`` sandboxed to a temporary
  folder (set before bpy is first imported) so nothing touches the developer's Blender config.
* Artifacts a person may want to look at go to ``artifacts/`` (``ARTIFACTS`` fixture).
"""
import os
import sys
import tempfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ARTIFACTS_DIR = os.path.join(ROOT, "artifacts")

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mocap_blender_user_"))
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
