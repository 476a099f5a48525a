"""Stage and build the iCap Blender extension: one zip per platform.

    .venv/bin/python tools/build_extension.py --out DIR [--platforms linux-x64 windows-x64 macos-arm64]

Stages DIR/stage/icap: the add-on (icap_addon/*, its sample data), ``solver/`` vendored as a
sub-package (the add-on imports it relatively), the top-level ``blender_manifest.toml`` with the
wheels listed, and ``wheels/``: the wheels Blender lacks (scipy, trimesh, c3d; numpy ships with
Blender), downloaded unmodified by pip for each platform.  Then runs Blender's own extension
builder (``blender_ext.py`` from the bpy wheel) to validate against Blender's tag list and build
with ``--split-platforms``.  Prints the zips it wrote.  Test-only code (the modules of
``tests/support``, and anything named ``test_*``) never reaches the stage: :func:`test_only_patterns`.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WHEELS = ["scipy==1.17.1", "trimesh==4.12.2", "c3d==0.6.0"]
PLATFORMS = {  # Blender platform -> pip platform tags (newest first)
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_14_0_arm64", "macosx_12_0_arm64", "macosx_11_0_arm64"],
}


def blender_ext_script():
    import importlib.util

    spec = importlib.util.find_spec("bpy")  # the builder ships inside the bpy wheel
    if spec is None or spec.origin is None:
        raise SystemExit("build_extension: bpy is not installed (pip install bpy==5.0.1)")
    base = Path(spec.origin).parent  # site-packages/bpy
    found = sorted(base.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    tags = sorted(base.glob("*/scripts/modules/_bpy_internal/extensions/tags.py"))
    if not found:
        raise SystemExit("build_extension: Blender's extension builder was not found in the bpy wheel")
    return found[-1], (tags[-1] if tags else None)


def download_wheels(dest, platforms):
    dest.mkdir(parents=True, exist_ok=True)
    for plat in platforms:
        args = [
            sys.executable,
            "-m",
            "pip",
            "download",
            "--quiet",
            "--only-binary=:all:",
            "--no-deps",
            "--python-version",
            "3.11",
            "--implementation",
            "cp",
            "-d",
            str(dest),
        ]
        for tag in PLATFORMS[plat]:
            args += ["--platform", tag]
        # pure-Python wheels (trimesh, c3d) come once; scipy once per platform
        subprocess.run(args + WHEELS, check=True)
    return sorted(p.name for p in dest.glob("*.whl"))


def test_only_patterns():
    """File-name patterns kept out of the extension: caches, test modules, and every module of the
    tests/support package (readers of other projects' test files, reference implementations)."""
    support = sorted(p.name for p in (ROOT / "tests" / "support").glob("*.py") if p.name != "__init__.py")
    return ["__pycache__", "*.pyc", "test_*.py", "conftest.py", *support]


def stage_sources(st):
    """Copy the add-on and the vendored solver into the stage folder ``st`` (no test-only code)."""
    if st.exists():
        shutil.rmtree(st)
    ignore = shutil.ignore_patterns(*test_only_patterns())
    shutil.copytree(ROOT / "icap_addon", st, ignore=ignore)
    shutil.copytree(ROOT / "solver", st / "solver", ignore=ignore)
    return st


def stage(out, platforms):
    st = stage_sources(out / "stage" / "icap")
    wheels = download_wheels(st / "wheels", platforms)
    manifest = (ROOT / "blender_manifest.toml").read_text()
    head, table, rest = manifest.partition("\n[")  # top-level keys go before the first table
    head += (
        "\n\nwheels = [\n"
        + "".join(f'  "./wheels/{w}",\n' for w in wheels)
        + "]\n"
        + "platforms = ["
        + ", ".join(f'"{p}"' for p in platforms)
        + "]\n"
    )
    manifest = head + table + rest
    manifest += '\n[build]\npaths_exclude_pattern = ["__pycache__/", "*.pyc", "/data/*.truth.npz"]\n'
    (st / "blender_manifest.toml").write_text(manifest)
    return st


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--platforms", nargs="+", default=list(PLATFORMS), choices=list(PLATFORMS))
    args = ap.parse_args(argv)
    out = args.out.resolve()
    st = stage(out, args.platforms)
    script, tags = blender_ext_script()
    tag_args = ["--valid-tags", str(tags)] if tags else []
    subprocess.run([sys.executable, str(script), "validate", *tag_args, str(st)], check=True)
    subprocess.run(
        [
            sys.executable,
            str(script),
            "build",
            "--source-dir",
            str(st),
            "--output-dir",
            str(out),
            "--split-platforms",
            *tag_args,
        ],
        check=True,
    )
    zips = sorted(out.glob("icap-*.zip"))
    for z in zips:
        print(f"built {z} ({z.stat().st_size / 2**20:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
