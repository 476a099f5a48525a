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
