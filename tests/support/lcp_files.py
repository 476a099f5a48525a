"""Readers for LCP test-problem files written by other projects (data only; nothing is evaluated).

* Siconos numerics LCP files (``.dat``): n, a NumericsMatrix (dense column-major, sparse-block, or
  CSparse text), then q.  Siconos 2-D frictional-contact files: d, nc, W, q, μ, turned into an LCP
  by the construction of Siconos' ``fc2d_tolcp``.
* DART contact-LCP dumps: ``ctNA.txt`` (stacked comma-separated matrices) with ``ctNb.txt`` (one q
  per row).

Each reader returns float arrays (scipy.sparse for CSparse matrices) and raises ValueError naming the
file on malformed content.  Test-only: used by tests/test_lcp.py and benchmarks/lcp.py, not shipped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.sparse

__all__ = ["read_siconos_lcp", "read_siconos_fc2d", "fc2d_to_lcp", "read_dart_lcps"]


class _Tokens:
    """Whitespace-separated tokens of a text file, with the line structure kept for CSparse text."""

    def __init__(self, path):
        self.path = Path(path)
        self.lines = self.path.read_text().splitlines()
        self.line = 0
        self.buf = []

    def _fill(self):
        while not self.buf:
            if self.line >= len(self.lines):
                raise ValueError(f"{self.path}: unexpected end of file")
            self.buf = self.lines[self.line].split()[::-1]
            self.line += 1

    def next(self):
        self._fill()
        return self.buf.pop()

    def int(self, what):
        tok = self.next()
        try:
            return int(tok)
        except ValueError:
            raise ValueError(f"{self.path}: expected an integer for {what}, found {tok!r}") from None

    def floats(self, count, what):
        out = np.empty(count)
        for k in range(count):
            tok = self.next()
            try:
                out[k] = float(tok)
            except ValueError:
                raise ValueError(f"{self.path}: expected a number in {what}, found {tok!r}") from None
        return out

    def rest_of_line(self):
        self.buf = []
        text = self.lines[self.line] if self.line < len(self.lines) else ""
        self.line += 1
        return text


def _numerics_matrix(tok, limit=30000):
    """A Siconos NumericsMatrix: storage 0 (dense, column-major), 1 (sparse block), 2 (CSparse text)."""
    storage = tok.int("storage type")
    m, n = tok.int("rows"), tok.int("columns")
    if not (0 < m <= limit and 0 < n <= limit):
        raise ValueError(f"{tok.path}: matrix size {m} x {n} is outside 1..{limit}")
    if storage == 0:
        m2, n2 = tok.int("rows"), tok.int("columns")
        if (m2, n2) != (m, n):
            raise ValueError(f"{tok.path}: dense matrix declares {m2} x {n2} after {m} x {n}")
        return tok.floats(m * n, "the dense matrix").reshape(n, m).T.copy()
    if storage == 1:
        tok.int("number of blocks")
        nbr, nbc = tok.int("block rows"), tok.int("block columns")
        row_end = np.array([tok.int("block row ends") for _ in range(nbr)])
        col_end = np.array([tok.int("block column ends") for _ in range(nbc)])
        f1, f2 = tok.int("filled1"), tok.int("filled2")
        row_ptr = np.array([tok.int("block row pointer") for _ in range(f1)])
        col_idx = np.array([tok.int("block column index") for _ in range(f2)])
        row_start = np.concatenate([[0], row_end[:-1]])
        col_start = np.concatenate([[0], col_end[:-1]])
        A = np.zeros((m, n))
        for br in range(nbr):
            for k in range(row_ptr[br], row_ptr[br + 1]):
                if tok.int("block number") != k:
                    raise ValueError(f"{tok.path}: sparse-block matrix blocks out of order at block {k}")
                bc = col_idx[k]
                r0, r1, c0, c1 = row_start[br], row_end[br], col_start[bc], col_end[bc]
                A[r0:r1, c0:c1] = tok.floats((r1 - r0) * (c1 - c0), f"block {k}").reshape(c1 - c0, r1 - r0).T
        return A
    if storage == 2:
        tok.int("sparse origin")
        tok.rest_of_line()
        header = tok.rest_of_line()
        if "CSparse" in header:
            header = tok.rest_of_line()
        rows, cols, vals = [], [], []
        col = None
        while tok.line < len(tok.lines):
            text = tok.lines[tok.line].strip()
            parts = text.replace(":", " ").split()
            if text.startswith("col ") and len(parts) >= 2:
                col = int(parts[1])
            elif len(parts) == 2 and col is not None and ":" in text:
                try:
                    rows.append(int(parts[0]))
                    vals.append(float(parts[1]))
                except ValueError:
                    raise ValueError(f"{tok.path}: bad sparse entry on line {tok.line + 1}: {text!r}") from None
                cols.append(col)
            else:
                break
            tok.line += 1
        if rows and (max(rows) >= m or max(cols) >= n or min(rows) < 0):
            raise ValueError(f"{tok.path}: sparse entry outside the declared {m} x {n}")
        return scipy.sparse.csr_array((vals, (rows, cols)), shape=(m, n))
    raise ValueError(f"{tok.path}: unknown NumericsMatrix storage type {storage}")


def read_siconos_lcp(path):
    """A Siconos LCP file -> (M (n, n), q (n,))."""
    tok = _Tokens(path)
    n = tok.int("n")
    M = _numerics_matrix(tok)
    if M.shape != (n, n):
        raise ValueError(f"{path}: matrix is {M.shape}, expected ({n}, {n})")
    return M, tok.floats(n, "q")


def read_siconos_fc2d(path):
    """A Siconos 2-D frictional-contact file -> (W (2nc, 2nc), q (2nc,), mu (nc,))."""
    tok = _Tokens(path)
    d, nc = tok.int("dimension"), tok.int("number of contacts")
    if d != 2:
        raise ValueError(f"{path}: dimension {d}, expected a 2-D problem")
    W = _numerics_matrix(tok)
    if W.shape != (2 * nc, 2 * nc):
        raise ValueError(f"{path}: W is {W.shape}, expected ({2 * nc}, {2 * nc})")
    return W, tok.floats(2 * nc, "q"), tok.floats(nc, "mu")


def fc2d_to_lcp(W, q, mu):
    """Siconos' fc2d_tolcp: three LCP unknowns per contact, (n = 3 nc).

    Column 3j = [W_NN − μ_i W_NT; W_TN − μ_i W_TT; 2 μ_i δ_ij], column 3j+1 = [W_NT; W_TT; −δ_ij],
    column 3j+2 = [0; δ_ij; 0] (rows of contact i), q = [q_N; q_T; 0] per contact.  W dense or
    scipy.sparse (then M is sparse too).
    """
    nc = len(mu)
    sparse = scipy.sparse.issparse(W)
    if sparse:
        W = scipy.sparse.csr_array(W)
    WNN, WNT = W[0::2, 0::2], W[0::2, 1::2]
    WTN, WTT = W[1::2, 0::2], W[1::2, 1::2]
    mu = np.asarray(mu, dtype=float)
    I = scipy.sparse.eye_array(nc) if sparse else np.eye(nc)
    Mu = scipy.sparse.diags_array(mu) if sparse else np.diag(mu)
    blocks = [[WNN - Mu @ WNT, WNT, None], [WTN - Mu @ WTT, WTT, I], [2 * Mu, -I, None]]
    if sparse:
        Mb = scipy.sparse.block_array(blocks, format="csr")
    else:
        Z = np.zeros((nc, nc))
        Mb = np.block([[Z if b is None else b for b in row] for row in blocks])
    # block order (N, T, λ) -> interleaved per contact (3i, 3i+1, 3i+2)
    perm = (np.arange(3)[None, :] * nc + np.arange(nc)[:, None]).reshape(-1)
    M = Mb[perm][:, perm]
    qq = np.zeros(3 * nc)
    qq[0::3], qq[1::3] = q[0::2], q[1::2]
    return M, qq


def read_dart_lcps(a_path, b_path):
    """DART dumps: ctNA.txt (S stacked (n, n) matrices) and ctNb.txt (S rows of q) -> list of (M, q)."""
    A = np.loadtxt(a_path, delimiter=",", ndmin=2)
    B = np.loadtxt(b_path, delimiter=",", ndmin=2)
    S, n = B.shape
    if A.shape != (S * n, n):
        raise ValueError(f"{a_path}: {A.shape} does not hold {S} matrices of {n} x {n} (from {b_path})")
    return [(A[k * n : (k + 1) * n], B[k]) for k in range(S)]
