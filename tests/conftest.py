"""Fixtures shared by the solver tests (helpers live in helpers.py).

BLAS runs on one thread (set before numpy loads): a threaded BLAS sums in an order that depends on
the machine's cores, and the glove IK, whose sweep can follow a finger into another local minimum
along a valley of nearly equal fits, then ends differently on machines that differ only in that
(measured: a little finger of one synthetic subject held at its PIP limit with threads, not without).
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import solver  # noqa: E402


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def hand():
    return solver.default_hand()
