"""The extension manifest passes Blender's own validator and the zip carries only the product.

Blender's validator is ``blender_ext.py validate`` from the bpy wheel, with ``--valid-tags``
pointing at Blender's tag list (``_bpy_internal/extensions/tags.py``, the list Blender itself
passes when it builds or installs).  No ``bpy`` import: the tools run as subprocesses.
"""
import importlib.util
import os
import re
import sys
import tomllib
import zipfile

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ext_build  # noqa: E402
from ext_build import ROOT, bpy_paths, fetch_wheels, run_ext  # noqa: E402

MANIFEST = os.path.join(ROOT, "blender_manifest.toml")


def _manifest():
    with open(MANIFEST, "rb") as fh:
        return tomllib.load(fh)


def test_manifest_passes_blenders_validator():
    tags = bpy_paths.valid_tags_file()
    proc = run_ext(["validate", "--valid-tags", tags, ROOT])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Success" in proc.stdout


def test_validator_checks_tags(tmp_path):
    """Control: with the same tag list, a tag Blender does not know is rejected."""
    with open(MANIFEST, encoding="utf-8") as fh:
        text = fh.read()
    bad = tmp_path / "pkg"
    bad.mkdir()
    (bad / "__init__.py").write_text("")
    (bad / "blender_manifest.toml").write_text(
        re.sub(r'^tags = \[.*\]$', 'tags = ["Animation", "Mocap Magic"]', text, flags=re.M))
    proc = run_ext(["validate", "--valid-tags", bpy_paths.valid_tags_file(), str(bad)])
    assert proc.returncode != 0
    assert "Mocap Magic" in proc.stdout + proc.stderr


def test_manifest_contract():
    m = _manifest()
    assert m["id"] == "markerless_mocap"
    assert m["type"] == "add-on"
    assert m["blender_version_min"] == "4.2.0"
    # Only cp311 wheels are shipped, so Blender 5.1 (Python 3.13) must be excluded.
    assert m["blender_version_max"] == "5.1.0"
    assert m["license"] == ["SPDX:GPL-3.0-or-later"]
    assert {"Animation", "Tracking"} <= set(m["tags"])
    assert m["permissions"]["files"].strip()
    assert set(m["platforms"]) == {"linux-x64", "windows-x64", "macos-arm64"}
    excl = m["build"]["paths_exclude_pattern"]
    for pat in ("/tests/", "/bench/", "/tools/", "__pycache__/", "/wheels/"):
        assert pat in excl


def test_wheels_match_pins_and_never_numpy():
    """The manifest bundles the requirements.txt pins of scipy and opencv for all three
    platforms, cp311 only, never numpy (offline check of what `make build` wrote)."""
    pins = fetch_wheels.read_pins()
    assert set(pins) == {"scipy", "opencv-contrib-python-headless"}
    problems = fetch_wheels.check_manifest(pins, list(fetch_wheels.PLATFORM_TAGS))
    assert problems == []
    names = [os.path.basename(w) for w in _manifest()["wheels"]]
    assert len(names) == 6
    assert not any(n.lower().startswith("numpy") for n in names)


def test_wheel_platforms_agree_with_blender():
    """Our filename->platform mapping (used to pick wheels) agrees with Blender's builder."""
    spec = importlib.util.spec_from_file_location("_blender_ext", bpy_paths.blender_ext_cli())
    ext = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ext)
    names = [os.path.basename(w) for w in _manifest()["wheels"]]
    for name in names:
        ours = fetch_wheels.wheel_platform(name)
        assert ext.blender_platform_compatible_with_wheel_platform_from_filepath(ours, name), name
        others = set(fetch_wheels.PLATFORM_TAGS) - {ours}
        assert not any(ext.blender_platform_compatible_with_wheel_platform_from_filepath(p, name)
                       for p in others), name


def test_zip_holds_only_the_product(tmp_path):
    """A zip built by Blender's builder leaves tests, benches, tools, venvs and caches out."""
    zpath = ext_build.build_zip(str(tmp_path), wheels="none")
    with zipfile.ZipFile(zpath) as zf:
        names = zf.namelist()
        manifest = zf.read("blender_manifest.toml").decode()
    assert "__init__.py" in names and "blender_manifest.toml" in names
    assert any(n.startswith("mocap_addon/") for n in names)
    assert any(n.startswith("sample_rigs/") for n in names)
    tops = {n.split("/", 1)[0] for n in names}
    for dev in ("tests", "bench", "tools", ".venv", ".ci", ".git", "wheels", "Makefile",
                "requirements.txt", "artifacts", "out", "dist", ".gitignore"):
        assert dev not in tops, dev
    assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
    assert "markerless_mocap" in manifest


@pytest.mark.skipif(not ext_build.linux_wheels_cached(),
                    reason="linux wheels not in ./wheels (run `make wheels` or `make build`)")
def test_split_zip_bundles_only_its_platforms_wheels(tmp_path):
    zpath = ext_build.build_zip(str(tmp_path), wheels="linux-x64")
    with zipfile.ZipFile(zpath) as zf:
        wheels = sorted(n for n in zf.namelist() if n.endswith(".whl"))
        generated = zf.read("blender_manifest.toml").decode()
    assert len(wheels) == 2
    assert all("manylinux" in w for w in wheels)
    assert any(w.startswith("wheels/scipy-") for w in wheels)
    assert any(w.startswith("wheels/opencv_contrib_python_headless-") for w in wheels)
    assert 'platforms = ["linux-x64"]' in generated
