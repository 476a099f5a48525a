"""Fixtures shared by the solver tests (helpers live in helpers.py)."""

import numpy as np
import pytest

import solver


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def hand():
    return solver.default_hand()
