"""The extension as users get it: staged, validated and built by Blender's own builder, installed
from the zip into fresh user folders, and the workflow run from the installed copy (subprocesses)."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))
import build_extension  # noqa: E402
from support import MODULES as SUPPORT_MODULES  # noqa: E402  (tests/support: the test-only modules)


def _test_only(names):
    """The names (paths in a zip or a folder) that are test-only code."""
    return [n for n in names if Path(n).name in SUPPORT_MODULES or Path(n).name.startswith("test_") or "tests/" in n]


def test_the_stage_holds_no_test_only_module(tmp_path):
    """The staged sources (what the zip is built from) have the add-on and the solver, and none of the
    modules of tests/support (which the test rig itself lists), even if one were put back in solver/."""
    stray = ROOT / "solver" / "lcp_files.py"
    assert not stray.exists(), "solver/lcp_files.py is back: it belongs in tests/support"
    assert set(SUPPORT_MODULES) <= set(build_extension.test_only_patterns())
    st = build_extension.stage_sources(tmp_path / "icap")
    names = [str(p.relative_to(tmp_path)) for p in st.rglob("*") if p.is_file()]
    assert "icap/solver/synthesis.py" in names and "icap/operators.py" in names
    assert _test_only(names) == []


@pytest.mark.slow
def test_built_linux_zip_installs_and_runs_the_workflow(tmp_path, linux_zip):
    zip_path, log = linux_zip
    assert "Success parsing TOML" in log  # Blender's validator ran
    with zipfile.ZipFile(zip_path) as z:
        names = z.namelist()
    assert any(n.endswith("solver/synthesis.py") for n in names)
    assert _test_only(names) == [], _test_only(names)
    run = subprocess.run(
        [sys.executable, str(Path(__file__).with_name("installed_workflow.py")), str(zip_path), "--scenes"],
        capture_output=True,
        text=True,
        timeout=3000,
        cwd=tmp_path,
    )
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-3000:]
    assert "OK vendored solver" in out and "OK workflow from the installed extension" in out
    assert "OK scenes on the installed extension" in out  # test_scenes and the rig tests, on the installed copy
