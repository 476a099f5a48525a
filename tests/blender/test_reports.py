"""Long reports reach the user whole: Blender cuts a report of about 1 kB ("... truncated")."""

import pytest

pytest.importorskip("bpy")

from icap_addon.operators import REPORT_LIMIT, report_long  # noqa: E402


class _Op:
    def __init__(self):
        self.lines = []

    def report(self, level, text):
        self.lines.append((level, text))


def test_a_long_issue_is_reported_in_parts_with_nothing_lost():
    clauses = [f"proxies [{i}, {i + 1}] were still being taken out by joint_{i}.flex at the end" for i in range(60)]
    text = "iCap: " + "; ".join(clauses)
    assert len(text) > 3 * REPORT_LIMIT
    op = _Op()
    report_long(op, {"WARNING"}, text)
    parts = [t for _, t in op.lines]
    assert len(parts) >= 4 and all(level == {"WARNING"} for level, _ in op.lines)
    assert all(len(p) <= REPORT_LIMIT + len("iCap (cont.): ") for p in parts)
    assert all(p.startswith("iCap (cont.): ") for p in parts[1:])
    rebuilt = parts[0] + "".join(" " + p.removeprefix("iCap (cont.): ") for p in parts[1:])
    assert rebuilt == text
    short = _Op()
    report_long(short, {"INFO"}, "iCap: done")
    assert short.lines == [({"INFO"}, "iCap: done")]


class _Layout:
    """What a panel's draw writes, for a headless test (Blender draws no panels without a window)."""

    def __init__(self):
        self.labels = []

    def label(self, text="", icon="NONE"):
        self.labels.append(text)

    def box(self):
        return self

    def prop(self, *args, **kwargs):
        pass

    def operator(self, *args, **kwargs):
        pass


def test_the_last_imports_issues_stay_listed_in_the_capture_panel(empty_scene, tmp_path, capfd):
    """A report leaves the status bar; the issues of the last import stay in the Capture panel, each
    whole (wrapped at spaces), the same the report said; a clean re-import and Clear remove them."""
    from types import SimpleNamespace

    import bpy
    import scenes as sc

    import solver
    from icap_addon import panels

    take = solver.load_take(sc.SAMPLE, solver.default_hand())
    path = tmp_path / "cut.trc"
    solver.io.write_trc(path, take.capture, units="mm")
    path.write_text(path.read_text().rstrip("\n"))  # no final line break: an issue
    hand = sc.add_hand()
    capfd.readouterr()
    assert bpy.ops.icap.import_capture(filepath=str(path)) == {"FINISHED"}
    said = capfd.readouterr().out
    issues = panels.import_issues(hand)
    assert any("does not end with a line break" in i for i in issues)
    assert all(i in said.replace("\n", " ") or i[:80] in said for i in issues), (issues, said)
    layout = _Layout()
    panels.ICAP_PT_capture.draw(SimpleNamespace(layout=layout), bpy.context)
    shown = " ".join(layout.labels)
    assert all(" ".join(panels.wrapped(i)) in shown for i in issues)
    assert max(len(t) for t in layout.labels) <= 80
    assert bpy.ops.icap.clear() == {"FINISHED"}
    assert panels.import_issues(hand) == []
