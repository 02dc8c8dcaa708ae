"""The convex relaxation of the ``convex`` method on a candidate grid.

Variables: per candidate j a scaled local force ``φ_j = w_j (a_j, b_j)`` (mm), with
``F_j = a_j t_j + N_j b_j`` (t the tangent, N an orthonormal normal basis) and
``w_j = sqrt(tr H_jj / d)``, plus an epigraph variable ``u_j``. With the reduced data
``R = Λ^½ Vᵀ``, ``c = Λ^-½ Vᵀ g`` of the Gram matrix in these coordinates (eigenvalues
above 1e-12 of the largest), the problem is

    minimize Σ_j u_j   s.t.  ‖R φ − c‖₂ ≤ ρ,  ‖b_j‖ ≤ u_j,  |a_j| ≤ μ u_j,
                             [sign · a_j ≥ 0  or  a_j = 0  for a known sliding rule]

(a second-order cone program; see :mod:`rodforce.solver.methods.convex` for why). Two backends:

- ``clarabel`` (default): the cone program is handed to Clarabel as sparse matrices.
  The sparsity pattern is built once per (M, d, rank, constraint structure) and cached;
  a frame only writes the values of ``R``, ``c`` and ``ρ`` into it (no compile).
- any other installed CVXPY solver: a CVXPY problem with Parameters ``R``, ``c``, ``ρ``
  (DPP), compiled once per key (rank rounded up to a multiple of 16 and zero-padded so
  frames share it) and re-solved. Solvers without second-order cones get the penalized
  form ``‖R φ − c‖² + 2α Σ u_j`` with α found by a secant search on the same residual
  level, and a 16-sided polygon for ``‖b_j‖`` in 3D.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, replace
from functools import lru_cache

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from cvxpy.reductions.solvers import defines as cvx_defines

from rodforce.constraints import ConstraintSet
from rodforce.errors import InputError
from rodforce.solver.fit.batch_qp import local_frames
from rodforce.solver.model.grid import GridSystem
from rodforce.solver.model.low_rank import low_rank_factor

RANK_BUCKET = 16
_CACHE_SIZE = 24
_POLYGON = 16
MAX_PENALIZED_SOLVES = 6


UNRELIABLE = {"PROXQP": "fails the penalized relaxation through CVXPY (0 of 33 frames in "
                         "benchmarks/solvers.py; through qpsolvers it solves them)"}
"""Installed solvers that are accepted but not listed: a request naming one is answered
by the fallback chain, with a warning."""


def available_solvers() -> list[str]:
    """The ``solver`` names the relaxation accepts and solves reliably here (lower case;
    installed CVXPY solvers that take a quadratic or second-order cone program, less
    :data:`UNRELIABLE`)."""
    out = []
    for key in sorted(set(cp.installed_solvers()) - set(UNRELIABLE)):
        try:
            resolve_solver(key)
        except InputError:
            continue
        out.append(key.lower())
    return out


def resolve_solver(name: str | None) -> tuple[str, bool, bool]:
    """(CVXPY solver name, takes second-order cones, use the direct Clarabel path).

    ``None`` and ``"clarabel"`` hand sparse matrices straight to Clarabel; any other
    installed CVXPY solver (or ``"cvxpy:clarabel"``) goes through a cached CVXPY problem.

    Raises
    ------
    ValueError
        ``solver: …`` for an unknown or uninstalled solver, or one that cannot solve a
        quadratic or conic problem.
    """
    if name is None:
        return "CLARABEL", True, True
    key = str(name).strip().upper()
    via_cvxpy = key.startswith("CVXPY:")
    key = key.removeprefix("CVXPY:")
    installed = cp.installed_solvers()
    if key not in installed:
        raise InputError(
            "solver", f"{name!r} is not an installed CVXPY solver; installed: "
            + ", ".join(sorted(s.lower() for s in installed))
        )
    conic = cvx_defines.SOLVER_MAP_CONIC.get(key)
    if conic is not None and cp.SOC in conic.SUPPORTED_CONSTRAINTS:
        return key, True, key == "CLARABEL" and not via_cvxpy
    if key in cvx_defines.QP_SOLVERS:
        return key, False, False
    raise InputError("solver", f"{name!r} solves only linear programs; the relaxation is a "
                     "quadratic / second-order cone program")


@dataclass
class _Compiled:
    problem: cp.Problem
    X: cp.Variable
    u: cp.Variable
    R: cp.Parameter
    c: cp.Parameter
    level: cp.Parameter  # rho (SOCP form) or alpha (penalized form)
    lock: threading.Lock


_CACHE: OrderedDict[tuple, _Compiled] = OrderedDict()
_CACHE_LOCK = threading.Lock()


def _normal_norm(b, u, soc: bool) -> list:
    """``u ≥ ‖b_j‖`` per row of a (M, k) expression (k = 1, 2, or d when μ is None)."""
    k = b.shape[1]
    if k == 1:
        return [u >= b[:, 0], u >= -b[:, 0]]
    if soc:
        return [u >= cp.norm(b, 2, axis=1)]
    ang = np.pi * np.arange(_POLYGON) / _POLYGON
    if k == 2:
        dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    else:  # μ is None in 3D: a box is all a QP-only solver gets
        dirs = np.eye(k)
    D = np.vstack([dirs, -dirs])
    return [b @ D.T <= cp.reshape(u, (u.shape[0], 1), order="C") @ np.ones((1, len(D)))]


def compile_cvxpy(M: int, d: int, r: int, mu: float | None, sign: int | None, soc: bool
                  ) -> _Compiled:
    """The CVXPY problem (DPP, Parameters ``R`` (r, M·d), ``c``, the level) of the
    relaxation for M candidates in d dimensions, friction ``mu`` and sliding ``sign``
    (:func:`sliding_sign`): the cone program, or with ``soc`` false the penalized form
    (module docstring). Uncached: :func:`solve_relaxation` keeps the compiled ones."""
    X = cp.Variable((M, d))  # column 0: scaled tangential part, 1..: scaled normal part
    u = cp.Variable(M)
    R = cp.Parameter((r, M * d))
    c = cp.Parameter(r)
    level = cp.Parameter(nonneg=True)
    resid = R @ cp.vec(X, order="C") - c
    if mu is None:
        cons = _normal_norm(X, u, soc)
    else:
        cons = _normal_norm(X[:, 1:], u, soc) + [cp.abs(X[:, 0]) <= mu * u]
    if sign == 0:
        cons.append(X[:, 0] == 0)
    elif sign is not None:
        cons.append(sign * X[:, 0] >= 0)
    if soc:
        prob = cp.Problem(cp.Minimize(cp.sum(u)), cons + [cp.norm(resid, 2) <= level])
    else:
        prob = cp.Problem(cp.Minimize(cp.sum_squares(resid) + 2 * level * cp.sum(u)), cons)
    return _Compiled(prob, X, u, R, c, level, threading.Lock())


def _compiled(key: tuple) -> _Compiled:
    with _CACHE_LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return hit
    comp = compile_cvxpy(*key[:6])
    with _CACHE_LOCK:
        _CACHE[key] = comp
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return comp


@dataclass
class Relaxation:
    """Solution of the relaxed problem on a grid.

    Attributes
    ----------
    forces_mN : (M, d) force per candidate (global frame, mN).
    strength_mm : (M,) scaled magnitude ``w_j ‖F_j‖`` (≈ displacement norm it causes).
    """

    forces_mN: np.ndarray
    strength_mm: np.ndarray
    status: str
    backend: str
    rank: int
    rho2_mm2: float
    solve_ms: float


def reduce_grid(gs: GridSystem) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Scaled local frames ``L`` (M, d, d), and ``R`` (rank, M*d), ``c`` (rank,) of the
    whitened fit term, ``‖R φ − c‖² = ‖P⊥(A F − y)‖² − const`` on the kept directions."""
    M, d = gs.M, gs.dim
    L = local_frames(gs.tangents) / gs.scale[:, None, None]  # scaled local -> global force
    H4 = gs.H.reshape(M, d, M, d)
    Hl = np.einsum("jab,jakc,kcd->jbkd", L, H4, L, optimize=True).reshape(M * d, M * d)
    gl = np.einsum("jab,ja->jb", L, gs.g.reshape(M, d)).ravel()
    R, lam = low_rank_factor(Hl)
    return L, R, (R @ gl) / lam, len(lam)


