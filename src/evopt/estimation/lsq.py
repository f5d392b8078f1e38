"""Small weighted least-squares problems as cvxpy problems, compressed so that N rows cost O(N) numpy.

Every parameter estimator in [`evopt.estimation.parameters`][evopt.estimation.parameters] ends in ``min ||W^1/2 (y - A
p)||`` over
k <= 4 parameters, with optional lower bounds, or the same with a Huber loss. For the squared
loss the problem handed to cvxpy is the k x k one it is equivalent to:

    columns scaled to unit norm   A_s = W^1/2 A D^-1,  u = D p
    Gram matrix and its Cholesky  A_s^T A_s = L L^T,   c = L^-1 A_s^T W^1/2 y
    ||W^1/2 (y - A p)||^2 = ||L^T u - c||^2 + (||W^1/2 y||^2 - ||c||^2)

so cvxpy never sees the N rows (canonicalising N rows costs it ~6 ms per 1000). Column scaling
keeps the Gram matrix's condition number that of a well-scaled A squared, not that of A's units
(N vs N s vs kg/m). The Huber loss is not separable this way and keeps its full-data form.

The solver's answer is then *polished*: with the set of active bounds read from it, the KKT
system of the remaining parameters is solved exactly (one k x k Cholesky solve) and accepted if
it satisfies the KKT conditions, so estimates agree with a direct solve to rounding, not to the
interior-point tolerance. The same is done for Huber by a few Newton (IRLS) steps from cvxpy's point.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from scipy import linalg

from ..checks import check_solver
from ..errors import InputError, SolverError

DEFAULT_SOLVER = "CLARABEL"
#: the Huber loss's default: OSQP (ADMM) solves the N-row Huber QP 1.8-2.8x faster than Clarabel and the
#: polish (IRLS) brings both to the same point (benchmarks/bench_estimation.py --solvers); the k x k
#: squared-loss problem costs the same in both, and keeps Clarabel's interior-point accuracy
HUBER_SOLVER = "OSQP"
#: singular value of the column-scaled weighted A, relative to the largest, below which a
#: parameter combination counts as unidentifiable (eigenvalues of the Gram matrix carry ~1e-16
#: relative error, so its singular values are reliable to ~1e-8)
RANK_TOL = 1e-7


@dataclass(frozen=True)
class Fit:
    """Solution of one weighted LS problem (parameters in the caller's units)."""

    p: np.ndarray
    cov_unscaled: np.ndarray  # (A^T W A)^-1, or the Huber sandwich
    residuals: np.ndarray  # y - A p (unweighted)
    normalised: np.ndarray  # W^1/2 (y - A p)
    leverage: np.ndarray  # diagonal of the weighted hat matrix
    J: float  # sum of squared normalised residuals
    objective: float  # the loss actually minimised
    status: str
    solver: str
    at_bound: np.ndarray  # bool per parameter
    condition_number: float
    singular_values: np.ndarray  # of the column-scaled weighted A (relative to the largest)
    null_vectors: np.ndarray  # columns: near-null directions in scaled parameter space


def solve_cvxpy(problem: cp.Problem, solver: str | None, default: str = DEFAULT_SOLVER) -> tuple[str, str]:
    """Solve a least-squares problem by ``solver`` (``default`` if None); another solver if it fails.
    Returns the status and the solver that answered."""
    name = check_solver(solver, default)
    try:
        problem.solve(solver=name)
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # the fallback says so in the status (a solver's own exception included)
        fallback = "SCS" if name != "SCS" else "CLARABEL"
        try:
            problem.solve(solver=fallback)
        except (KeyboardInterrupt, MemoryError):
            raise
        except Exception as exc2:
            raise SolverError(f"{name} failed ({type(exc).__name__}: {exc}) and so did {fallback} "
                              f"({type(exc2).__name__}: {exc2})") from None
        name = f"{fallback} (fallback from {name})"
    if problem.status == cp.OPTIMAL_INACCURATE and name == "OSQP" and solver is None:
        # a first-order method that stopped short: the interior point finishes the job
        problem.solve(solver=DEFAULT_SOLVER)
        name = f"{DEFAULT_SOLVER} (after OSQP stopped at optimal_inaccurate)"
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise SolverError(f"least-squares problem: solver {name} returned status {problem.status!r}")
    return str(problem.status), name


@dataclass(frozen=True)
class NormalMatrix:
    """The column-scaled normal matrix of weighted rows A_s = W^1/2 A, and what it says.

    Attributes
    ----------
    col
        Column norms (the scaling)
    G
        A_s^T A_s with unit diagonal
    Gc
        G less the scaled errors-in-variables correction
    cov_scaled
        Gc^-1 in scaled units (divide by col col^T)
    singular_values
        Of the scaled A_s, relative to the largest
    null_vectors
        Near-null directions.
    """

    col: np.ndarray
    G: np.ndarray
    Gc: np.ndarray
    cov_scaled: np.ndarray
    condition_number: float
    singular_values: np.ndarray
    null_vectors: np.ndarray

    @property
    def covariance(self) -> np.ndarray:
        """(A^T W A - C)^-1 in the parameters' units."""
        return self.cov_scaled / np.outer(self.col, self.col)


def normal_matrix(As: np.ndarray, names: tuple[str, ...], context: str,
                  correction: np.ndarray | None = None) -> NormalMatrix:
    """Form and check the normal matrix of weighted rows; an unidentifiable parameter is an error naming it."""
    G_raw = As.T @ As  # one BLAS pass over the rows; everything after is k x k
    col = np.sqrt(np.diag(G_raw))
    for j in np.flatnonzero(~(col > 0)):
        raise InputError(f"{context}: parameter {names[j]!r} cannot be identified: its regressor is zero "
                         "over the data (e.g. no accelerations for sigma, no motion for f_rc)")
    G = G_raw / np.outer(col, col)
    eig, vecs = np.linalg.eigh(G)
    sv = np.sqrt(np.clip(eig, 0.0, None))[::-1]
    rel = sv / sv[0]
    if rel[-1] < RANK_TOL:
        bad = [names[j] for j in np.flatnonzero(np.abs(vecs[:, 0]) > 0.3)]
        raise InputError(f"{context}: parameters {bad} cannot be identified separately from these data "
                         f"(scaled regressors collinear: condition number {1 / max(rel[-1], 1e-300):.3g})")
    Gc = G
    if correction is not None:
        Cs = np.asarray(correction, dtype=float) / np.outer(col, col)
        Gc = G - Cs
        # a regressor whose noise is half its total variation or more carries no signal
        for j in np.flatnonzero(np.diag(Cs) > 0.5 * np.diag(G)):
            raise InputError(f"{context}: parameter {names[j]!r} cannot be identified: the noise in its "
                             "regressor is as large as its signal over these data (e.g. no accelerations for sigma)")
        if np.linalg.eigvalsh(Gc)[0] <= 1e-6 * eig[0]:
            raise InputError(f"{context}: parameters {list(names)} cannot be identified separately: "
                             "the noise in the regressors is as large as their signal")
    return NormalMatrix(col=col, G=G, Gc=Gc, cov_scaled=np.linalg.inv(Gc), condition_number=float(sv[0] / sv[-1]),
                        singular_values=rel, null_vectors=vecs[:, :int(np.sum(rel < RANK_TOL))])


def solve_weighted(A: np.ndarray, y: np.ndarray, w_sqrt: np.ndarray, *, names: tuple[str, ...],
                   lower: np.ndarray | None = None, loss: str = "squared", huber_m: float = 1.345,
                   solver: str | None = None, context: str = "estimation",
                   correction: np.ndarray | None = None, center: np.ndarray | None = None,
                   leverage: bool = False) -> Fit:
    """Minimise the weighted squared (or Huber) loss of y - A p subject to p >= lower.

    ``w_sqrt`` is 1/sd per row; ``lower`` may hold -inf for unbounded parameters; the error for
    a parameter the rows cannot identify names it.

    ``correction`` (k x k, the weighted noise covariance of A's rows, sum_i w_i Cov(A_i)) turns
    the squared loss into the errors-in-variables corrected one (method of moments; Fuller,
    *Measurement Error Models*, 1987, 2.2): ||W^1/2 (y - A p)||^2 - (p + center)^T C (p + center),
    whose minimiser is unbiased to first order when A itself is noisy. ``center`` is the point
    the parameters are steps from (Gauss-Newton), default 0. ``leverage`` computes the
    diagonal of the weighted hat matrix (for normalised residuals).
    """
    A = np.asarray(A, dtype=float)
    n, k = A.shape
    if n < k:
        raise InputError(f"{context}: {n} usable rows for {k} parameters {list(names)}: not enough data")
    As = A * w_sqrt[:, None]
    ys = y * w_sqrt
    nm = normal_matrix(As, names, context, correction)
    col, G, Gc, cond, rel, null = nm.col, nm.G, nm.Gc, nm.condition_number, nm.singular_values, nm.null_vectors
    g = (As.T @ ys) / col
    if correction is not None and center is not None:
        g = g + (np.asarray(correction, dtype=float) @ np.asarray(center, dtype=float)) / col
    L = np.linalg.cholesky(Gc)
    c = linalg.solve_triangular(L, g, lower=True)
    lo = np.full(k, -np.inf) if lower is None else np.asarray(lower, dtype=float) * col

    u = cp.Variable(k)
    bounded = np.flatnonzero(np.isfinite(lo))
    constraints = [u[bounded] >= lo[bounded]] if len(bounded) else []
    if loss == "squared":
        problem = cp.Problem(cp.Minimize(cp.sum_squares(L.T @ u - c)), constraints)
    elif loss == "huber":
        if correction is not None:
            raise InputError(f"{context}: the errors-in-variables correction applies to the squared loss only")
        if not huber_m > 0:
            raise InputError(f"{context}: huber_m = {huber_m!r} must be > 0")
        An = As / col
        problem = cp.Problem(cp.Minimize(cp.sum(cp.huber(ys - An @ u, huber_m))), constraints)
    else:
        raise InputError(f"{context}: loss must be 'squared' or 'huber', got {loss!r}")
    status, used = solve_cvxpy(problem, solver, HUBER_SOLVER if loss == "huber" else DEFAULT_SOLVER)
    u_val = np.asarray(u.value, dtype=float)
    active = np.zeros(k, dtype=bool)
    active[bounded] = u_val[bounded] <= lo[bounded] + 1e-7 * np.maximum(1.0, np.abs(lo[bounded]))

    if loss == "squared":
        u_pol = _polish_squared(Gc, g, lo, active)
        if u_pol is not None:
            u_val = u_pol
        r_n = ys - As @ (u_val / col)
        cov_u = nm.cov_scaled
        objective = float(r_n @ r_n)
    else:
        u_val = _polish_huber(An, ys, u_val, huber_m, lo, active)
        r_n = ys - An @ u_val
        inside = np.abs(r_n) <= huber_m
        psi = np.clip(r_n, -huber_m, huber_m)
        Hh = An.T @ (An * inside[:, None])
        if np.linalg.matrix_rank(Hh) < k:
            Hh = G  # almost every row beyond the Huber knee: fall back to the LS curvature
        Hinv = np.linalg.inv(Hh)
        cov_u = Hinv @ (An.T @ (An * (psi ** 2)[:, None])) @ Hinv * n / max(n - k, 1)
        objective = float(np.sum(np.where(inside, r_n ** 2, 2 * huber_m * np.abs(r_n) - huber_m ** 2)))
    p = u_val / col
    # diagonal of the hat matrix, only when asked (bad-data tests): a pass over the rows
    lev = np.sum((As @ (np.linalg.inv(G) / np.outer(col, col))) * As, axis=1) if leverage else np.full(n, np.nan)
    return Fit(p=p, cov_unscaled=cov_u / np.outer(col, col), residuals=y - A @ p, normalised=r_n,
               leverage=lev, J=float(r_n @ r_n), objective=objective, status=status, solver=used,
               at_bound=active, condition_number=cond, singular_values=rel, null_vectors=null)


def _polish_squared(G: np.ndarray, g: np.ndarray, lo: np.ndarray, active: np.ndarray) -> np.ndarray | None:
    """Exact minimiser with the active bounds fixed, if it satisfies the KKT conditions."""
    k = len(g)
    free = ~active
    u = np.where(active, lo, 0.0)
    if free.any():
        rhs = g[free] - G[np.ix_(free, active)] @ u[active]
        u[free] = linalg.cho_solve(linalg.cho_factor(G[np.ix_(free, free)]), rhs)
    grad = G @ u - g  # gradient of 0.5||L^T u - c||^2; multipliers of active bounds = grad >= 0
    scale = np.abs(G) @ np.abs(u) + np.abs(g)
    ok = np.all(u[free] >= lo[free] - 1e-12 * np.maximum(1.0, np.abs(lo[free]))) if free.any() else True
    ok = ok and np.all(grad[active] >= -1e-9 * scale[active]) if active.any() else ok
    return u if ok and k else None


def _polish_huber(An: np.ndarray, ys: np.ndarray, u: np.ndarray, m: float, lo: np.ndarray,
                  active: np.ndarray, steps: int = 20) -> np.ndarray:
    """Newton steps on the free parameters of the Huber loss (piecewise quadratic) from cvxpy's point."""
    free = ~active
    if not free.any():
        return u
    u = u.copy()
    u[active] = lo[active]
    for _ in range(steps):
        r = ys - An @ u
        inside = np.abs(r) <= m
        Af = An[:, free]
        H = Af.T @ (Af * inside[:, None])
        if np.linalg.matrix_rank(H) < free.sum():
            break
        step = np.linalg.solve(H, Af.T @ np.clip(r, -m, m))
        trial = u.copy()
        trial[free] += step
        if np.any(trial[free] < lo[free]):
            break  # would leave the feasible set: keep cvxpy's point
        # the Huber loss is piecewise quadratic: Newton lands on the minimiser once the
        # inside/outside pattern stops changing
        def loss(v):
            rr = np.abs(ys - An @ v)
            return float(np.sum(np.where(rr <= m, rr ** 2, 2 * m * rr - m * m)))
        if loss(trial) > loss(u):
            break
        u = trial
        if np.all((np.abs(ys - An @ u) <= m) == inside):
            break
    return u
