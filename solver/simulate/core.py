"""Numerical core of the nonlinear rod simulator (:mod:`rodforce.solver.simulate.rod`).

Grid, coefficient fields and the nonlinear solver (Newton + load continuation); the
equations themselves are in :mod:`rodforce.solver.simulate.system`.

Method: multi-domain Chebyshev collocation of the rod equations in *integral* form,
Newton's method with an analytic dense Jacobian, and load continuation.

The rod is cut into domains whose ends include every load point and every breakpoint
of ``EI(s)`` and of the rest curvature, so each domain sees a smooth (analytic) solution
and the kink of the moment at a point load falls exactly on a domain end. Inside a domain
the unknowns live on Chebyshev–Lobatto points, and every integral is the exact integral
of the interpolating polynomial (Clenshaw–Curtis), so the error decays exponentially with
the polynomial degree: with the defaults below, points agree to ≤ 1e-11 mm with a much
finer grid (degree 28, 15 mm domains) on every synthetic family, to ~4e-9 mm in an extreme
112° soft-tip bend, and to 1e-9 L with elliptic-integral elastica solutions.

The equations are integrated from the clamped base (s = L), where position and tangent
are known, toward the tip, which keeps every unknown an O(1) angle/direction and the
Jacobian ``I + Q ∂f/∂x`` well conditioned (no single shooting, whose sensitivity grows
exponentially with the load). Contact loads are follower loads (non-conservative), so we
solve the equilibrium equations themselves rather than minimizing an energy.

Nothing here imports the linearized model: this module is the independent reference.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Protocol

import numpy as np
import scipy.linalg as sla
from numpy.polynomial import chebyshev as cheb

MN_PER_N = 1000.0  # EI is given in N·mm², moments in mN·mm
CHEB_DEGREE = 16  # polynomial degree per domain (17 nodes)
MAX_DOMAIN_MM = 40.0  # longer intervals are split (error ~1e-9 mm at 112° bends, soft tip)
MERGE_MM = 1e-9  # breakpoints closer than this are one breakpoint

# ---------------------------------------------------------------------------- grid


@lru_cache(maxsize=8)
def _reference_domain(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chebyshev–Lobatto nodes on [-1, 1], the "integral to +1" matrix, bary weights.

    Returns ``x`` (M+1,), ``S`` (M+1, M+1) with ``(S f)_i = ∫_{x_i}^{1} p_f`` for the
    interpolant ``p_f`` of nodal values ``f``, and barycentric weights (M+1,).
    """
    m = degree
    x = -np.cos(np.pi * np.arange(m + 1) / m)
    x[0], x[-1] = -1.0, 1.0
    vander = cheb.chebvander(x, m)
    anti = np.empty((m + 1, m + 1))
    for j in range(m + 1):
        e = np.zeros(m + 1)
        e[j] = 1.0
        a = cheb.chebint(e)
        anti[:, j] = cheb.chebval(1.0, a) - cheb.chebval(x, a)
    s_mat = anti @ np.linalg.inv(vander)
    w = (-1.0) ** np.arange(m + 1)
    w[0] *= 0.5
    w[-1] *= 0.5
    return x, s_mat, w


@dataclass(frozen=True)
class Grid:
    """Composite Chebyshev grid on [0, L], domains ordered tip → base.

    Attributes
    ----------
    bounds : ndarray, shape (D+1,)
        Domain ends (mm from the tip), increasing, ``bounds[0] = 0``, ``bounds[-1] = L``.
    s : ndarray, shape (N,)
        Node arclengths (mm); each domain has its own end nodes, so ends are duplicated.
    dom : ndarray of int, shape (N,)
        Domain index of each node.
    Q : ndarray, shape (N, N)
        ``(Q f)_j = ∫_{s_j}^{L} f ds`` (mm · unit of f) for nodal values ``f``.
    degree : int
        Polynomial degree per domain.
    """

    bounds: np.ndarray
    s: np.ndarray
    dom: np.ndarray
    Q: np.ndarray
    degree: int

    @property
    def n(self) -> int:
        return len(self.s)

    def first_node(self, boundary: int) -> int:
        """Index of the first node of the domain that starts at ``bounds[boundary]``."""
        return boundary * (self.degree + 1)

    def boundary_index(self, s_mm: float) -> int:
        """Index of the domain end nearest to ``s_mm`` (a load or breakpoint)."""
        return int(np.argmin(np.abs(self.bounds - s_mm)))


