"""Stepping sequences of contact LCPs, as a synthesis run poses them, for the LCP tests and benchmark."""

from __future__ import annotations

import numpy as np

__all__ = ["perturbed_sequence"]


def perturbed_sequence(M, q, rng, steps, size, rows=None):
    """A synthesis-like sequence from a DART contact LCP, n = 10 nc ordered [normal | 8 friction | λ]:
    the symmetric PSD contact-compliance block (``rows``, default the first 9 nc) drifts by small PSD
    terms, q drifts there; the friction-cone rows (μ, the E couplings) stay as they are, as they do
    from step to step in a simulation."""
    rows = np.arange(9 * len(q) // 10) if rows is None else np.asarray(rows)
    m = len(rows)
    block = np.ix_(rows, rows)
    for _ in range(steps):
        S = rng.normal(size=(m, 2))
        M = M.copy()
        M[block] += size * np.abs(M[block]).max() * (S @ S.T) / m
        q = q.copy()
        q[rows] += size * np.abs(q).max() * rng.normal(size=m)
        yield M, q