def discrepancy(sigma_mm: float, rank: int) -> float:
    """``ρ² = σ² (r + 2 √(2 r))`` (mm²): about the 98th percentile of σ² χ²_r."""
    return float(sigma_mm**2 * (rank + 2.0 * np.sqrt(2.0 * rank)))


def sliding_sign(cs: ConstraintSet) -> int | None:
    """The sign the tangential parts must have under ``cs``'s sliding rule: 1 inserting,
    −1 retracting, 0 none (no tangential force), ``None`` when unknown."""
    return {"inserting": 1, "retracting": -1, "none": 0}.get(cs.sliding.sliding)


def solve_relaxation(
    gs: GridSystem, cs: ConstraintSet, sigma_mm: float, solver: str = "CLARABEL",
    soc: bool = True, direct: bool = True, time_limit_s: float | None = None,
) -> Relaxation:
    """Solve the relaxation (module docstring) on ``gs`` with the chosen backend."""
    M, d = gs.M, gs.dim
    L, R, c, rank = reduce_grid(gs)
    rho2 = discrepancy(sigma_mm, rank)
    sign = sliding_sign(cs)
    t0 = time.perf_counter()
    if direct:
        X, status = _solve_direct(M, d, R, c, rho2, cs.friction.mu, sign, time_limit_s)
    else:
        r = min(M * d, RANK_BUCKET * int(np.ceil(rank / RANK_BUCKET)))
        Rp, cp_ = np.zeros((r, M * d)), np.zeros(r)
        Rp[:rank], cp_[:rank] = R, c
        comp = _compiled((M, d, r, cs.friction.mu, sign, soc, solver))
        opts = {}
        if time_limit_s is not None and solver == "CLARABEL":
            opts["time_limit"] = max(time_limit_s, 1e-3)
        with comp.lock:
            comp.R.value, comp.c.value = Rp, cp_
            if soc:
                status = _solve_socp(comp, rho2, cp_, solver, opts)
            else:
                status = _solve_penalized(comp, Rp, cp_, rho2, solver, sigma_mm)
            X = None if comp.X.value is None else np.array(comp.X.value)
    solve_ms = (time.perf_counter() - t0) * 1e3
    if X is None:
        X = np.zeros((M, d))
        status = "failed"
    F = np.einsum("jab,jb->ja", L, X)
    backend = "clarabel" if direct else f"cvxpy:{solver.lower()}"
    return Relaxation(F, np.linalg.norm(X, axis=1), status, backend, rank, rho2, solve_ms)