def build_grid(
    length: float,
    breakpoints: Sequence[float],
    degree: int = CHEB_DEGREE,
    max_domain: float = MAX_DOMAIN_MM,
) -> Grid:
    """Grid whose domain ends contain 0, L and every breakpoint in (0, L)."""
    pts = sorted({0.0, float(length)} | {float(b) for b in breakpoints if 0.0 < b < length})
    merged = [pts[0]]
    for p in pts[1:]:
        if p - merged[-1] > MERGE_MM * max(1.0, length):
            merged.append(p)
    merged[-1] = float(length)
    bounds = [merged[0]]
    for a, b in zip(merged[:-1], merged[1:], strict=True):
        pieces = max(1, int(np.ceil((b - a) / max_domain - 1e-12)))
        bounds.extend(a + (b - a) * np.arange(1, pieces + 1) / pieces)
    bounds_arr = np.asarray(bounds)
    bounds_arr[-1] = length
    x, s_mat, _ = _reference_domain(degree)
    nd, np1 = len(bounds_arr) - 1, degree + 1
    half = 0.5 * np.diff(bounds_arr)
    s = (bounds_arr[:-1, None] + half[:, None] * (x[None, :] + 1.0)).ravel()
    s[::np1] = bounds_arr[:-1]
    s[np1 - 1 :: np1] = bounds_arr[1:]
    q = np.zeros((nd * np1, nd * np1))
    for d in range(nd):
        rows = slice(d * np1, (d + 1) * np1)
        q[rows, rows] = half[d] * s_mat
        # a whole proximal domain contributes its full Clenshaw–Curtis integral
        for e in range(d + 1, nd):
            q[rows, e * np1 : (e + 1) * np1] = half[e] * s_mat[0][None, :]
    dom = np.repeat(np.arange(nd), np1)
    return Grid(bounds=bounds_arr, s=s, dom=dom, Q=q, degree=degree)


def domains_of(grid: Grid, s_mm: np.ndarray) -> np.ndarray:
    """Domain of each arclength; a domain end belongs to the proximal domain (s ≥ start)."""
    d = np.searchsorted(grid.bounds, s_mm, side="right") - 1
    return np.clip(d, 0, len(grid.bounds) - 2)


