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
basic) is tried first.  A complementary basis is decided by its z-basic block alone (Z the z-basic
set, W the rest): z_Z solves M_ZZ z_Z = −q_Z and B⁻¹ = [[−M_ZZ⁻¹, 0], [−M_WZ M_ZZ⁻¹, I]], which costs
O(|Z|³ + n |Z|²) instead of O(n³) (contact LCPs have few z basic: a sticking contact has its normal
and two cone edges).  If the basis still solves the new (M, q) that is the answer, with zero pivots;
otherwise Lemke starts from it with the covering vector ``B e`` (so that B⁻¹ d = e).  A cold start
follows if that basis is singular or its path fails.
"""

from __future__ import annotations

import enum
import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse
from scipy.linalg.blas import dger as _dger

from .errors import IcapError

__all__ = [
    "LCPResult",
    "lemke",
    "lcp_residual",
    "MAX_DENSE_SIZE",
    "complementary_basis_matrix",
    "complementary_basis_inverse",
]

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
    basis : (n,) bool, True where z_i is basic; pass back as ``warm_start`` (or the whole result).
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


def _natural_residual(z, w):
    return float(np.max(np.abs(np.minimum(z, w)), initial=0.0))


def lcp_residual(M, q, z):
    """max|min(z, M z + q)|: zero exactly at a solution (negative z, negative w and z_i w_i > 0 all count)."""
    return _natural_residual(z, M @ z + q)


def _check_input(M, q):
    """M (n, n) and q (n,) as float arrays, finite (checked by their extremes: max and min are NaN or
    ±inf exactly when some entry is), and max(1, |M|max) (the scale of the tolerances); a sparse M
    beyond MAX_DENSE_SIZE is returned as it is (scale None)."""
    if scipy.sparse.issparse(M):
        n = M.shape[0]
        if M.shape != (n, n):
            raise IcapError(f"lemke: M must be a square matrix, got shape {M.shape}")
        q = np.asarray(q, dtype=float)
        if n > MAX_DENSE_SIZE:  # answered from the sparse matrix, never densified
            return M, q, None
        M = M.toarray()
    M = np.asarray(M, dtype=float)
    q = np.asarray(q, dtype=float)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise IcapError(f"lemke: M must be a square matrix, got shape {M.shape}")
    if q.shape != (M.shape[0],):
        raise IcapError(f"lemke: q has shape {q.shape}, expected ({M.shape[0]},) to match M {M.shape}")
    hi, lo = (M.max(), M.min()) if M.size else (0.0, 0.0)
    if not (math.isfinite(hi) and math.isfinite(lo)):
        raise IcapError("lemke: M contains NaN or inf")
    if q.size and not (math.isfinite(q.max()) and math.isfinite(q.min())):
        raise IcapError("lemke: q contains NaN or inf")
    return M, q, max(1.0, hi, -lo)


class _Path:
    """One run of Lemke's method: the basis, B⁻¹, the basic values, and the pivots along the path.

    Variables are numbered 0..n-1 for w, n..2n-1 for z, 2n for z0; the column of w_i is e_i, of z_i
    is −M[:, i], of z0 is −d.  ``basic[r]`` is the variable basic in row r.

    ``Binv`` is B⁻¹ (a cold start: the identity), kept by rank-one updates per pivot and refactorised
    when B x = q drifts.
    """

    def __init__(self, M, q, d, basic, Binv, scale=None, Binv_d=None):
        self.M, self.q, self.d = M, q, d
        self.Binv_d = Binv_d  # B⁻¹ d when known exactly (d, or e for d = B e)
        self.n = len(q)
        self.basic = np.array(basic, dtype=np.int64)
        self.Binv = np.ascontiguousarray(Binv)  # C order: its transpose is what dger updates
        self.nit = 0
        self.since_refactor = 0
        self.refactor_every = 50
        if scale is None:
            scale = max(1.0, np.abs(M).max(initial=0.0), np.abs(d).max())
        self.zero_tol = 1e3 * _EPS * self.n * scale
        self.x = self.Binv @ q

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
        return _basis_matrix(self.M, self.basic, self.d)

    def entering_column(self, var):
        """B⁻¹ a_var, using only the non-zero entries of a_var (contact matrices are sparse)."""
        if var < self.n:
            return self.Binv[:, var].copy()
        a = self.column(var)
        nz = np.flatnonzero(a)
        return self.Binv[:, nz] @ a[nz] if 4 * len(nz) < self.n else self.Binv @ a

    def refactor(self):
        """Recompute B⁻¹ and the basic values from the basis columns (clears accumulated round-off)."""
        B = self.basis_matrix()
        self.Binv = np.linalg.inv(B)
        self.x = self.Binv @ self.q
        self.x += self.Binv @ (self.q - B @ self.x)  # one step of iterative refinement
        self.since_refactor = 0

    def pivot(self, r, entering, col, t=None):
        """Entering variable replaces the one basic in row r; col = B⁻¹ a_entering; t its new value
        (x_r / col_r unless the ratio test gives the step)."""
        if t is None:
            t = self.x[r] / col[r]
        self.x -= t * col
        self.x[r] = t
        row = self.Binv[r] / col[r]
        col = col.copy()
        col[r] -= 1.0
        # B⁻¹ ← (I − (col − e_r) e_rᵀ / col_r) B⁻¹, in place: only rows where col − e_r is non-zero
        # change (few, in contact problems); otherwise BLAS dger on the Fortran view of B⁻¹
        nz = np.flatnonzero(col)
        if 4 * len(nz) < self.n:
            self.Binv[nz] -= col[nz, None] * row
        else:
            _dger(-1.0, row, col, a=self.Binv.T, overwrite_a=1)
        leaving = self.basic[r]
        self.basic[r] = entering
        self.nit += 1
        self.since_refactor += 1
        if self.since_refactor >= self.refactor_every:
            self.check_drift()
        return leaving

    def check_drift(self):
        """Refactorise only when B x = q has drifted (cheap check every ``refactor_every`` pivots)."""
        self.since_refactor = 0
        r = self.q - self.basis_matrix() @ self.x
        if np.abs(r).max() > 1e-10 * (1.0 + np.abs(self.q).max()):
            self.refactor()

    def lexmin_row(self, rows, col, prefer=None):
        """Among ``rows`` (tied in the ratio test), the one whose row of [x, B⁻¹] / col is lexicographically
        smallest; the row where ``prefer`` is basic wins outright."""
        rows = np.asarray(rows)
        if prefer is not None:
            hit = np.flatnonzero(self.basic[rows] == prefer)
            if len(hit):
                return int(rows[hit[0]])
        V = self.Binv[rows] / col[rows, None]
        tol = self.zero_tol * np.maximum(1.0, np.abs(V).max(axis=0))
        # Only the columns where the tied rows differ can decide; the tied set is small, so the
        # column-by-column walk runs on Python lists.
        cols = np.flatnonzero(V.max(axis=0) - V.min(axis=0) > tol)
        Vc, tolc = V[:, cols].tolist(), tol[cols].tolist()
        alive = range(len(rows))
        for j in range(len(cols)):
            best = min(Vc[i][j] for i in alive)
            alive = [i for i in alive if Vc[i][j] <= best + tolc[j]]
            if len(alive) == 1:
                break
        return int(rows[alive[0]])

    def ratio_test(self, col):
        """The row that blocks an increase of the entering variable, and the step: (r, t), or None
        when nothing blocks it (a ray).

        Pivot elements below 1e-9 of the column's largest entry count as zero (dividing by them
        wrecks B⁻¹).  The step t is the smallest ratio x_i / col_i; every row that this step takes to
        within round-off of zero is tied with it, and the tie goes to z0, else lexicographically.
        Stepping by t itself keeps every blocking row non-negative whichever tied row leaves."""
        big = max(-col.min(), col.max())
        pos = col > max(self.zero_tol * max(1.0, big), 1e-9 * big)
        if not pos.any():
            return None
        x = np.maximum(self.x, 0.0)
        ratios = np.divide(x, col, out=np.full(self.n, np.inf), where=pos)
        r = int(np.argmin(ratios))
        t = ratios[r]
        tied = pos & (x - t * col <= self.zero_tol * (1.0 + x.max()))
        if np.count_nonzero(tied) > 1:
            r = self.lexmin_row(np.flatnonzero(tied), col, prefer=2 * self.n)
        return r, t

    def solution(self):
        """z of the current basis (complementary once z0 has left): B⁻¹ q with one more refinement
        against the basis columns."""
        return _basic_solution(self.M, self.q, self.basic, self.Binv)


def complementary_basis_matrix(M, zmask):
    """The basis matrix of a complementary basis in canonical order (column i: e_i where w_i is
    basic, −M[:, i] where z_i is, zmask (n,) bool) -> (n, n)."""
    n = len(M)
    B = M * -zmask.astype(float)
    B.flat[np.flatnonzero(~zmask) * (n + 1)] = 1.0
    return B


def complementary_basis_inverse(M, zmask):
    """B⁻¹ of the complementary basis ``zmask`` (canonical order, as :func:`complementary_basis_matrix`)
    from its z-basic block alone: with Z the z-basic set and W the rest, B x = a gives
    x_Z = −M_ZZ⁻¹ a_Z and x_W = a_W − M_WZ M_ZZ⁻¹ a_Z, so B⁻¹ = [[−M_ZZ⁻¹, 0], [−M_WZ M_ZZ⁻¹, I]] (rows
    and columns Z, W).  O(|Z|³ + n |Z|²) instead of O(n³): contact LCPs have few z basic.
    LinAlgError when M_ZZ is singular."""
    n = len(M)
    Z = np.flatnonzero(zmask)
    W = np.flatnonzero(~zmask)
    X = np.zeros((n, n))
    X[W, W] = 1.0
    if len(Z):
        P = np.linalg.inv(M[np.ix_(Z, Z)])
        X[np.ix_(Z, Z)] = -P
        X[np.ix_(W, Z)] = -(M[np.ix_(W, Z)] @ P)
    return X


def _basis_matrix(M, basic, d=None):
    """The columns of ``I w − M z − d z0`` for the variables in ``basic`` (n,) -> (n, n)."""
    n = len(M)
    basic = np.asarray(basic)
    B = np.zeros((n, n))
    w = basic < n
    B[basic[w], np.flatnonzero(w)] = 1.0
    zc = (basic >= n) & (basic < 2 * n)
    B[:, zc] = -M[:, basic[zc] - n]
    if d is not None and np.any(basic == 2 * n):
        B[:, basic == 2 * n] = -d[:, None]
    return B


def _complementary_z(basic, x, n):
    """z from the basic values x of a complementary basis; values within round-off of zero clipped to 0."""
    z = np.zeros(n)
    zb = basic >= n
    z[basic[zb] - n] = np.maximum(x[zb], 0.0)
    return z


def _basic_solution(M, q, basic, Binv):
    """z of a complementary basis from B⁻¹ with one step of iterative refinement."""
    x = Binv @ q
    x += Binv @ (q - _basis_matrix(M, basic) @ x)
    return _complementary_z(basic, x, len(q))


def _solution_from_basis(M, q, basic):
    """z of a complementary basis by a fresh LU solve with one refinement step (None if singular)."""
    n = len(q)
    basic = np.asarray(basic)
    B = _basis_matrix(M, basic)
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
    return _complementary_z(basic, x, n)


def _still_solved(M, q, zmask, check):
    """Whether the complementary basis ``zmask`` (n,) bool (z_i basic where True) still solves the LCP:
    with Z its z-basic set and w_Z = 0, z_Z solves the |Z| x |Z| system M_ZZ z_Z = −q_Z and the rest
    is w = M z + q.  O(|Z|³ + n |Z|), against O(n²) per product with the whole basis matrix: contact
    LCPs have few z basic (a sticking contact: its normal and two cone edges).  Returns check(z)'s
    (z, w) or None (z_Z < 0, w < 0, or M_ZZ singular)."""
    Z = np.flatnonzero(zmask)
    if not len(Z):
        return None
    try:
        zZ = np.linalg.solve(M[np.ix_(Z, Z)], -q[Z])
    except np.linalg.LinAlgError:
        return None
    z = np.zeros(len(q))
    z[Z] = np.maximum(zZ, 0.0)
    return check(z)


def _path_from_basis(M, q, basic, scale):
    """Lemke's path as seen from a complementary basis ``basic`` (variable numbers), with covering
    vector d = B e (so B⁻¹ d = e; d = Σ of the basis columns) and B⁻¹ from the basis's z block.
    LinAlgError when the basis is singular."""
    zmask = basic >= len(q)
    d = (~zmask).astype(float) - M[:, zmask].sum(axis=1)
    scale = max(scale, d.max(), -d.min())
    return _Path(M, q, d, basic, complementary_basis_inverse(M, zmask), scale=scale, Binv_d=np.ones(len(q)))


def _run_path(path, max_iter):
    """Lemke's path from the path's initial basis, whose basic values B⁻¹ q are partly negative.

    Returns the status: "solved" (z0 left), "ray", "max_iter" or "numerical" (no negative basic value
    to start from).
    """
    n = path.n
    # First pivot: z0 enters with column −d.  x(z0) = B⁻¹q + z0 B⁻¹d (B⁻¹d = d, or e from a warm
    # basis: positive), so the leaving row is the most negative x_r / (B⁻¹d)_r; with the perturbed
    # x(ε) = B⁻¹(q + (ε, ε², …)) ties go to the lexicographically smallest row of [x, B⁻¹] / (B⁻¹d).
    dcol = path.Binv_d if path.Binv_d is not None else -path.entering_column(2 * n)
    col = -dcol  # B⁻¹ a_z0 = −B⁻¹ d
    neg = np.flatnonzero((dcol > path.zero_tol) & (path.x < 0))
    if len(neg) == 0:
        return "numerical"
    t = -(path.x[neg] / dcol[neg]).min()  # z0 = t makes every basic value >= 0
    tied = neg[path.x[neg] + t * dcol[neg] <= path.zero_tol * (1.0 + t)]
    r = path.lexmin_row(tied, dcol) if len(tied) > 1 else int(tied[0])
    leaving = path.pivot(r, 2 * n, col, t)
    while True:
        if path.nit >= max_iter:
            return "max_iter"
        entering = leaving + n if leaving < n else leaving - n  # the complement of what left
        col = path.entering_column(entering)
        step = path.ratio_test(col)
        if step is None:
            return "ray"
        leaving = path.pivot(step[0], entering, col, step[1])
        if leaving == 2 * n:
            return "solved"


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
    """Nonsingular complementary bases (variable numbers, (n,)) from random z/w choices, deterministic."""
    rng = np.random.default_rng(2006)
    found = 0
    for _ in range(8 * count):
        if found == count:
            return
        mask = rng.random(n) < 0.5
        if np.linalg.cond(complementary_basis_matrix(M, mask)) < 1e10:
            basic = np.where(mask, np.arange(n) + n, np.arange(n))
            found += 1
            yield basic


class _StartKind(enum.Enum):
    """Where a Lemke path starts: the warm-start basis, the cold ray with a covering vector d, or a
    random complementary basis."""

    WARM = "warm"
    COLD = "cold"
    RESTART = "restart"


@dataclass(frozen=True)
class _Start:
    """One start of Lemke's path: its kind, its label in ``LCPResult.attempts``, and its covering vector
    d (n,) (COLD) or its basis (n,) variable numbers (WARM, RESTART)."""

    kind: _StartKind
    label: str
    covering: np.ndarray | None = None
    basic: np.ndarray | None = None

    def path(self, M, q, scale) -> _Path:
        """The path from this start; LinAlgError when its basis is singular."""
        if self.kind is _StartKind.COLD:
            n, d = len(q), self.covering
            return _Path(M, q, d, np.arange(n), np.eye(n), scale=max(scale, d.max()), Binv_d=d)
        return _path_from_basis(M, q, self.basic, scale)


def _basic_of(mask):
    """Variable numbers (n,) of the complementary basis with z_i basic where ``mask`` (n,) is True."""
    n = len(mask)
    return np.where(mask, np.arange(n) + n, np.arange(n))


def _starts(M, n, mask, covering_tries, restarts):
    """The starts in order (lazily: a restart basis is only looked for when it is needed): the warm
    basis, the covering vectors (e first), then random complementary bases."""
    if mask is not None:
        yield _Start(_StartKind.WARM, "warm", basic=_basic_of(mask))
    for k, d in enumerate(_covering_vectors(n, covering_tries)):
        yield _Start(_StartKind.COLD, f"cold, covering vector {'e' if k == 0 else f'#{k}'}", covering=d)
    for k, basic in enumerate(_restart_bases(M, n, restarts)):
        yield _Start(_StartKind.RESTART, f"restart #{k + 1} from a random complementary basis", basic=basic)


def _warm_mask(warm_start, n):
    """The warm start's (n,) bool basis (from a mask or an LCPResult), or None; IcapError on a wrong size."""
    if warm_start is None:
        return None
    mask = np.asarray(getattr(warm_start, "basis", warm_start), dtype=bool).reshape(-1)
    if mask.shape != (n,):
        raise IcapError(f"lemke: warm_start has {mask.size} entries, expected {n}")
    return mask


