"""Download the wheels the extension bundles and list them in ``blender_manifest.toml``.

Blender extensions cannot pip-install at run time; they ship their third-party modules as
``.whl`` files named in the manifest's ``wheels = [...]`` list, and Blender installs the ones that
match the user's platform.  We bundle **scipy** and **opencv-contrib-python-headless** (versions
pinned in ``requirements.txt``, the same ones the test suite runs) for the three platforms we
support, all CPython 3.11 (Blender 4.2-5.0).  numpy is never bundled: Blender ships its own.

Wheels are cached in ``./wheels/`` (git-ignored); a wheel already there is not downloaded again.
For each platform the *oldest* OS baseline that has a wheel is taken (e.g. macOS 12 before 14),
so the zip runs on as many machines as the pinned version allows.

Usage::

    python tools/fetch_wheels.py                 # fetch what is missing, rewrite the manifest list
    python tools/fetch_wheels.py --check         # offline: manifest list == what the pins need?
    python tools/fetch_wheels.py --platform linux-x64   # only one platform (repeatable)
    python tools/fetch_wheels.py --platform linux-x64 --download-only   # cache only (make test)
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANIFEST = os.path.join(ROOT, "blender_manifest.toml")
REQUIREMENTS = os.path.join(ROOT, "requirements.txt")
WHEEL_DIR = os.path.join(ROOT, "wheels")

PACKAGES = ("scipy", "opencv-contrib-python-headless")
NEVER = ("numpy",)
PYTHON_VERSION = "3.11"
ABI = "cp311"

# Blender platform -> pip --platform tags, oldest OS baseline first.
PLATFORM_TAGS = {
    "linux-x64": ("manylinux2014_x86_64", "manylinux_2_17_x86_64", "manylinux_2_28_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_11_0_arm64", "macosx_12_0_arm64", "macosx_13_0_arm64",
                    "macosx_14_0_arm64"),
}


def normalize(name: str) -> str:
    """Wheel-filename form of a project name (PEP 427/503): ``opencv_contrib_python_headless``."""
    return re.sub(r"[-_.]+", "_", name).lower()


def read_pins(path: str = REQUIREMENTS) -> dict[str, str]:
    """``{project: version}`` for the bundled packages, from ``name==version`` lines.

    Raises
    ------
    SystemExit
        When a bundled package is not pinned with ``==`` in the requirements file.
    """
    pins = {}
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            m = re.match(r"^\s*([A-Za-z0-9_.-]+)\s*==\s*([^\s;#]+)", line)
            if m:
                pins[m.group(1).lower()] = m.group(2)
    missing = [p for p in PACKAGES if p not in pins]
    if missing:
        raise SystemExit(f"fetch_wheels: {path} must pin {', '.join(missing)} with '=='")
    return {p: pins[p] for p in PACKAGES}


def wheel_platform(filename: str) -> str | None:
    """Blender platform (``linux-x64`` ...) a wheel filename is for, or ``None``.

    Follows Blender's own mapping (``blender_ext.py``): ``manylinux*/musllinux*`` -> linux,
    ``win`` -> windows, ``macosx`` -> macos; ``x86_64/amd64`` -> x64; ``arm64`` -> arm64.
    A compressed tag set (``a.b``) counts for each platform it names.
    """
    tags = filename[:-4].split("-")[-1].split(".")
    out = set()
    for tag in tags:
        if tag.startswith(("manylinux", "musllinux", "linux")) and tag.endswith("x86_64"):
            out.add("linux-x64")
        elif tag == "win_amd64":
            out.add("windows-x64")
        elif tag.startswith("macosx") and tag.endswith(("arm64", "universal2")):
            out.add("macos-arm64")
    return sorted(out)[0] if out else None


def cached_wheel(project: str, version: str, platform: str, wheel_dir: str = WHEEL_DIR) -> str | None:
    """Filename of a cached cp311 wheel of ``project==version`` for ``platform``, or ``None``."""
    if not os.path.isdir(wheel_dir):
        return None
    prefix = f"{normalize(project)}-{version}-"
    hits = sorted(
        f for f in os.listdir(wheel_dir)
        if f.startswith(prefix) and f.endswith(".whl")
        and f.split("-")[-2] in (ABI, "abi3") and wheel_platform(f) == platform
    )
    return hits[0] if hits else None


def download(project: str, version: str, platform: str, wheel_dir: str = WHEEL_DIR) -> str:
    """Download one wheel with pip (binary only, no dependencies) and return its filename.

    Tries the platform's tags from the oldest OS baseline up and keeps the first that pip finds.

    Raises
    ------
    SystemExit
        When no tag of the platform has a wheel of that version.
    """
    os.makedirs(wheel_dir, exist_ok=True)
    errors = []
    for tag in PLATFORM_TAGS[platform]:
        with tempfile.TemporaryDirectory(dir=wheel_dir) as tmp:
            cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "-q",
                   "--no-deps", "--only-binary=:all:", "--platform", tag,
                   "--python-version", PYTHON_VERSION, "--implementation", "cp", "--abi", ABI,
                   "-d", tmp, f"{project}=={version}"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            got = [f for f in os.listdir(tmp) if f.endswith(".whl")]
            if proc.returncode == 0 and got:
                name = got[0]
                if wheel_platform(name) != platform:
                    errors.append(f"{tag}: pip picked {name}")
                    continue
                os.replace(os.path.join(tmp, name), os.path.join(wheel_dir, name))
                return name
            errors.append(f"{tag}: " + (proc.stderr.strip().splitlines() or ["no wheel"])[-1])
    raise SystemExit(f"fetch_wheels: no {platform} wheel for {project}=={version}:\n  "
                     + "\n  ".join(errors))


def manifest_wheels(text: str) -> list[str]:
    """The entries of the ``wheels = [...]`` list in manifest text."""
    m = re.search(r"^wheels\s*=\s*\[(.*?)\]", text, flags=re.S | re.M)
    if m is None:
        return []
    return re.findall(r'"([^"]+)"', m.group(1))


def write_manifest_wheels(wheels: list[str], path: str = MANIFEST) -> bool:
    """Replace the manifest's ``wheels = [...]`` list (keeping everything else); True if changed."""
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    body = "".join(f'  "./wheels/{w}",\n' for w in sorted(wheels))
    new_block = f"wheels = [\n{body}]"
    if re.search(r"^wheels\s*=\s*\[.*?\]", text, flags=re.S | re.M):
        new = re.sub(r"^wheels\s*=\s*\[.*?\]", lambda _m: new_block, text, count=1,
                     flags=re.S | re.M)
    else:
        # Before the first table, so the key stays top-level.
        i = text.find("\n[")
        i = len(text) if i < 0 else i + 1
        new = text[:i] + new_block + "\n\n" + text[i:]
    if new == text:
        return False
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(new)
    return True


