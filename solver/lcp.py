"""Lemke's complementary pivoting method for the linear complementarity problem (notes §7.1.3).

Find z, w in R^n with

    w = M z + q,   w >= 0,   z >= 0,   wᵀ z = 0.

Lemke adds an artificial variable z0 with a covering vector d > 0 (default e = 1) and follows the path
of almost-complementary bases of ``I w − M z − d z0 = q`` from the ray at z0 = max(−q/d) until z0
leaves the basis (a solution) or the path runs off along a secondary ray.  The basis is kept as its
explicit inverse B⁻¹ (rank-one updates per pivot, a fresh factorisation every so often); a pivot costs
two O(n²) operations.

Degeneracy: ratio-test ties are broken lexicographically on the rows of B⁻¹ (the lexicographic
perturbation q + (ε, ε², …)), which rules out cycling; among tied rows the artificial variable leaves
first, since that ends the path at a solution.  Tolerances scale with the size and norm of the data.

Every claimed solution is recomputed from its basis by a fresh solve with one step of iterative
refinement and checked against the original M and q,
``max|min(z, M z + q)| <= 1e-8 (1 + max|q|)`` (``LCPResult.residual``); it is never reported solved
otherwise.  On a secondary ray the method is restarted with other positive covering vectors (which
solves some problems that defeat the covering vector e) and then from a few random complementary
bases (which solves bimatrix games, where every path from the standard ray fails); if all end on
rays, a linear program decides whether {z >= 0, M z + q >= 0} is empty (status ``infeasible``: no solution
exists) or not (status ``ray``: Lemke could not find one, though one may exist).

Warm start: the basis of a previous solve (``LCPResult.basis``, True where z_i rather than w_i is
basic) is tried first; if it is still feasible for the new (M, q) the answer costs one solve and zero
pivots, otherwise Lemke starts from it with the covering vector ``B e`` (so that B⁻¹ d = e), and falls
back to a cold start if that basis is singular or its path fails.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse

__all__ = ["LCPResult", "lemke", "lcp_residual", "MAX_DENSE_SIZE"]

#: Largest n the dense method accepts: beyond it B⁻¹ alone is hundreds of MB and a path of ~n pivots
#: of O(n²) each takes hours; such problems need a sparse or iterative solver.
MAX_DENSE_SIZE = 4096

_EPS = np.finfo(float).eps


@dataclass
class LCPResult:
    """The outcome of :func:`lemke`.

    z, w : (n,) the solution and w = M z + q (the last iterate when not successful).
    success : True only when the residual check against the original M, q passed.
    status : "solved" | "ray" | "max_iter" | "numerical" | "infeasible".
    message : what happened, in words.
    nit : number of pivots (over all attempts).
    basis : (n,) bool, True where z_i is basic; pass back as ``warm_start``.
    residual : max|min(z, M z + q)| against the original data.
    warm_started : whether the returned answer came from the warm-start basis.
    """

    z: np.ndarray
    w: np.ndarray
    success: bool
    status: str
    message: str
    nit: int
    basis: np.ndarray
    residual: float = np.inf
    warm_started: bool = False
    attempts: list = field(default_factory=list)


def lcp_residual(M, q, z):
    """max|min(z, M z + q)|: zero exactly at a solution (negative z, negative w and z_i w_i > 0 all count)."""
    return float(np.max(np.abs(np.minimum(z, M @ z + q)), initial=0.0))


def _check_input(M, q):
    if scipy.sparse.issparse(M):
        n = M.shape[0]
        if M.shape != (n, n):
            raise ValueError(f"lemke: M must be a square matrix, got shape {M.shape}")
        q = np.asarray(q, dtype=float)
        if n > MAX_DENSE_SIZE:                    # answered from the sparse matrix, never densified
            return M, q
        M = M.toarray()
    M = np.asarray(M, dtype=float)
    q = np.asarray(q, dtype=float)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"lemke: M must be a square matrix, got shape {M.shape}")
    if q.shape != (M.shape[0],):
        raise ValueError(f"lemke: q has shape {q.shape}, expected ({M.shape[0]},) to match M {M.shape}")
    if not np.all(np.isfinite(M.data if scipy.sparse.issparse(M) else M)):
        raise ValueError("lemke: M contains NaN or inf")
    if not np.all(np.isfinite(q)):
        raise ValueError("lemke: q contains NaN or inf")
    return M, q


class _Path:
    """One run of Lemke's method: the basis, B⁻¹, the basic values, and the pivots along the path.

    Variables are numbered 0..n-1 for w, n..2n-1 for z, 2n for z0; the column of w_i is e_i, of z_i
    is −M[:, i], of z0 is −d.  ``basic[r]`` is the variable basic in row r.
    """

    def __init__(self, M, q, d, basic, Binv):
        self.M, self.q, self.d = M, q, d
        self.n = len(q)
        self.basic = basic
        self.Binv = Binv
        self.x = Binv @ q
        self.nit = 0
        self.since_refactor = 0
        self.refactor_every = 50 + self.n // 4
        scale = max(1.0, np.abs(M).max(initial=0.0), np.abs(d).max())
        self.zero_tol = 1e3 * _EPS * self.n * scale

    def column(self, var):
        n = self.n
        if var < n:
            a = np.zeros(n)
            a[var] = 1.0
            return a
        if var < 2 * n:
            return -self.M[:, var - n]
        return -self.d

    def basis_matrix(self):
        return np.column_stack([self.column(v) for v in self.basic])

    def refactor(self):
        """Recompute B⁻¹ and the basic values from the basis columns (clears accumulated round-off)."""
        B = self.basis_matrix()
        self.Binv = np.linalg.inv(B)
        self.x = self.Binv @ self.q
        self.x += self.Binv @ (self.q - B @ self.x)       # one step of iterative refinement
        self.since_refactor = 0

    def pivot(self, r, entering, col):
        """Entering variable replaces the one basic in row r; col = B⁻¹ a_entering."""
        t = self.x[r] / col[r]
        self.x -= t * col
        self.x[r] = t
        row = self.Binv[r] / col[r]
        col = col.copy()
        col[r] -= 1.0
        self.Binv -= np.outer(col, row)          # B⁻¹ ← (I − (col − e_r) e_rᵀ / col_r) B⁻¹
        leaving = self.basic[r]
        self.basic[r] = entering
        self.nit += 1
        self.since_refactor += 1
        if self.since_refactor >= self.refactor_every:
            self.refactor()
        return leaving

    def lexmin_row(self, rows, col, prefer=None):
        """Among ``rows`` (tied in the ratio test), the one whose row of [x, B⁻¹] / col is lexicographically
        smallest; the row where ``prefer`` is basic wins outright."""
        if prefer is not None:
            for r in rows:
                if self.basic[r] == prefer:
                    return r
        rows = np.asarray(rows)
        for j in range(self.n):
            if len(rows) == 1:
                break
            v = self.Binv[rows, j] / col[rows]
            vmin = v.min()
            rows = rows[v <= vmin + self.zero_tol * max(1.0, abs(vmin))]
        return int(rows[0])

    def ratio_test(self, col):
        """The row that blocks an increase of the entering variable (None: unblocked, a ray)."""
        pos = np.flatnonzero(col > self.zero_tol * max(1.0, np.abs(col).max()))
        if len(pos) == 0:
            return None
        ratios = np.maximum(self.x[pos], 0.0) / col[pos]
        rmin = ratios.min()
        tied = pos[ratios <= rmin + self.zero_tol * (1.0 + rmin)]
        if len(tied) == 1:
            return int(tied[0])
        return self.lexmin_row(tied, col, prefer=2 * self.n)


def _solution_from_basis(M, q, basic):
    """z, w of a complementary basis by a fresh LU solve with one refinement step (None if singular)."""
    n = len(q)
    B = np.zeros((n, n))
    for r, v in enumerate(basic):
        if v < n:
            B[v, r] = 1.0
        else:
            B[:, r] = -M[:, v - n]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            lu = scipy.linalg.lu_factor(B, check_finite=False)
    except (ValueError, np.linalg.LinAlgError):
        return None
    if np.any(np.abs(np.diag(lu[0])) <= _EPS * n * max(1.0, np.abs(B).max())):
        return None
    x = scipy.linalg.lu_solve(lu, q, check_finite=False)
    x += scipy.linalg.lu_solve(lu, q - B @ x, check_finite=False)
    z = np.zeros(n)
    for r, v in enumerate(basic):
        if v >= n:
            z[v - n] = x[r]
    z = np.maximum(z, 0.0)                     # basic values within round-off of zero
    return z, M @ z + q


def _run_path(M, q, d, basic, Binv, max_iter):
    """Lemke's path from an initial basis whose basic values are B⁻¹ q (some negative).

    Returns (status, path): status "solved" (z0 left), "ray", "max_iter" or "numerical" (no negative
    basic value to start from).
    """
    n = len(q)
    path = _Path(M, q, d, basic, Binv)
    # First pivot: z0 enters with column −d.  x(z0) = B⁻¹q + z0 B⁻¹d (B⁻¹d = d, or e from a warm
    # basis: positive), so the leaving row is the most negative x_r / (B⁻¹d)_r; with the perturbed
    # x(ε) = B⁻¹(q + (ε, ε², …)) ties go to the lexicographically smallest row of [x, B⁻¹] / (B⁻¹d).
    col = path.Binv @ path.column(2 * n)               # B⁻¹ a_z0 = −B⁻¹ d
    dcol = -col
    neg = np.flatnonzero((dcol > path.zero_tol) & (path.x < 0))
    if len(neg) == 0:
        return "numerical", path
    ratios = path.x[neg] / dcol[neg]
    rmin = ratios.min()
    tied = neg[ratios <= rmin + path.zero_tol * (1.0 + abs(rmin))]
    r = path.lexmin_row(tied, dcol) if len(tied) > 1 else int(tied[0])
    leaving = path.pivot(r, 2 * n, col)
    while True:
        if path.nit >= max_iter:
            return "max_iter", path
        entering = leaving + n if leaving < n else leaving - n       # the complement of what left
        col = path.Binv @ path.column(entering)
        r = path.ratio_test(col)
        if r is None:
            return "ray", path
        leaving = path.pivot(r, entering, col)
        if leaving == 2 * n:
            return "solved", path


def _covering_vectors(n, tries):
    """e first, then positive vectors with varied proportions (deterministic)."""
    yield np.ones(n)
    rng = np.random.default_rng(20061)
    for _ in range(tries - 1):
        yield rng.uniform(0.1, 1.0, size=n)


def _lp_feasible(M, q):
    """Whether {z >= 0, M z + q >= 0} is non-empty (HiGHS); None if the LP solver could not tell."""
    from scipy.optimize import linprog
    res = linprog(np.zeros(len(q)), A_ub=-M, b_ub=q, bounds=(0, None), method="highs")
    if res.status == 0:
        return True
    if res.status == 2:
        return False
    return None


def _restart_bases(M, n, count):
    """Nonsingular complementary bases (as variable lists) from random z/w choices, deterministic."""
    rng = np.random.default_rng(2006)
    found = 0
    for _ in range(8 * count):
        if found == count:
            return
        mask = rng.random(n) < 0.5
        basic = [n + i if mask[i] else i for i in range(n)]
        B = np.column_stack([np.eye(n)[:, v] if v < n else -M[:, v - n] for v in basic])
        if np.linalg.cond(B) < 1e10:
            found += 1
            yield basic, B


def lemke(M, q, *, warm_start=None, max_iter=None, covering_tries=4, restarts=8):
    """Solve the LCP ``w = M z + q >= 0, z >= 0, zᵀ w = 0`` by Lemke's method.

    M : (n, n) array (or scipy.sparse), q : (n,) finite.  warm_start : (n,) bool basis of an earlier solve (``LCPResult.basis``).
    max_iter : pivot cap per path (default 10 n + 100).  covering_tries : covering vectors tried
    before giving up on a ray (e first).  restarts : further paths from random complementary bases
    (with covering vector B e) when every covering vector ended on a ray.
    Returns an :class:`LCPResult`; ``success`` is True only when the residual check passed.
    Raises ValueError on bad shapes, NaN/inf, or n > MAX_DENSE_SIZE (unless q >= 0: z = 0 is the
    answer at any size), at once and without densifying a sparse M.
    """
    M, q = _check_input(M, q)
    n = len(q)
    if n > MAX_DENSE_SIZE:
        if q.min() >= 0:
            z = np.zeros(n)
            return LCPResult(z=z, w=q.copy(), success=True, status="solved", nit=0, residual=0.0,
                             message="trivial solution z = 0 (q >= 0)", basis=np.zeros(n, bool))
        raise ValueError(f"lemke: n = {n} is beyond the dense method's limit of {MAX_DENSE_SIZE} "
                         f"(B⁻¹ alone would take {8 * n * n / 2**20:.0f} MB and the path O(n³) time); "
                         f"use a sparse or iterative LCP solver for problems of this size")
    if max_iter is None:
        max_iter = 10 * n + 100
    tol = 1e-8 * (1.0 + np.abs(q).max(initial=0.0))
    nit = 0
    attempts = []

    def finish(z, w, status, message, basic_mask, warm=False):
        res = lcp_residual(M, q, z)
        ok = status == "solved" and res <= tol
        if status == "solved" and not ok:
            status = "numerical"
            message = f"the basis found gives residual {res:.3g} > tolerance {tol:.3g}"
        return LCPResult(z=z, w=w, success=ok, status=status, message=message, nit=nit,
                         basis=basic_mask, residual=res, warm_started=warm and ok, attempts=attempts)

    if n == 0:
        return finish(np.zeros(0), np.zeros(0), "solved", "empty problem", np.zeros(0, bool))
    if q.min() >= -0.01 * tol:
        return finish(np.zeros(n), q.copy(), "solved", "trivial solution z = 0 (q >= 0)", np.zeros(n, bool))

    def complementary_answer(basic):
        sol = _solution_from_basis(M, q, basic)
        if sol is None:
            return None
        mask = np.zeros(n, bool)
        for v in basic:
            if n <= v < 2 * n:
                mask[v - n] = True
        return sol[0], sol[1], mask

    starts = []
    if warm_start is not None:
        ws = np.asarray(warm_start, dtype=bool).reshape(-1)
        if ws.shape != (n,):
            raise ValueError(f"lemke: warm_start has {ws.size} entries, expected {n}")
        basic = [n + i if ws[i] else i for i in range(n)]
        ans = complementary_answer(basic)
        if ans is not None and lcp_residual(M, q, ans[0]) <= tol:
            attempts.append("warm basis still feasible")
            return finish(ans[0], ans[1], "solved", "warm-start basis is still a solution", ans[2], warm=True)
        if ans is not None:
            B = np.column_stack([np.eye(n)[:, v] if v < n else -M[:, v - n] for v in basic])
            starts.append(("warm", basic, B))
        else:
            attempts.append("warm basis singular: cold start")
    for k, d in enumerate(_covering_vectors(n, covering_tries)):
        starts.append((f"cold, covering vector {'e' if k == 0 else f'#{k}'}", d, None))

    def all_starts():
        yield from starts
        for k, (basic, B) in enumerate(_restart_bases(M, n, restarts)):
            yield f"restart #{k + 1} from a random complementary basis", basic, B

    last = None
    for label, arg, B in all_starts():
        if B is not None:
            d = B @ np.ones(n)                      # B⁻¹ d = e: Lemke on the system seen from this basis
            try:
                Binv = np.linalg.inv(B)
            except np.linalg.LinAlgError:
                attempts.append("warm basis singular: cold start")
                continue
            basic = list(arg)
        else:
            d, basic, Binv = arg, list(range(n)), np.eye(n)
        try:
            status, path = _run_path(M, q, d, basic, Binv, max_iter)
        except (np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
            attempts.append(f"{label}: numerical failure ({e})")
            last = ("numerical", f"numerical failure along the path ({e})")
            continue
        nit += path.nit
        if status == "solved":
            ans = complementary_answer(path.basic)
            if ans is not None and lcp_residual(M, q, ans[0]) <= tol:
                attempts.append(f"{label}: solved in {path.nit} pivots")
                return finish(ans[0], ans[1], "solved", f"solved in {nit} pivots ({label})", ans[2],
                              warm=label == "warm")
            attempts.append(f"{label}: end basis fails the residual check")
            last = ("numerical", "the end basis of the path fails the residual check")
            continue
        attempts.append(f"{label}: {status} after {path.nit} pivots")
        if status == "max_iter":
            last = ("max_iter", f"no solution within {max_iter} pivots")
            if label.startswith("cold"):
                break                               # other covering vectors would cost as much again
        elif status == "numerical":
            last = ("numerical", "the start basis has no negative basic value to leave")
        else:
            last = ("ray", "Lemke's path ended on a secondary ray")
    status, message = last if last is not None else ("numerical", "no start could be made")
    if status == "ray":
        feasible = _lp_feasible(M, q)
        if feasible is False:
            status, message = "infeasible", "no z >= 0 has M z + q >= 0 (LP infeasible): the LCP has no solution"
        else:
            message += (f" with {covering_tries} covering vectors and {restarts} restarts; the LCP may "
                        f"still have a solution")
    z = np.zeros(n)
    return finish(z, M @ z + q, status, message, np.zeros(n, bool))