class _Solve:
    """One call of :func:`lemke`: the data, the tolerance, the pivots and attempts so far, and the
    failure to report if no start succeeds (``last``: status, message)."""

    def __init__(self, M, q, tol, max_iter):
        self.M, self.q, self.tol, self.max_iter = M, q, tol, max_iter
        self.n = len(q)
        self.nit = 0
        self.attempts = []
        self.last = ("numerical", "no start could be made")
        self.stop = False  # a cold path ran out of pivots: others would cost as much

    def check(self, z):
        """(z, w) if z passes the residual check against the original M, q, else None."""
        w = self.M @ z + self.q
        return (z, w) if _natural_residual(z, w) <= self.tol else None

    def result(self, z, w, status, message, basic=None, warm=False) -> LCPResult:
        """The LCPResult, judged by the residual: a "solved" that fails it is reported "numerical"."""
        res = _natural_residual(z, w)
        ok = status == "solved" and res <= self.tol
        if status == "solved" and not ok:
            status = "numerical"
            message = f"the basis found gives residual {res:.3g} > tolerance {self.tol:.3g}"
        mask = np.zeros(self.n, bool)
        if basic is not None and ok:
            mask[basic[basic >= self.n] - self.n] = True
        return LCPResult(
            z=z,
            w=w,
            success=ok,
            status=status,
            message=message,
            nit=self.nit,
            basis=mask,
            residual=res,
            warm_started=warm and ok,
            attempts=self.attempts,
        )

    def follow(self, start: _Start, scale) -> LCPResult | None:
        """Lemke's path from ``start``: the result if it ends at a solution that passes the check, else
        None with the failure noted in ``attempts`` and ``last``."""
        label = start.label
        try:
            path = start.path(self.M, self.q, scale)
        except np.linalg.LinAlgError:
            self.attempts.append(f"{label}: basis singular")
            return None
        try:
            status = _run_path(path, self.max_iter)
        except (np.linalg.LinAlgError, FloatingPointError) as e:
            self.attempts.append(f"{label}: numerical failure ({e})")
            self.last = ("numerical", f"numerical failure along the path ({e})")
            return None
        self.nit += path.nit
        if status == "solved":
            return self._solved(path, start)
        self.attempts.append(f"{label}: {status} after {path.nit} pivots")
        if status == "max_iter":
            self.last = ("max_iter", f"no solution within {self.max_iter} pivots")
            self.stop = start.kind is _StartKind.COLD
        elif status == "numerical":
            self.last = ("numerical", "the start basis has no negative basic value to leave")
        else:
            self.last = ("ray", "Lemke's path ended on a secondary ray")
        return None

    def _solved(self, path, start):
        ans = self.check(path.solution())
        if ans is None:  # B⁻¹ drifted along the path: a fresh LU solve
            z = _solution_from_basis(self.M, self.q, path.basic)
            ans = None if z is None else self.check(z)
        if ans is None:
            self.attempts.append(f"{start.label}: end basis fails the residual check")
            self.last = ("numerical", "the end basis of the path fails the residual check")
            return None
        self.attempts.append(f"{start.label}: solved in {path.nit} pivots")
        return self.result(
            *ans,
            "solved",
            f"solved in {self.nit} pivots ({start.label})",
            path.basic,
            warm=start.kind is _StartKind.WARM,
        )

    def unsolved(self, classify_rays, covering_tries, restarts) -> LCPResult:
        """The failure of the last start; on a ray, an LP decides whether the LCP is infeasible."""
        status, message = self.last
        if status == "ray" and classify_rays:
            if _lp_feasible(self.M, self.q) is False:
                status, message = "infeasible", "no z >= 0 has M z + q >= 0 (LP infeasible): the LCP has no solution"
            else:
                message += (
                    f" with {covering_tries} covering vectors and {restarts} restarts; the LCP may "
                    f"still have a solution"
                )
        return self.result(np.zeros(self.n), self.q.copy(), status, message)