def interpolation_matrix(grid: Grid, s_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric interpolation ``E`` (n_out, N) from grid nodes to ``s_mm`` and domains."""
    x_ref, _, w = _reference_domain(grid.degree)
    dom = domains_of(grid, s_mm)
    a, b = grid.bounds[dom], grid.bounds[dom + 1]
    x = 2.0 * (s_mm - a) / (b - a) - 1.0
    diff = x[:, None] - x_ref[None, :]
    hit = np.abs(diff) < 1e-13
    with np.errstate(divide="ignore", invalid="ignore"):
        c = w[None, :] / diff
    c[hit.any(axis=1)] = 0.0
    c[hit] = 1.0
    c /= c.sum(axis=1, keepdims=True)
    np1 = grid.degree + 1
    e = np.zeros((len(s_mm), grid.n))
    cols = dom[:, None] * np1 + np.arange(np1)[None, :]
    np.put_along_axis(e, cols, c, axis=1)
    return e, dom


# ---------------------------------------------------------------------------- fields


@dataclass(frozen=True)
class Field:
    """A function of arclength that may have kinks or jumps at its breakpoints.

    ``table`` (m, 1 + c): piecewise linear rows ``[s, v_1..v_c]``, non-decreasing s; a
    repeated s is a jump; constant beyond the ends. Or ``func``: ``s -> (n,) / (n, c)``.
    Evaluation takes the domain of each point so that at a domain end the value is the
    limit from inside that domain (a jump in EI is seen correctly on both sides).
    """

    table: np.ndarray | None = None
    func: Callable[[np.ndarray], np.ndarray] | None = None
    ncomp: int = 1
    extra_breaks: tuple[float, ...] = field(default=())

    @property
    def breakpoints(self) -> list[float]:
        pts = list(self.extra_breaks)
        if self.table is not None:
            pts += list(self.table[:, 0])
        return pts

    def __call__(self, grid: Grid, s: np.ndarray, dom: np.ndarray) -> np.ndarray:
        a, b = grid.bounds[dom], grid.bounds[dom + 1]
        if self.table is not None:
            xs, ys = self.table[:, 0], self.table[:, 1:]
            if len(xs) == 1:
                return np.repeat(ys, len(s), axis=0).reshape(len(s), self.ncomp)
            i = np.searchsorted(xs, 0.5 * (a + b), side="right") - 1
            lo, hi = i < 0, i >= len(xs) - 1
            ic = np.clip(i, 0, len(xs) - 2)
            x0, x1 = xs[ic], xs[ic + 1]
            with np.errstate(divide="ignore", invalid="ignore"):
                r = np.where(x1 > x0, (s - x0) / (x1 - x0), 0.0)
            v = ys[ic] + r[:, None] * (ys[ic + 1] - ys[ic])
            v[lo] = ys[0]
            v[hi] = ys[-1]
            return v
        # a callable has unknown jumps: nudge the ends inside their domain
        eps = 1e-10 * (b - a)
        v = np.asarray(self.func(np.clip(s, a + eps, b - eps)), dtype=float)
        return v.reshape(len(s), self.ncomp)


# ---------------------------------------------------------------------------- solver


class EquationSystem(Protocol):
    """``G(x, λ)``, affine in the load factor λ, with its Jacobian ``∂G/∂x``."""

    def initial_guess(self) -> np.ndarray: ...

    def __call__(
        self, x: np.ndarray, lam: float, jac: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]: ...


@dataclass
class SolveInfo:
    """Outcome of :func:`continuation`: λ reached, accepted steps, last max|G|, why."""

    converged: bool
    load_factor: float
    steps: int
    residual: float
    newton_iterations: int
    message: str


def newton(
    system: EquationSystem, x: np.ndarray, lam: float, tol: float, max_iter: int = 15
) -> tuple[np.ndarray, bool, float, int]:
    """Damped Newton on ``G(x, lam) = 0``; returns (x, ok, max|G|, iterations)."""
    g, j = system(x, lam)
    r = float(np.max(np.abs(g)))
    for it in range(max_iter):
        if r <= tol:
            return x, True, r, it
        try:
            dx = sla.lu_solve(sla.lu_factor(j, check_finite=False), -g, check_finite=False)
        except (ValueError, np.linalg.LinAlgError):
            return x, False, r, it
        if not np.all(np.isfinite(dx)):
            return x, False, r, it
        step = 1.0
        while True:
            xt = x + step * dx
            gt, _ = system(xt, lam, jac=False)
            rt = float(np.max(np.abs(gt)))
            if np.isfinite(rt) and (rt <= tol or rt < (1.0 - 1e-4 * step) * r):
                break
            step *= 0.5
            if step < 1.0 / 64.0:
                return x, False, r, it
        x = xt
        g, j = system(x, lam, jac=rt > tol)
        r = rt
    return x, r <= tol, r, max_iter


def _factor(system: EquationSystem, x: np.ndarray, lam: float):
    """LU of the Jacobian at (x, lam) and the sign of its determinant (0 if unusable)."""
    _, jac = system(x, lam)
    try:
        lu, piv = sla.lu_factor(jac, check_finite=False)
    except (ValueError, np.linalg.LinAlgError):
        return None, 0
    d = np.diag(lu)
    if not np.all(np.isfinite(lu)) or np.any(d == 0):
        return None, 0
    swaps = int(np.count_nonzero(piv != np.arange(len(piv))))
    return (lu, piv), int(np.prod(np.sign(d))) * (-1) ** swaps


def continuation(
    system: EquationSystem,
    tol: float,
    max_predict: float = 0.4,
    max_correct: float = 0.2,
    max_steps: int = 100,
    min_dlam: float = 1e-6,
    min_singular_dlam: float = 1e-4,
) -> tuple[np.ndarray, SolveInfo]:
    """Follow the equilibrium from the unloaded shape (λ = 0) to the full load (λ = 1).

    Euler (tangent) predictor ``dx/dλ = −J⁻¹ ∂G/∂λ`` (G is affine in λ, so ``∂G/∂λ =
    G(x, 1) − G(x, 0)``), Newton corrector, adaptive steps. A step is limited so the
    prediction moves no unknown by more than ``max_predict`` (rad, or unit-vector
    components). It is rejected when Newton fails, when it corrects by more than
    ``max_correct``, or when the sign of det J changes: those are the signs of a jump to
    another equilibrium branch (follower loads and near-buckling loads have several; an
    imperfect column beyond its buckling load also has a near-straight unstable state
    that a long step converges to). A sign change that persists down to steps of
    ``min_singular_dlam`` is a genuine singular point on the path; it is crossed and
    reported in the message.
    """
    x, ok, res, iters = newton(system, system.initial_guess(), 0.0, tol, max_iter=40)
    total_iters = iters
    if not ok:
        return x, SolveInfo(False, 0.0, 0, res, iters, "unloaded rest shape did not converge")
    lu, sign = _factor(system, x, 0.0)
    lam, dlam = 0.0, 1.0
    steps = tries = 0
    notes: list[str] = []

    def fail(why: str) -> tuple[np.ndarray, SolveInfo]:
        return x, SolveInfo(False, lam, steps, res, total_iters, f"{why} at λ={lam:.4g}")

    while lam < 1.0:
        if lu is None:
            return fail("singular Jacobian (limit point?)")
        dg = system(x, 1.0, jac=False)[0] - system(x, 0.0, jac=False)[0]
        velocity = sla.lu_solve(lu, -dg, check_finite=False)
        vmax = float(np.max(np.abs(velocity)))
        dlam = min(dlam, 1.0 - lam, max_predict / vmax if vmax > 0 else 1.0)
        while True:
            tries += 1
            if tries > max_steps:
                return fail(f"continuation exceeded {max_steps} trial steps")
            # finish in one go rather than leave a sliver of λ for an extra step
            target = 1.0 if lam + 1.25 * dlam >= 1.0 else lam + dlam
            guess = x + (target - lam) * velocity
            xn, ok, rn, it = newton(system, guess, target, tol)
            total_iters += it
            if ok and float(np.max(np.abs(xn - guess))) <= max_correct:
                lu_n, sign_n = _factor(system, xn, target)
                if sign_n == sign or (target - lam) <= min_singular_dlam:
                    break
            dlam = 0.25 * min(dlam, target - lam)
            if dlam < min_dlam:
                return fail(f"continuation step fell below {min_dlam:g}")
        if sign_n != sign:
            notes.append(f"crossed a singular point near λ={target:.4g}")
        x, lam, res, lu, sign = xn, target, rn, lu_n, sign_n
        steps += 1
        dlam *= 2.0 if it <= 3 else (1.0 if it <= 5 else 0.5)
    return x, SolveInfo(True, 1.0, steps, res, total_iters, "; ".join(["converged", *notes]))