@dataclass
class _Pattern:
    """Sparsity of the direct Clarabel problem for one (M, d, r, μ, sign)."""

    A: sp.csc_matrix  # template; data overwritten per frame
    perm: np.ndarray  # CSC slot -> entry of the COO value vector
    vals: np.ndarray  # COO values with R's entries zero
    r_slots: np.ndarray  # COO entries that hold R (row-major)
    mu_slots: np.ndarray  # COO entries that hold −μ
    b: np.ndarray
    rho_row: int
    c_rows: np.ndarray
    q: np.ndarray
    P: sp.csc_matrix
    cones: list


def clarabel_pattern(M: int, d: int, r: int, mu: float | None, sign: int | None) -> _Pattern:
    """The cached structure with μ written into its values (μ as a key missed the cache
    whenever μ changed; a 3D structure takes ~4 ms to build)."""
    pat = _structure(M, d, r, mu is not None, sign)
    if mu is None:
        return pat
    vals = pat.vals.copy()
    vals[pat.mu_slots] = -float(mu)
    return replace(pat, vals=vals)


@lru_cache(maxsize=_CACHE_SIZE)
def _structure(M: int, d: int, r: int, friction: bool, sign: int | None) -> _Pattern:
    n = M * d + M
    ia = np.arange(M) * d  # tangential (scaled) part of candidate j
    iu = M * d + np.arange(M)
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []
    k = 0

    def add(cc: list[np.ndarray], vv: list[float]) -> None:
        nonlocal k
        for col, v in zip(cc, vv, strict=True):
            rows.append(k + np.arange(M))
            cols.append(col)
            vals.append(np.full(M, float(v)))
        k += M

    cones: list = []
    if sign == 0:
        add([ia], [1.0])
        cones.append(clarabel.ZeroConeT(M))
    k_nonneg = k
    if friction:
        if d == 2:  # |b_j| <= u_j
            add([ia + 1, iu], [1.0, -1.0])
            add([ia + 1, iu], [-1.0, -1.0])
        add([ia, iu], [1.0, np.nan])  # |a_j| <= mu u_j (nan: the −μ slots)
        add([ia, iu], [-1.0, np.nan])
    if sign in (1, -1):
        add([ia], [-float(sign)])
    if k > k_nonneg:
        cones.append(clarabel.NonnegativeConeT(k - k_nonneg))
    # ||c - R phi|| <= rho: s = [rho; c - R phi]
    rho_row = k
    rr, cc = np.divmod(np.arange(r * M * d), M * d)
    r_first = sum(len(v) for v in vals)
    rows.append(k + 1 + rr)
    cols.append(cc)
    vals.append(np.zeros(r * M * d))
    c_rows = k + 1 + np.arange(r)
    k += r + 1
    cones.append(clarabel.SecondOrderConeT(r + 1))
    # ||b_j|| <= u_j (3D) or ||phi_j|| <= u_j (no friction bound): s = [u_j; ...]
    width = (d - 1 if d == 3 else 0) if friction else d
    if width:
        first = 1 if friction else 0
        for j in range(M):
            rows.append(k + np.arange(width + 1))
            cols.append(np.r_[iu[j], ia[j] + first + np.arange(width)])
            vals.append(-np.ones(width + 1))
            k += width + 1
            cones.append(clarabel.SecondOrderConeT(width + 1))
    rows_a, cols_a, vals_a = (np.concatenate(x) for x in (rows, cols, vals))
    mu_slots = np.flatnonzero(np.isnan(vals_a))
    vals_a[mu_slots] = 0.0
    tag = sp.csc_matrix((np.arange(1, len(vals_a) + 1, dtype=float), (rows_a, cols_a)),
                        shape=(k, n))
    perm = tag.data.astype(np.int64) - 1
    tag.data = vals_a[perm]
    vals_a.flags.writeable = False  # cached: a frame writes into copies only
    return _Pattern(
        A=tag, perm=perm, vals=vals_a, r_slots=r_first + np.arange(r * M * d),
        mu_slots=mu_slots, b=np.zeros(k), rho_row=rho_row, c_rows=c_rows,
        q=np.r_[np.zeros(M * d), np.ones(M)], P=sp.csc_matrix((n, n)), cones=cones,
    )


