"""Helpers shared by the benchmarks: best-of-N wall-clock timing and a one-line ratio report.

Import this module before numpy: it limits BLAS to one thread, so that icap and its peers (MuJoCo,
quantecon's numba code: single-threaded) are compared on one core each.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

TESTS = Path(__file__).resolve().parents[1] / "tests"
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))  # the test support code and the shared-data location


def shared_data():
    """The shared data folder, from the one place that says where it is (tests/helpers.py)."""
    from helpers import SHARED_DATA

    return SHARED_DATA


def target(name, value, goal, met):
    """One machine-readable line per target: ``TARGET name=<...> value=<...> target=<...> met=<true|false>``."""
    print(f"TARGET name={name} value={value} target={goal} met={'true' if met else 'false'}")


def pin_one_core():
    """Run on one core where the OS allows it (the machines are shared; numbers are per core)."""
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass


def best_of(fn, repeat=7):
    """The result of the fastest of ``repeat`` calls of ``fn()`` and that call's wall-clock time (s):
    the least disturbed run."""
    best = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        if best is None or dt < best[1]:
            best = (out, dt)
    return best


def best_time(fn, repeat=7):
    """Best wall-clock time of ``fn()`` over ``repeat`` runs (s)."""
    return best_of(fn, repeat)[1]


def report(label, ours, peer_name, peer, unit="s", target=None):
    """Print ours against the peer with their ratio (ours / peer: < 1 means faster than the peer)."""
    ratio = ours / peer
    line = f"{label}: icap {ours:.4g} {unit}, {peer_name} {peer:.4g} {unit}, ratio icap/{peer_name} = {ratio:.3f}"
    if target is not None:
        line += f"  (target <= {target}: {'met' if ratio <= target else 'NOT met'})"
    print(line, flush=True)
    if target is not None:
        print(
            f"TARGET name={label.split(' (')[0].replace(' ', '_')}_ratio_vs_{peer_name} value={ratio:.3f} "
            f"target=<={target} met={'true' if ratio <= target else 'false'}",
            flush=True,
        )
    return ratio
