#!/usr/bin/env python3.11
"""Set up the project's environment from nothing and run one job in it (stdlib only).

    python3.11 tools/bootstrap.py demo     # the main job on the embedded default
    python3.11 tools/bootstrap.py test     # every test (pytest), extra arguments go to pytest
    python3.11 tools/bootstrap.py lint     # ruff check (the rules in pyproject.toml)
    python3.11 tools/bootstrap.py format-check   # ruff format --check

Creates ``.venv`` next to this repository's pyproject.toml on first use (or when pyproject.toml
changed), installs the project with its pinned dependencies and test extras (bpy 5.0.1 included),
then runs the job with the venv's Python.  The exit code is the job's.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / ".venv"
STAMP = VENV / "icap-installed.sha256"
JOBS = {
    "demo": ["tools/demo.py"],
    "test": ["-m", "pytest"],
    "lint": ["-m", "ruff", "check", "."],
    "format-check": ["-m", "ruff", "format", "--check", "."],
}


def venv_python():
    return VENV / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def ensure_env():
    if sys.version_info[:2] != (3, 11):
        sys.exit(
            f"bootstrap: Python 3.11 is required (bpy 5.0.1 is built for it); this is "
            f"{sys.version.split()[0]} at {sys.executable}"
        )
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if STAMP.exists() and STAMP.read_text().strip() == want and venv_python().exists():
        return
    if not venv_python().exists():
        print(f"bootstrap: creating {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True, clear=True).create(VENV)
    py = str(venv_python())
    print("bootstrap: installing icap and its pinned dependencies (first run downloads bpy, ~370 MB)", flush=True)
    subprocess.run([py, "-m", "pip", "install", "--quiet", "--upgrade", "pip"], check=True)
    subprocess.run([py, "-m", "pip", "install", "--quiet", "-e", f"{ROOT}[test]"], check=True)
    STAMP.write_text(want)


def main(argv):
    if not argv or argv[0] not in JOBS:
        sys.exit(f"usage: python3.11 tools/bootstrap.py {{{'|'.join(JOBS)}}} [args...]")
    ensure_env()
    cmd = [str(venv_python()), *JOBS[argv[0]], *argv[1:]]
    return subprocess.run(cmd, cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