def _solve_direct(M, d, R, c, rho2, mu, sign, time_limit_s) -> tuple[np.ndarray | None, str]:
    r = len(c)
    pat = clarabel_pattern(M, d, r, mu, sign)
    vals = pat.vals.copy()
    vals[pat.r_slots] = R.ravel()
    A = sp.csc_matrix((vals[pat.perm], pat.A.indices, pat.A.indptr), shape=pat.A.shape)
    b = pat.b.copy()
    b[pat.c_rows] = c
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    if time_limit_s is not None:
        settings.time_limit = max(float(time_limit_s), 1e-3)
    rho = np.sqrt(rho2)
    status = "failed"
    for _ in range(4):
        b[pat.rho_row] = rho
        sol = clarabel.DefaultSolver(pat.P, pat.q, A, b, pat.cones, settings).solve()
        status = _STATUS.get(str(sol.status), str(sol.status).lower())
        if status != "infeasible":
            break
        # A fixed sliding sign can make the noise level unreachable: widen it.
        rho = max(2.0 * rho, 1e-3 * float(np.linalg.norm(c)))
    if status in ("optimal", "optimal_inaccurate", "time_limit"):
        x = np.asarray(sol.x)
        if np.all(np.isfinite(x)):
            return x[: M * d].reshape(M, d), status
    return None, status


_STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible",
    "MaxTime": "time_limit",
    "MaxIterations": "optimal_inaccurate",
}


def _solve_socp(comp: _Compiled, rho2: float, c: np.ndarray, solver: str, opts: dict) -> str:
    rho = np.sqrt(rho2)
    for _ in range(4):
        comp.level.value = rho
        try:
            comp.problem.solve(solver=solver, **opts)
        except cp.SolverError:
            return "failed"
        if comp.problem.status not in ("infeasible", "infeasible_inaccurate"):
            return comp.problem.status
        # A fixed sliding sign can make the noise level unreachable: widen it.
        rho = max(2.0 * rho, 1e-3 * np.linalg.norm(c))
    return comp.problem.status


def _solve_penalized(comp, R, c, rho2, solver, sigma_mm) -> str:
    """Find α with ``‖R φ(α) − c‖² ≈ ρ²`` (within 15 %): the penalized problem's
    residual grows with α, so a bracketing secant (Illinois) search on log α converges
    in a few solves. The relaxation only screens supports, so moderate solver
    tolerances suffice."""
    kw = {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 20000} if solver == "OSQP" else {}
    lo: tuple[float, float] | None = None  # (log α, f) with f < 0
    hi: tuple[float, float] | None = None  # with f > 0
    log_a, status = float(np.log(max(sigma_mm, 1e-6))), "failed"
    for _ in range(MAX_PENALIZED_SOLVES):
        comp.level.value = float(np.exp(log_a))
        try:
            comp.problem.solve(solver=solver, **kw)
        except cp.SolverError:
            return "failed"
        status = comp.problem.status
        if comp.X.value is None:
            return status
        res = R @ np.asarray(comp.X.value).ravel() - c
        f = float(np.log(max(float(res @ res), 1e-300) / max(rho2, 1e-300)))
        if abs(f) < np.log(1.15):
            break
        if f < 0:
            lo = (log_a, f) if lo is None or log_a > lo[0] else lo
        else:
            hi = (log_a, f) if hi is None or log_a < hi[0] else hi
        if lo is None:
            log_a -= 2.0
        elif hi is None:
            log_a += 2.0
        else:  # regula falsi inside the bracket, kept away from its ends
            t = lo[1] / (lo[1] - hi[1])
            log_a = lo[0] + float(np.clip(t, 0.1, 0.9)) * (hi[0] - lo[0])
    return status