def _beyond_dense_limit(n, q) -> LCPResult:
    """z = 0 when q >= 0 (at any size); otherwise IcapError: the dense method does not take n > MAX_DENSE_SIZE."""
    if q.min() >= 0:
        return LCPResult(
            z=np.zeros(n),
            w=q.copy(),
            success=True,
            status="solved",
            nit=0,
            residual=0.0,
            message="trivial solution z = 0 (q >= 0)",
            basis=np.zeros(n, bool),
        )
    raise IcapError(
        f"lemke: n = {n} is beyond the dense method's limit of {MAX_DENSE_SIZE} "
        f"(B⁻¹ alone would take {8 * n * n / 2**20:.0f} MB and the path O(n³) time); "
        f"use a sparse or iterative LCP solver for problems of this size"
    )


def lemke(
    M,
    q,
    *,
    warm_start=None,
    max_iter: int | None = None,
    covering_tries: int = 4,
    restarts: int = 8,
    classify_rays: bool = True,
) -> LCPResult:
    """Solve the LCP ``w = M z + q >= 0, z >= 0, zᵀ w = 0`` by Lemke's method.

    M : (n, n) array (or scipy.sparse), q : (n,) finite.  warm_start : the (n,) bool basis of an earlier
    solve (``LCPResult.basis``), or that LCPResult itself (it carries the basis inverse too).
    max_iter : pivot cap per path (default 10 n + 100).  covering_tries : covering vectors tried
    before giving up on a ray (e first).  restarts : further paths from random complementary bases
    (with covering vector B e) when every covering vector ended on a ray.  classify_rays: on a ray,
    decide by a linear program whether the LCP is infeasible (status "infeasible") or not ("ray").
    Returns an :class:`LCPResult`; ``success`` is True only when the residual check passed.
    Raises IcapError (a ValueError) on bad shapes, NaN/inf, or n > MAX_DENSE_SIZE (unless q >= 0: z = 0
    is the answer at any size), at once and without densifying a sparse M.
    """
    M, q, scale = _check_input(M, q)
    n = len(q)
    if n > MAX_DENSE_SIZE:
        return _beyond_dense_limit(n, q)
    tol = 1e-8 * (1.0 + np.abs(q).max(initial=0.0))
    run = _Solve(M, q, tol, 10 * n + 100 if max_iter is None else max_iter)
    if n == 0 or q.min() >= -0.01 * tol:
        return run.result(np.zeros(n), q.copy(), "solved", "trivial solution z = 0 (q >= 0)")
    mask = _warm_mask(warm_start, n)
    if mask is not None:
        ans = _still_solved(M, q, mask, run.check)
        if ans is not None:
            run.attempts.append("warm basis still a solution")
            return run.result(*ans, "solved", "the warm-start basis is still a solution", _basic_of(mask), warm=True)
    for start in _starts(M, n, mask, covering_tries, restarts):
        res = run.follow(start, scale)
        if res is not None:
            return res
        if run.stop:
            break
    return run.unsolved(classify_rays, covering_tries, restarts)