def check_manifest(pins: dict[str, str], platforms: list[str], path: str = MANIFEST) -> list[str]:
    """Problems with the manifest's wheel list (empty when it bundles exactly what the pins need)."""
    with open(path, encoding="utf-8") as fh:
        listed = manifest_wheels(fh.read())
    problems = []
    names = [os.path.basename(w) for w in listed]
    for w in listed:
        if not w.startswith("./wheels/"):
            problems.append(f"{w}: wheels must live in ./wheels/")
    for n in names:
        if any(n.startswith(normalize(p) + "-") for p in NEVER):
            problems.append(f"{n}: numpy must never be bundled (Blender ships its own)")
        elif n.split("-")[-2] not in (ABI, "abi3"):
            problems.append(f"{n}: not a {ABI} wheel")
    for project, version in pins.items():
        prefix = f"{normalize(project)}-{version}-"
        for platform in platforms:
            if not any(n.startswith(prefix) and wheel_platform(n) == platform for n in names):
                problems.append(f"no {platform} wheel of {project}=={version} in the manifest")
        for n in names:
            if n.startswith(normalize(project) + "-") and not n.startswith(prefix):
                problems.append(f"{n}: not the pinned {project}=={version}")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--platform", action="append", choices=sorted(PLATFORM_TAGS),
                    help="only this Blender platform (repeatable; default: all)")
    ap.add_argument("--check", action="store_true",
                    help="do not download; exit 1 if the manifest list does not match the pins")
    ap.add_argument("--download-only", action="store_true",
                    help="fill the ./wheels cache but leave the manifest as it is")
    args = ap.parse_args(argv)
    platforms = args.platform or list(PLATFORM_TAGS)
    pins = read_pins()

    if args.check:
        problems = check_manifest(pins, platforms)
        for p in problems:
            print(f"fetch_wheels: {p}", file=sys.stderr)
        return 1 if problems else 0

    wheels = []
    for project, version in pins.items():
        for platform in platforms:
            name = cached_wheel(project, version, platform)
            if name is None:
                print(f"fetch_wheels: downloading {project}=={version} for {platform}", flush=True)
                name = download(project, version, platform)
            else:
                print(f"fetch_wheels: cached {name}")
            wheels.append(name)
    if args.download_only:
        return 0
    if args.platform:
        # Keep the other platforms' entries when fetching a subset.
        with open(MANIFEST, encoding="utf-8") as fh:
            keep = [os.path.basename(w) for w in manifest_wheels(fh.read())
                    if wheel_platform(os.path.basename(w)) not in platforms]
        wheels = keep + wheels
    changed = write_manifest_wheels(wheels)
    print(f"fetch_wheels: {len(wheels)} wheels listed in blender_manifest.toml"
          + (" (updated)" if changed else " (unchanged)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
