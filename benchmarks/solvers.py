"""Solver comparison on the problems ``convex`` and ``global`` pose.

Usage::

    python benchmarks/solvers.py --quick            # < 3 min on 2 cores
    python benchmarks/solvers.py --out DIR --solvers clarabel,osqp

Method of qpbenchmark (qpsolvers/qpbenchmark), applied to our own problems: per solver and
accuracy level (absolute tolerance eps = 1e-4 or 1e-8 set explicitly for every solver,
relative tolerances 0 as qpbenchmark does), the **success rate** (reported success *and*
primal residual, dual residual and duality gap ≤ eps *and* cost within eps of a Clarabel
reference solved at 1e-10, or 1e-9 where it stops short), the **shifted geometric mean**
of runtime (shift 10 ms, failures counted at the time limit, normalized so the best solver
is 1.0), and shifted geometric means of the residuals (shift 10, failures counted at eps;
absolute values, since a best residual of 0 makes ratios meaningless). Solvers without a
time limit (DAQP, ProxQP, quadprog, ECOS, PIQP) cannot be interrupted inside their C
loops, so the relaxation solves and the pipeline frames run in a forked child that is
killed at the limit.

Problems, extracted through the methods' own builders (nothing re-derived; the direct
path fills the pattern's values exactly as ``relaxation._solve_direct`` does):

- (a) the group-sparse relaxation of :mod:`rodforce.solver.search.relaxation` per benchmark frame:
the
  SOCP (direct Clarabel matrices of ``clarabel_pattern``, as the default ``convex`` path,
  and the CVXPY problem of ``compile_cvxpy`` for every SOC solver), and the penalized QP the
  QP-only solvers get, at the α that makes it equivalent (α = ρ / λ, λ the SOC multiplier of the
  reference), through CVXPY and, as the matrices CVXPY hands to QP solvers, qpsolvers;
- (b) the tiny friction QPs of ``known`` and ``global``: recorded as
  :mod:`rodforce.solver.fit.small_qp` hands them to DAQP (Jacobi-scaled),
  solved again
  through qpsolvers and through one DPP CVXPY problem per shape;
- (c) the MIQP of :mod:`rodforce.solver.search.miqp` on a 5 mm grid, SCIP only, against the exact
  support search (:mod:`rodforce.solver.search.branch_bound`) as reference.

Residuals are those of the standard form the solver received (CVXPY's canonical cone or
QP program, the direct Clarabel matrices, or qpsolvers' problem), in ∞-norm; the dual
residual includes the dual-cone violation. The force error comes from the whole
``convex`` pipeline with ``Problem.solver`` set (it takes no tolerances: the pipeline's
own settings), scored against the simulator's truth by :mod:`rodforce.solver.evaluation.scoring`.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import pickle  # noqa: E402
import select  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from dataclasses import asdict, dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import clarabel  # noqa: E402
import cvxpy as cp  # noqa: E402
import numpy as np  # noqa: E402
import qpsolvers  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from cvxpy import settings as cvx_s  # noqa: E402
from cvxpy.constraints import SOC, Zero  # noqa: E402
from cvxpy.reductions.solvers.qp_solvers.qp_solver import QpSolver  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.run_all import environment_lines  # noqa: E402
from rodforce.constraints import ConstraintSet  # noqa: E402
from rodforce.solver.evaluation.runs import problem_from_case, score_result  # noqa: E402
from rodforce.solver.evaluation.scoring import Summary  # noqa: E402
from rodforce.solver.evaluation.synthetic import make_cases  # noqa: E402
from rodforce.solver.fit import small_qp  # noqa: E402
from rodforce.solver.methods.estimate import build_model, estimate, load_methods  # noqa: E402
from rodforce.solver.model.design import build_grid_system  # noqa: E402
from rodforce.solver.model.grid import candidate_grid, noise_sigma_mm  # noqa: E402
from rodforce.solver.search import relaxation as rl  # noqa: E402

LEVELS = {"low": 1e-4, "high": 1e-8}
REFERENCE_TOLS = (1e-10, 1e-9, 1e-8)
"""Clarabel's reference tolerance, tightest first: at 1e-10 it sometimes stops with
AlmostSolved (last-bit differences of the eigen-factor decide), then 1e-9 is used."""
SHIFT_MS = 10.0
RESIDUAL_SHIFT = 10.0
LIMIT_S = {"relaxation": 2.0, "friction": 1.0, "miqp": 20.0}
SEED = 4242
QUICK = {"families": {"planar": 2, "3d": 1}, "friction_cap": 30, "miqp_frames": 2,
         "miqp_limit_s": 10.0, "pipeline_limit_s": 8.0}
FULL = {"families": {"planar": 8, "soft_tip": 4, "3d": 4}, "friction_cap": None,
        "miqp_frames": 6, "miqp_limit_s": 30.0, "pipeline_limit_s": 120.0}
QP_SOLVERS = tuple(qpsolvers.available_solvers)
CVXPY_SOLVERS = tuple(s for s in cp.installed_solvers() if s != "SCIPY")  # SCIPY: LP only


def cvxpy_options(solver: str, eps, limit) -> dict:
    """Explicit tolerances per CVXPY solver (the names its interfaces pass on). As in
    qpbenchmark, tolerances are absolute and relative ones are set to 0, since success
    is judged on absolute residuals."""
    gap = {"eps_abs": eps, "eps_rel": 0.0, "eps_duality_gap_abs": eps,
           "eps_duality_gap_rel": 0.0, "check_duality_gap": True}
    ecos = {"feastol": eps, "abstol": eps, "reltol": eps}  # ECOS needs reltol > 0
    return {
        "CLARABEL": {"tol_feas": eps, "tol_gap_abs": eps, "tol_gap_rel": 0.0,
                     "time_limit": limit},
        "ECOS": ecos, "ECOS_BB": ecos,
        "SCS": {"eps_abs": eps, "eps_rel": 0.0, "time_limit_secs": limit},
        "OSQP": {"eps_abs": eps, "eps_rel": 0.0, "polishing": True, "max_iter": 100_000,
                 "time_limit": limit},
        "PIQP": gap,
        "PROXQP": {"eps_abs": eps, "eps_rel": 0.0},  # CVXPY passes no duality-gap option on
        "DAQP": {"primal_tol": eps, "dual_tol": eps},
        "HIGHS": {"primal_feasibility_tolerance": eps, "dual_feasibility_tolerance": eps,
                  "time_limit": limit},
        "SCIP": {"scip_params": {"numerics/feastol": eps, "numerics/dualfeastol": eps,
                                 "limits/gap": eps, "limits/time": limit}},
    }[solver]


def qpsolvers_options(solver: str, eps, limit) -> dict:
    """Explicit tolerances per qpsolvers backend (qpbenchmark's names and choices:
    absolute tolerances, relative ones 0; quadprog has none)."""
    gap = {"eps_abs": eps, "eps_rel": 0.0, "eps_duality_gap_abs": eps,
           "eps_duality_gap_rel": 0.0, "check_duality_gap": True}
    return {
        "clarabel": {"tol_feas": eps, "tol_gap_abs": eps, "tol_gap_rel": 0.0,
                     "time_limit": limit},
        "daqp": {"primal_tol": eps, "dual_tol": eps},
        "ecos": {"feastol": eps, "abstol": eps, "reltol": eps},  # reltol must be > 0
        "highs": {"primal_feasibility_tolerance": eps, "dual_feasibility_tolerance": eps,
                  "time_limit": limit},
        "osqp": {"eps_abs": eps, "eps_rel": 0.0, "polishing": True, "max_iter": 100_000,
                 "time_limit": limit, "raise_error": False},
        "piqp": gap, "proxqp": gap, "quadprog": {},
        "scs": {"eps_abs": eps, "eps_rel": 0.0, "time_limit_secs": limit},
    }[solver]


@dataclass
class Run:
    """One solve: ``found`` is the solver's own claim, ``success`` the validated one."""

    part: str  # relaxation | friction | miqp
    form: str  # socp | penalized qp | qp | miqp K=k
    interface: str  # direct | cvxpy | qpsolvers | rodforce.solver.search.miqp
    solver: str
    level: str
    problem: str
    found: bool
    runtime_ms: float
    primal: float = np.nan
    dual: float = np.nan
    gap: float = np.nan
    cost_error: float = np.nan  # |f - f_ref| / (1 + |f_ref|)
    success: bool = False
    note: str = ""
    same_support: float = np.nan
    limit_ms: float = np.nan

    def validate(self, eps: float, limit_s: float) -> Run:
        """Success as qpbenchmark judges it; a failed check is appended to the note."""
        self.limit_ms = 1e3 * limit_s
        if self.runtime_ms > self.limit_ms:
            self.found, self.note = False, self.note or "time limit"
        checks = {"primal": self.primal, "cost": self.cost_error, "dual": self.dual,
                  "gap": self.gap}
        optional = ("dual", "gap")  # no multipliers (SCIP): not checked
        bad = [f"{k} {v:.0e}" if np.isfinite(v) else f"{k} n/a" for k, v in checks.items()
               if not (np.isfinite(v) and v <= eps) and (np.isfinite(v) or k not in optional)]
        self.success = bool(self.found and not bad)
        if self.found and bad:
            self.note = f"{self.note or 'found'}: {', '.join(bad)} > eps"
        return self


# -- residuals of a standard form: A x + b in K, min ½ xᵀPx + qᵀx (CVXPY's convention) ---
def _cone_violation(v: np.ndarray, blocks) -> float:
    out, off = 0.0, 0
    for kind, n in blocks:
        w = v[off:off + n]
        off += n
        if kind == "zero":
            out = max(out, float(np.max(np.abs(w), initial=0.0)))
        elif kind == "nonneg":
            out = max(out, float(np.max(-w, initial=0.0)))
        elif kind == "free":
            continue
        else:
            out = max(out, float(np.linalg.norm(w[1:]) - w[0]))
    return max(out, 0.0)


def kkt(P, q, A, b, blocks, x, z) -> tuple[float, float, float]:
    """Primal residual, dual residual (stationarity and dual-cone), duality gap."""
    Px = P @ x if P is not None else np.zeros_like(x)
    primal = _cone_violation(A @ x + b, blocks)
    if z is None or not np.all(np.isfinite(z)):
        return primal, np.nan, np.nan
    dual_blocks = [("free" if k == "zero" else k, n) for k, n in blocks]
    dual = max(float(np.max(np.abs(Px + q - A.T @ z), initial=0.0)),
               _cone_violation(z, dual_blocks))
    return primal, dual, abs(float(x @ Px + q @ x + b @ z))


def _canonical_kkt(data, chain, inv, raw) -> tuple[float, float, float]:
    """Residuals in the canonical program CVXPY handed to the solver."""
    pp = data[cvx_s.PARAM_PROB]
    sol = chain.solver.invert(raw, inv[-1])
    if sol.status not in cvx_s.SOLUTION_PRESENT:
        return np.nan, np.nan, np.nan
    n = pp.x.size
    x = np.ravel(next(iter(sol.primal_vars.values())))[:n]  # SCIP appends cone helpers
    if pp.P is not None:
        P, q, _, A, b = pp.apply_parameters(quad_obj=True)
        P = P if P.shape == (n, n) else None
    else:
        (q, _, A, b), P = pp.apply_parameters(), None
    # QP interfaces report equality multipliers with the opposite sign to the conic ones.
    flip = isinstance(chain.solver, QpSolver)
    blocks, zs = [], []
    for con in pp.constraints:
        kind = "zero" if isinstance(con, Zero) else "soc" if isinstance(con, SOC) else "nonneg"
        sizes = con.cone_sizes() if kind == "soc" else [con.size]
        blocks += [(kind, int(m)) for m in sizes]
        v = (sol.dual_vars or {}).get(con.id)
        v = np.full(con.size, np.nan) if v is None else np.concatenate(
            [np.ravel(a) for a in v]) if isinstance(v, list | tuple) else np.ravel(v)
        zs.append(-v if flip and kind == "zero" else v)
    return kkt(P, q, sp.csr_matrix(A), b, blocks, x, np.concatenate(zs))


def solve_cvxpy(prob: cp.Problem, solver: str, opts: dict) -> tuple:
    """One timed re-solve of a compiled problem (parameters applied, solve, unpack):
    (found, ms, (primal, dual, gap), objective, status)."""
    try:
        prob.get_problem_data(solver, solver_opts=dict(opts))  # compile (cached), untimed
        t0 = time.perf_counter()
        data, chain, inv = prob.get_problem_data(solver, solver_opts=dict(opts))
        raw = chain.solver.solve_via_data(data, False, False, dict(opts))
        prob.unpack_results(raw, chain, inv)
        ms = (time.perf_counter() - t0) * 1e3
    except Exception as exc:  # a solver error is a failure, not a crash
        return False, np.inf, (np.nan,) * 3, np.nan, f"{type(exc).__name__}: {exc}"[:80]
    status = prob.status
    if solver == "SCIP" and status == cp.OPTIMAL_INACCURATE:
        # CVXPY maps SCIP's "gaplimit" (the requested gap reached) to optimal_inaccurate
        status = prob.solver_stats.extra_stats["model"].getStatus()
    found = status in (cp.OPTIMAL, "gaplimit")
    return (found, ms, _canonical_kkt(data, chain, inv, raw),
            prob.value if found else np.nan, status)


def solve_qpsolvers(qp: qpsolvers.Problem, solver: str, opts: dict, offset: float = 0.0):
    """(found, ms, (primal, dual, gap), cost + offset, note) by qpsolvers.solve_problem."""
    try:
        t0 = time.perf_counter()
        sol = qpsolvers.solve_problem(qp, solver, **opts)
        ms = (time.perf_counter() - t0) * 1e3
    except Exception as exc:
        return False, np.inf, (np.nan,) * 3, np.nan, f"{type(exc).__name__}: {exc}"[:80]
    if not sol.found or sol.x is None:
        return False, ms, (np.nan,) * 3, np.nan, "not found"
    res = []
    for f in (sol.primal_residual, sol.dual_residual, sol.duality_gap):
        try:
            res.append(float(f()))
        except Exception:  # a backend without multipliers
            res.append(np.nan)
    return True, ms, tuple(res), cost(qp, np.asarray(sol.x)) + offset, ""


GRACE_S = 0.5


def isolated(fn, *args, timeout_s: float):
    """``fn(*args)`` in a forked child, or None if it has not returned after
    ``timeout_s``. DAQP, ProxQP, quadprog, ECOS and PIQP take no time limit, and a
    solver's C loop cannot be interrupted from Python: the child is killed instead."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: run, send the pickled outcome, leave without cleanup
        os.close(r)
        try:
            payload = pickle.dumps(("ok", fn(*args)))
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            payload = pickle.dumps(("error", f"{type(exc).__name__}: {exc}"[:200]))
        with os.fdopen(w, "wb") as f:
            f.write(payload)
        os._exit(0)
    os.close(w)
    chunks, deadline = [], time.monotonic() + timeout_s
    try:
        while True:
            ready, _, _ = select.select([r], [], [], max(deadline - time.monotonic(), 0.0))
            if not ready:
                os.kill(pid, signal.SIGKILL)
                return None
            chunk = os.read(r, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(r)
        os.waitpid(pid, 0)
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "error":
        raise RuntimeError(value)
    return value


def guarded(fn, *args, limit_s: float) -> tuple:
    """:func:`isolated` for a solve returning (found, ms, residuals, cost, note)."""
    out = isolated(fn, *args, timeout_s=limit_s + GRACE_S)
    return out if out is not None else (False, 1e3 * limit_s, (np.nan,) * 3, np.nan,
                                        "killed at the time limit")


def for_backend(qp: qpsolvers.Problem, solver: str) -> qpsolvers.Problem:
    """The problem in the matrix format the backend takes natively (dense or CSC)."""
    dense = solver in qpsolvers.dense_solvers and (
        solver not in qpsolvers.sparse_solvers or qp.P.shape[0] <= 12)
    conv = (lambda M: M.toarray() if sp.issparse(M) else M) if dense else (
        lambda M: sp.csc_matrix(M) if M is not None else None)
    return qpsolvers.Problem(conv(qp.P), qp.q, conv(qp.G), qp.h, conv(qp.A), qp.b)


def cost(qp: qpsolvers.Problem, x: np.ndarray) -> float:
    return float(0.5 * x @ (qp.P @ x) + qp.q @ x)


# -- frames ----------------------------------------------------------------------------
@dataclass
class Frame:
    name: str
    case: object
    points: np.ndarray


def make_frames(families: dict[str, int], seed: int = SEED) -> list[Frame]:
    """Noisy (0.1 mm) views of simulated cases, as the accuracy and speed benchmarks."""
    out = []
    for fam, n in families.items():
        rng = np.random.default_rng([seed, len(fam)])
        for i, case in enumerate(make_cases(seed, n, family=fam)):
            out.append(Frame(f"{fam}-{i}", case, case.noisy_points(0.1, rng)))
    return out


def frame_problem(frame: Frame, method: str, grid_mm: float = 1.0, **kw):
    prob = problem_from_case(frame.case, frame.points, method=method, **kw)
    if method == "known":
        return prob
    return replace(prob, contacts=replace(prob.contacts, search_range_mm=(0.0, 140.0),
                                          grid_spacing_mm=grid_mm))


# -- (a) the relaxation ------------------------------------------------------------------
@dataclass
class Relax:
    """One frame's relaxation data as ``solve_relaxation`` builds it (R, c unpadded for
    the direct path, padded to the rank bucket for the CVXPY path)."""

    M: int
    d: int
    R: np.ndarray
    c: np.ndarray
    rho: float
    mu: float | None
    sign: int | None
    Rp: np.ndarray
    cpad: np.ndarray


def relaxation_problem(frame: Frame) -> Relax:
    prob = frame_problem(frame, "convex")
    model = build_model(prob)
    cs = ConstraintSet.from_problem(prob, model.cl.length_mm)
    gs = build_grid_system(model, candidate_grid(cs.search_range, 1.0))
    sigma = noise_sigma_mm(model.y.reshape(model.n, model.dim))
    _, R, c, rank = rl.reduce_grid(gs)
    M, d = gs.M, gs.dim
    r = min(M * d, rl.RANK_BUCKET * int(np.ceil(rank / rl.RANK_BUCKET)))
    Rp, cpad = np.zeros((r, M * d)), np.zeros(r)
    Rp[:rank], cpad[:rank] = R, c
    return Relax(M, d, R, c, float(np.sqrt(rl.discrepancy(sigma, rank))), cs.friction.mu,
                 rl.sliding_sign(cs), Rp, cpad)


def compiled(rx: Relax, soc: bool, level: float) -> cp.Problem:
    """The DPP problem of ``relaxation.compile_cvxpy`` with this frame's parameter values."""
    comp = rl.compile_cvxpy(rx.M, rx.d, len(rx.cpad), rx.mu, rx.sign, soc)
    comp.R.value, comp.c.value, comp.level.value = rx.Rp, rx.cpad, level
    return comp.problem


def relaxation_runs(frame: Frame, names: set[str], log) -> list[Run]:
    """Every solver on the relaxation of one frame; each solve in a child process that
    is killed at the time limit."""
    rx = relaxation_problem(frame)
    ok, f_ref, lam = False, np.nan, np.nan
    for tol in REFERENCE_TOLS:
        ok, _, _, f_ref, lam = _direct(rx, tol, 60.0)
        if ok:
            break
    if not ok:
        print(f"  {frame.name}: reference relaxation failed; frame skipped", file=log)
        return []
    alpha = rx.rho / max(lam, 1e-300)  # penalized form with the same minimizer
    lim, runs = LIMIT_S["relaxation"], []

    def add(form, interface, solver, level, out, f0):
        ok, ms, res, f, note = out
        runs.append(Run("relaxation", form, interface, solver, level, frame.name, ok, ms,
                        *res, abs(f - f0) / (1 + abs(f0)), note=note)
                    .validate(LEVELS[level], lim))

    if "clarabel" in names:
        for level, eps in LEVELS.items():
            ok, ms, res, f, _ = guarded(_direct, rx, eps, lim, limit_s=lim)
            add("socp", "direct", "clarabel", level, (ok, ms, res, f, ""), f_ref)
    qp, f_pen, offset = _penalized_qp(compiled(rx, False, alpha))
    for solver in CVXPY_SOLVERS:
        if solver.lower() not in names:
            continue
        _, soc, _ = rl.resolve_solver(solver)  # the form ``convex`` gives this solver
        prob = compiled(rx, soc, rx.rho if soc else alpha)
        with contextlib.suppress(Exception):  # compile here, so every child inherits it
            prob.get_problem_data(solver)
        for level, eps in LEVELS.items():
            out = guarded(solve_cvxpy, prob, solver, cvxpy_options(solver, eps, lim),
                          limit_s=lim)
            add("socp" if soc else "penalized qp", "cvxpy", solver.lower(), level, out,
                f_ref if soc else f_pen)
    for solver in (s for s in QP_SOLVERS if s in names):
        sub = for_backend(qp, solver)
        for level, eps in LEVELS.items():
            out = guarded(solve_qpsolvers, sub, solver, qpsolvers_options(solver, eps, lim),
                          offset, limit_s=lim)
            add("penalized qp", "qpsolvers", solver, level, out, f_pen)
    return runs


def _direct(rx: Relax, eps: float, limit_s: float):
    """The default ``convex`` path: the cached sparse pattern with this frame's values
    (as ``relaxation._solve_direct``), solved by Clarabel with explicit tolerances.
    Returns (found, ms, residuals, Σu, SOC multiplier)."""
    t0 = time.perf_counter()
    pat = rl.clarabel_pattern(rx.M, rx.d, len(rx.c), rx.mu, rx.sign)
    vals = pat.vals.copy()
    vals[pat.r_slots] = rx.R.ravel()
    A = sp.csc_matrix((vals[pat.perm], pat.A.indices, pat.A.indptr), shape=pat.A.shape)
    b = pat.b.copy()
    b[pat.c_rows], b[pat.rho_row] = rx.c, rx.rho
    st = clarabel.DefaultSettings()
    st.verbose, st.time_limit, st.max_iter = False, float(limit_s), 500
    st.tol_feas = st.tol_gap_abs = float(eps)
    st.tol_gap_rel = 0.0
    sol = clarabel.DefaultSolver(pat.P, pat.q, A, b, pat.cones, st).solve()
    ms = (time.perf_counter() - t0) * 1e3
    if str(sol.status) != "Solved":
        return False, ms, (np.nan,) * 3, np.nan, np.nan
    x, z = np.asarray(sol.x), np.asarray(sol.z)
    kinds = {"ZeroConeT": "zero", "NonnegativeConeT": "nonneg", "SecondOrderConeT": "soc"}
    blocks = [(kinds[type(k).__name__], int(k.dim)) for k in pat.cones]
    res = kkt(None, pat.q, -A, b, blocks, x, z)  # Clarabel: A x + s = b, s in K
    return True, ms, res, float(pat.q @ x), float(z[pat.rho_row])


def _penalized_qp(prob: cp.Problem) -> tuple[qpsolvers.Problem, float, float]:
    """The QP CVXPY hands to QP solvers for the penalized form, its reference cost
    (Clarabel, :func:`reference_cost`; CVXPY's objective offset included) and that offset."""
    data, _, _ = prob.get_problem_data(cp.OSQP)
    offset = float(data[cvx_s.PARAM_PROB].apply_parameters(quad_obj=True)[2])
    qp = qpsolvers.Problem(data[cvx_s.P], data[cvx_s.Q], data[cvx_s.F], data[cvx_s.G],
                           data[cvx_s.A], data[cvx_s.B])
    return qp, reference_cost(qp, offset), offset


def reference_cost(qp: qpsolvers.Problem, offset: float = 0.0) -> float:
    """Cost of Clarabel's solution at the tightest of :data:`REFERENCE_TOLS` it reaches
    (NaN if none)."""
    sub = for_backend(qp, "clarabel")
    for tol in REFERENCE_TOLS:
        ok, _, _, f, _ = solve_qpsolvers(sub, "clarabel", qpsolvers_options("clarabel", tol,
                                                                            60.0), offset)
        if ok:
            return f
    return np.nan


# -- (b) the tiny friction QPs of known / global ------------------------------------------
@contextlib.contextmanager
def recording_small_qps(store: list):
    """Record every QP that :mod:`rodforce.solver.fit.small_qp` hands to DAQP (its first
    backend, called directly), as handed (Jacobi-scaled: ``min ½ xᵀ P x + qᵀ x``), while
    the pipeline runs on unchanged."""
    real = small_qp._daqp

    def record(P, q, G=None, h=None, A=None, b=None):
        store.append([None if m is None else m.toarray() if sp.issparse(m) else
                      np.array(m, float) for m in (P, q, G, h, A, b)])
        return real(P, q, G, h, A, b)

    small_qp._daqp = record
    try:
        yield
    finally:
        small_qp._daqp = real


def friction_qps(frame: Frame, cap: int | None) -> list[tuple[str, qpsolvers.Problem]]:
    """The distinct small QPs of ``known`` (true positions) and ``global`` on a frame,
    at most ``cap`` of them (evenly spaced, so both paths stay represented)."""
    out, seen = [], set()
    for method in ("known", "global"):
        store: list = []
        with recording_small_qps(store):
            estimate(frame_problem(frame, method, max_forces=2))
        for mats in store:
            key = b"".join(m.tobytes() for m in mats if m is not None)
            if key not in seen:
                seen.add(key)
                out.append((f"{frame.name}/{method}#{len(out)}", qpsolvers.Problem(*mats)))
    if cap and len(out) > cap:
        out = [out[i] for i in np.linspace(0, len(out) - 1, cap).round().astype(int)]
    return out


class TinyQP:
    """One DPP problem per shape, re-solved per QP: min ½‖L x‖² + qᵀx, G x ≤ h, A x = b
    with LᵀL = P (``quad_form`` with a parameter P is not DPP)."""

    def __init__(self, n: int, m: int, p: int):
        self.x, self.L, self.q = cp.Variable(n), cp.Parameter((n, n)), cp.Parameter(n)
        self.G, self.h = cp.Parameter((m, n)), cp.Parameter(m)
        self.A, self.b = cp.Parameter((p, n)), cp.Parameter(p)
        cons = ([self.G @ self.x <= self.h] if m else []) + ([self.A @ self.x == self.b] if p
                                                              else [])
        obj = 0.5 * cp.sum_squares(self.L @ self.x) + self.q @ self.x
        self.problem = cp.Problem(cp.Minimize(obj), cons)

    def load(self, qp: qpsolvers.Problem) -> cp.Problem:
        w, V = np.linalg.eigh(0.5 * (qp.P + qp.P.T))
        self.L.value = np.sqrt(np.clip(w, 0.0, None))[:, None] * V.T
        self.q.value = qp.q
        if qp.G is not None:
            self.G.value, self.h.value = qp.G, qp.h
        if qp.A is not None:
            self.A.value, self.b.value = qp.A, qp.b
        return self.problem


def friction_runs(frame: Frame, names: set[str], cap: int | None, log) -> list[Run]:
    runs, lim, tiny = [], LIMIT_S["friction"], {}
    for name, qp in friction_qps(frame, cap):
        f0 = reference_cost(qp)
        if not np.isfinite(f0):
            print(f"  {name}: reference failed; QP skipped", file=log)
            continue

        def add(interface, solver, level, out, name=name, f0=f0):
            ok, ms, res, f, note = out
            runs.append(Run("friction", "qp", interface, solver, level, name, ok, ms, *res,
                            abs(f - f0) / (1 + abs(f0)), note=note).validate(LEVELS[level], lim))

        # One untimed solve per (QP, solver) first: the first call after another
        # solver's pays cache misses (2-3x on these microsecond solves).
        for solver in (s for s in QP_SOLVERS if s in names):
            sub = for_backend(qp, solver)
            solve_qpsolvers(sub, solver, qpsolvers_options(solver, LEVELS["low"], lim))
            for level, eps in LEVELS.items():
                add("qpsolvers", solver, level,
                    solve_qpsolvers(sub, solver, qpsolvers_options(solver, eps, lim)))
        shape = (len(qp.q), 0 if qp.G is None else len(qp.G), 0 if qp.A is None else len(qp.A))
        for solver in (s for s in CVXPY_SOLVERS if s.lower() in names and s != "ECOS_BB"):
            prob = tiny.setdefault((shape, solver), TinyQP(*shape)).load(qp)
            solve_cvxpy(prob, solver, cvxpy_options(solver, LEVELS["low"], lim))
            for level, eps in LEVELS.items():
                add("cvxpy", solver.lower(), level,
                    solve_cvxpy(prob, solver, cvxpy_options(solver, eps, lim)))
    return runs


# -- (c) the MIQP of rodforce.solver.search.miqp
# ---------------------------------------------------------
MIQP_GRID_MM = 5.0
_WARM = {"miqp": False}


def miqp_runs(frame: Frame, limit_s: float, log) -> list[Run]:
    """SCIP on the mixed-integer form, one solve per number of forces, checked against
    the exact support search on the same grid (its residual is the reference cost)."""
    from rodforce.solver.search.bounds import LocalGram
    from rodforce.solver.search.branch_bound import enumerate_bounds, search_size
    from rodforce.solver.search.miqp import SCIP_PARAMS, solve_miqp

    prob = frame_problem(frame, "global", grid_mm=MIQP_GRID_MM, max_forces=2)
    model = build_model(prob)
    cs = ConstraintSet.from_problem(prob, model.cl.length_mm)
    grid = candidate_grid(cs.search_range, MIQP_GRID_MM)
    gs = build_grid_system(model, grid)
    bounds = enumerate_bounds(gs, cs, (1, 2), LocalGram.build(gs.H, gs.g, gs.tangents))
    if not _WARM["miqp"]:  # the first SCIP solve of a process pays ~1.5 s of set-up
        with contextlib.suppress(Exception):
            solve_miqp(gs, cs, 1, 1.0)
        _WARM["miqp"] = True
    runs = []
    for K in (1, 2):
        ref = search_size(gs, K, cs, bounds[K])
        for level, eps in LEVELS.items():
            params = {**SCIP_PARAMS, "limits/gap": eps, "numerics/feastol": eps,
                      "numerics/dualfeastol": eps}
            t0 = time.perf_counter()
            try:
                r = solve_miqp(gs, cs, K, limit_s, scip_params=params)
                note = "infeasible" if r is None else r.status
            except Exception as exc:
                r, note = None, f"{type(exc).__name__}: {exc}"[:80]
            ms = (time.perf_counter() - t0) * 1e3
            run = Run("miqp", f"miqp K={K}", "rodforce.solver.search.miqp", "scip", level,
                      f"{frame.name}/K{K}", r is not None and note in ("optimal", "gaplimit"),
                      ms, note=note)
            if r is not None:
                F = r.x.reshape(gs.M, gs.dim)[r.support]
                run.primal = max(cs.violations(grid[r.support], F, gs.tangents[r.support])
                                 .values(), default=0.0)
                run.gap = r.gap / (1 + abs(r.rss))
                run.cost_error = abs(r.rss - ref.rss) / (1 + abs(ref.rss))
                run.same_support = float(np.array_equal(r.support, ref.support))
            runs.append(run.validate(eps, limit_s))
            print(f"  {frame.name} K={K} {level}: {note}, {ms:.0f} ms", file=log)
    return runs


# -- force error of the whole pipeline per Problem.solver -------------------------------
def pipeline_choices(names: set[str]) -> list[tuple[str, str | None, str]]:
    """(method, Problem.solver, label) for every solver ``convex`` accepts."""
    out = [("convex", None, "clarabel (direct)")] if "clarabel" in names else []
    for s in CVXPY_SOLVERS:
        if s.lower() in names:
            out.append(("convex", "cvxpy:clarabel" if s == "CLARABEL" else s.lower(),
                        f"{s.lower()} (cvxpy)"))
    return out


def _pipeline_frame(frame: Frame, method: str, grid_mm: float, solver: str | None, kw: dict):
    res = estimate(frame_problem(frame, method, grid_mm=grid_mm, solver=solver, **kw))
    cert = res.certificate or {}
    return (score_result(frame.case, res), res.time_ms,
            cert.get("relaxation", {}).get("status", "optimal"), cert.get("fallback"))


def pipeline_rows(frames: list[Frame], choices, log, limit_s: float, grid_mm: float = 1.0,
                  **kw) -> list[dict]:
    """The whole method per ``Problem.solver``, each frame in a child killed after
    ``limit_s``. A frame answered by a fallback (``estimate``'s chain) is counted as
    such and left out of the errors: they are meant to be the requested solver's."""
    load_methods()  # imported once, inherited by every child
    rows = []
    for method, solver, label in choices:
        summ, times, n = Summary(), [], {"errors": 0, "timeouts": 0, "fell back": 0, "bad": 0}
        for fr in frames:
            try:
                out = isolated(_pipeline_frame, fr, method, grid_mm, solver, kw,
                               timeout_s=limit_s)
            except RuntimeError as exc:
                n["errors"] += 1
                print(f"  {method}/{label} {fr.name}: {exc}", file=log)
                continue
            if out is None:
                n["timeouts"] += 1
                print(f"  {method}/{label} {fr.name}: killed after {limit_s:g} s", file=log)
                continue
            score, ms, relax_status, fallback = out
            if fallback:
                n["fell back"] += 1
                print(f"  {method}/{label} {fr.name}: fell back ({fallback[0]['reason']})",
                      file=log)
                continue
            summ.add(score)
            times.append(ms)
            n["bad"] += relax_status != "optimal"
        have = bool(summ.frames)
        rows.append({"method": method, "solver": label, "frames": len(frames), **n,
                     "count_right": 100 * summ.count_right_rate if have else np.nan,
                     "abs_error": summ.mean_magnitude_error() if have else np.nan,
                     "rel_error_50": summ.mean_relative_pct(50.0) if have else np.nan,
                     "median_ms": float(np.median(times)) if have else np.nan})
    return rows


# -- summaries, report, figure -----------------------------------------------------------
def shm(values, shift: float) -> float:
    """Shifted geometric mean ``exp(mean(log(v + shift))) - shift``."""
    v = np.asarray(values, float)
    return float(np.exp(np.mean(np.log(v + shift))) - shift) if len(v) else np.nan


def summarize(runs: list[Run], part: str, level: str) -> list[dict]:
    """One row per (solver, interface, form): qpbenchmark's metrics at one level."""
    eps, groups = LEVELS[level], {}
    for r in runs:
        if r.part == part and r.level == level:
            groups.setdefault((r.solver, r.interface, r.form), []).append(r)
    rows = []
    for (solver, interface, form), rs in groups.items():
        row = {"solver": solver, "interface": interface, "form": form, "problems": len(rs),
               "success": 100.0 * np.mean([r.success for r in rs]),
               "runtime_shm": shm([r.runtime_ms if r.found else r.limit_ms for r in rs],
                                  SHIFT_MS),
               "runtime_median": float(np.median([min(r.runtime_ms, r.limit_ms) for r in rs])),
               "cost_error": max((r.cost_error for r in rs if r.found), default=np.nan),
               "same_support": 100 * np.nanmean([r.same_support for r in rs])
               if any(np.isfinite(r.same_support) for r in rs) else np.nan,
               "failures": sorted({r.note for r in rs if not r.success and r.note})[:3]}
        for key in ("primal", "dual", "gap"):
            vals = [getattr(r, key) if r.found else eps for r in rs]
            vals = [v for v in vals if np.isfinite(v)]  # no multipliers: not available
            # (rounding in exp(log(v + 10)) - 10 can dip below 0 for v ~ 1e-15)
            row[key] = max(shm(vals, RESIDUAL_SHIFT), 0.0) if vals else np.nan
        rows.append(row)
    best = min((r["runtime_shm"] for r in rows), default=1.0)
    for r in rows:
        r["runtime_rel"] = r["runtime_shm"] / max(best, 1e-12)
    return sorted(rows, key=lambda r: (r["runtime_rel"], r["solver"]))


def _f(v: float, fmt: str = ".1f") -> str:
    return "n/a" if v is None or not np.isfinite(v) else format(v, fmt)


TABLE_COLUMNS = ("solver", "interface", "form", "problems", "success (%)",
                 "runtime (shm, best = 1)", "runtime shm (ms)", "primal residual (shm)",
                 "dual residual (shm)", "duality gap (shm)", "max cost error")


def metric_table(rows: list[dict], miqp: bool = False) -> str:
    cols = TABLE_COLUMNS + (("same support (%)",) if miqp else ())
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [r["solver"], r["interface"], r["form"], str(r["problems"]),
                 _f(r["success"], ".0f"), _f(r["runtime_rel"], ".2f"),
                 _f(r["runtime_shm"], ".3g"), _f(r["primal"], ".1e"), _f(r["dual"], ".1e"),
                 _f(r["gap"], ".1e"), _f(r["cost_error"], ".1e")]
        lines.append("| " + " | ".join(cells + ([_f(r["same_support"], ".0f")] if miqp
                                                 else [])) + " |")
    notes = [f"- {r['solver']} ({r['interface']}, {r['form']}) failures: "
             + "; ".join(f"`{n}`" for n in r["failures"]) for r in rows
             if r["success"] < 100 and r["failures"]]
    return "\n".join(lines + ([""] + notes if notes else []))


PIPELINE_COLUMNS = ("method", "solver", "frames", "errors", "timeouts", "fell back",
                    "count right (%)", "mean abs. error (mN)", "rel. error >= 50 mN (%)",
                    "median ms/frame", "relaxation not optimal")


def pipeline_table(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(PIPELINE_COLUMNS) + " |", "|" + "---|" * len(PIPELINE_COLUMNS)]
    for r in rows:
        lines.append(f"| {r['method']} | {r['solver']} | {r['frames']} | {r['errors']} | "
                     f"{r['timeouts']} | {r['fell back']} | {_f(r['count_right'], '.0f')} | "
                     f"{_f(r['abs_error'], '.2f')} | {_f(r['rel_error_50'], '.2f')} | "
                     f"{_f(r['median_ms'], '.0f')} | {r['bad']} |")
    return "\n".join(lines)


def headline_table(runs: list[Run], pipeline: list[dict]) -> str:
    """The relaxation ``convex`` solves every frame, both levels side by side, with the
    force error of the pipeline run with that solver."""
    lev = {lv: {(r["solver"], r["interface"], r["form"]): r
                for r in summarize(runs, "relaxation", lv)} for lv in LEVELS}
    err = {r["solver"]: r for r in pipeline if r["method"] == "convex"}
    lines = ["| solver | interface | form | success low / high (%) | runtime shm low / high "
             "(best = 1) | runtime shm high (ms) | convex: force error (mN) | convex: ms/frame |",
             "|---|---|---|---|---|---|---|---|"]
    for key, hi in sorted(lev["high"].items(), key=lambda kv: kv[1]["runtime_rel"]):
        lo = lev["low"].get(key, {})
        label = f"{key[0]} ({key[1]})" if key[1] in ("direct", "cvxpy") else None
        e = err.get(label, {}) if label else {}
        scored = e.get("frames", 0) - sum(e.get(k, 0) for k in ("errors", "timeouts",
                                                                  "fell back"))
        force = (f"{_f(e.get('abs_error'), '.2f')} ({scored}/{e['frames']} frames)" if e
                 else "n/a")
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {_f(lo.get('success'), '.0f')} / "
                     f"{_f(hi['success'], '.0f')} | {_f(lo.get('runtime_rel'), '.2f')} / "
                     f"{_f(hi['runtime_rel'], '.2f')} | {_f(hi['runtime_shm'], '.3g')} | "
                     f"{force} | {_f(e.get('median_ms'), '.0f')} |")
    return "\n".join(lines)


def settings_table(names: set[str]) -> str:
    lines = ["| solver | interface | options (eps: 1e-4 low, 1e-8 high; T: time limit) |",
             "|---|---|---|"]
    lines.append("| clarabel | direct | tol_feas = tol_gap_abs = eps, tol_gap_rel = 0, "
                 "time_limit = T, max_iter = 500 |")
    for s in CVXPY_SOLVERS:
        if s.lower() in names:
            lines.append(f"| {s.lower()} | cvxpy | {_opts(cvxpy_options(s, 'eps', 'T'))} |")
    for s in QP_SOLVERS:
        if s in names:
            opts = _opts(qpsolvers_options(s, "eps", "T")) or "(no tolerance options)"
            lines.append(f"| {s} | qpsolvers | {opts} |")
    return "\n".join(lines)


def _opts(d: dict) -> str:
    return ", ".join(f"{k} = {_opts(v) if isinstance(v, dict) else v}" for k, v in d.items())


def plot_runtimes(runs: list[Run], out: Path) -> Path:
    """Runtime per solver (log scale): one panel per problem class, low and high side
    by side; failures are drawn at the time limit with an open marker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = [p for p in ("relaxation", "friction", "miqp") if any(r.part == p for r in runs)]
    labels = {p: sorted({(r.solver, r.interface, r.form) for r in runs if r.part == p},
                        key=lambda k: -np.median([r.runtime_ms for r in runs if r.part == p
                                                  and (r.solver, r.interface, r.form) == k
                                                  and r.found] or [np.inf])) for p in parts}
    heights = [len(labels[p]) + 1.5 for p in parts]
    fig, axes = plt.subplots(len(parts), 1, figsize=(9, 0.32 * sum(heights) + 1.2),
                             gridspec_kw={"height_ratios": heights}, squeeze=False)
    titles = {"relaxation": "(a) convex relaxation per frame",
              "friction": "(b) friction QPs of known / global",
              "miqp": f"(c) MIQP, {MIQP_GRID_MM:g} mm grid"}
    colors = {"low": "tab:blue", "high": "tab:orange"}
    for ax, p in zip(axes[:, 0], parts, strict=True):
        for i, key in enumerate(labels[p]):
            for j, level in enumerate(LEVELS):
                rs = [r for r in runs if r.part == p and r.level == level
                      and (r.solver, r.interface, r.form) == key]
                y = i + (0.18 if j else -0.18)
                t = np.array([min(r.runtime_ms, r.limit_ms) for r in rs])
                ok = np.array([r.success for r in rs], bool)
                ax.scatter(t[ok], np.full(ok.sum(), y), s=9, color=colors[level], alpha=0.6)
                ax.scatter(t[~ok], np.full((~ok).sum(), y), s=14, facecolors="none",
                           edgecolors=colors[level], alpha=0.8)
                if len(t):
                    ax.plot([np.median(t)] * 2, [y - 0.15, y + 0.15], color="k", lw=1.5)
        ax.set_yticks(range(len(labels[p])))
        ax.set_yticklabels([f"{s} · {i} · {f}" for s, i, f in labels[p]], fontsize=8)
        ax.set_xscale("log")
        ax.set_ylim(-0.7, len(labels[p]) - 0.3)
        ax.grid(axis="x", which="both", alpha=0.3)
        ax.set_title(titles[p], fontsize=10, loc="left")
        ax.set_xlabel("runtime per solve (ms)", fontsize=9)
    handles = [plt.Line2D([], [], marker="o", ls="", color=c, label=f"{lv} accuracy")
               for lv, c in colors.items()]
    handles += [plt.Line2D([], [], marker="o", ls="", mfc="none", mec="0.3",
                           label="not a success (errors, timeouts at the limit)"),
                plt.Line2D([], [], color="k", label="median")]
    fig.legend(handles=handles, fontsize=8, loc="upper center", ncol=4, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.45 / fig.get_figheight()))
    path = out / "solvers_runtime.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- driver ----------------------------------------------------------------------------
@dataclass
class Results:
    runs: list[Run]
    pipeline: list[dict]
    frames: list[str]
    elapsed_s: float
    limits_s: dict


ALL_PARTS = ("relaxation", "friction", "miqp", "pipeline")


def all_names() -> set[str]:
    return {s.lower() for s in CVXPY_SOLVERS} | set(QP_SOLVERS)


def run_benchmark(frames: list[Frame], names: set[str] | None = None, parts=ALL_PARTS,
                  friction_cap: int | None = None, miqp_frames: int = 2,
                  miqp_limit_s: float = LIMIT_S["miqp"], pipeline_limit_s: float = 120.0,
                  log=sys.stderr) -> Results:
    """Every selected part on ``frames`` with the solvers ``names`` (lower case)."""
    t0, names = time.perf_counter(), set(names) if names else all_names()
    runs: list[Run] = []
    for fr in frames:
        if "relaxation" in parts:
            runs += relaxation_runs(fr, names, log)
        if "friction" in parts:
            runs += friction_runs(fr, names, friction_cap, log)
        print(f"{fr.name}: relaxation / friction done, {time.perf_counter() - t0:.0f} s",
              file=log)
    planar = [f for f in frames if f.case.dim == 2][:miqp_frames]
    with_scip = "miqp" in parts and "scip" in names
    for fr in planar if with_scip else []:
        runs += miqp_runs(fr, miqp_limit_s, log)
    pipeline: list[dict] = []
    if "pipeline" in parts:
        pipeline = pipeline_rows(frames, pipeline_choices(names), log, pipeline_limit_s)
        if with_scip:
            pipeline += pipeline_rows(planar, [("global", None, "exact search"),
                                               ("global", "scip", "scip")], log,
                                      pipeline_limit_s + 2 * miqp_limit_s,
                                      grid_mm=MIQP_GRID_MM, max_forces=2,
                                      time_limit_ms=2e3 * miqp_limit_s)
        print(f"pipeline done, {time.perf_counter() - t0:.0f} s", file=log)
    limits = {**LIMIT_S, "miqp": miqp_limit_s, "pipeline frame": pipeline_limit_s}
    return Results(runs, pipeline, [f.name for f in frames], time.perf_counter() - t0, limits)


PART_TITLES = {"relaxation": "(a) Convex relaxation of `convex` (one per frame)",
               "friction": "(b) Friction QPs of `known` / `global` (per support)",
               "miqp": f"(c) MIQP of `rodforce.solver.search.miqp` ({MIQP_GRID_MM:g} mm grid), "
                       "SCIP"}

METHOD_NOTES = """\
qpbenchmark's method on this project's problems. **Success**: the solver reports success
(CVXPY status `optimal`, qpsolvers `found`, Clarabel `Solved`, SCIP `optimal` or
`gaplimit`) within the time limit, the primal residual, dual residual and duality gap of
the form it received are ≤ eps, and the cost is within eps of the reference (|f − f_ref| /
(1 + |f_ref|)). References: Clarabel at 1e-10, or 1e-9 where it stops short (relaxation,
QPs); for the MIQP the exact support search on the same grid. **Runtime**: wall time of
one re-solve of an already compiled problem (CVXPY: parameters applied, solve, unpack;
direct: matrices filled and Clarabel run, as the pipeline does); shifted geometric mean
with shift 10 ms, failures counted at the time limit, divided by the best row of the
table. **Residuals**: shifted geometric means (shift 10) in absolute units, failures
counted at eps; `n/a` where the solver returns no multipliers (SCIP; the MIQP has no dual
residual). Residuals are measured in the standard form each interface hands the solver, so
CVXPY's canonical program (with its auxiliary variables) and qpsolvers' problem differ
slightly in scale. Form: `socp` is the relaxation as stated (SOC solvers), `penalized qp`
the form `convex` gives QP-only solvers, at the weight α = ρ/λ that gives it the SOCP's
minimizer."""


def report(res: Results, command: str, names: set[str], figures: list[Path]) -> str:
    n_miqp = len({r.problem for r in res.runs if r.part == "miqp"})
    lines = ["# rodforce solver benchmark", ""] + environment_lines(command) + [
        f"- frames: {', '.join(res.frames)} (simulated, 0.1 mm noise; grid 1 mm over "
        f"0–140 mm; MIQP: {MIQP_GRID_MM:g} mm grid, 1 and 2 forces, {n_miqp} problems)",
        f"- accuracy levels: low eps = {LEVELS['low']:g}, high eps = {LEVELS['high']:g}; "
        f"reference Clarabel at {REFERENCE_TOLS[0]:g} (or the next of "
        f"{', '.join(f'{v:g}' for v in REFERENCE_TOLS[1:])} where it stops short); "
        "time limits (s): "
        + ", ".join(f"{k} {v:g}" for k, v in res.limits_s.items()),
        f"- CVXPY solvers: {', '.join(s.lower() for s in CVXPY_SOLVERS)} (scipy: LP only, not "
        f"applicable); qpsolvers: {', '.join(QP_SOLVERS)}",
        f"- wall time {res.elapsed_s:.1f} s", "", "## Method", "", METHOD_NOTES, "",
        "## Headline: the relaxation `convex` solves per frame", "",
        headline_table(res.runs, res.pipeline), "",
        "Last two columns: the whole `convex` pipeline with `Problem.solver` set to that "
        "solver (its own settings, not the levels'; QP-only solvers need 3–6 penalized "
        "solves per frame): mean |F| error and median wall time per frame; see the "
        "pipeline table for frames that timed out or fell back.", ""]
    for part, title in PART_TITLES.items():
        for level, eps in LEVELS.items():
            rows = summarize(res.runs, part, level)
            if rows:
                lines += [f"## {title}, {level} accuracy (eps = {eps:g})", "",
                          metric_table(rows, miqp=part == "miqp"), ""]
    if res.pipeline:
        lines += ["## Force error of the whole pipeline per `Problem.solver`", "",
                  pipeline_table(res.pipeline), "",
                  "Scored against the simulator's ground truth "
                  "(`rodforce.solver.evaluation.scoring`) over the "
                  "frames the requested solver answered: a frame killed at the per-frame limit "
                  "(timeouts) or answered by `estimate`'s fallback chain (fell back) is left "
                  "out, so rows may average different frames. `global` rows: "
                  f"{MIQP_GRID_MM:g} mm grid, at most 2 forces, planar frames. Time per frame "
                  "includes the CVXPY compile, which happens once per friction coefficient "
                  "(it differs per simulated case).", ""]
    lines += ["## Solver settings", "", settings_table(names), ""]
    if figures:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures] + [""]
    return "\n".join(lines)


@contextlib.contextmanager
def stdout_to_stderr():
    """Send fd 1 to stderr while solvers run: some (HiGHS) print banners from C."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _jsonable(v):
    """JSON has no NaN or infinity: they become null."""
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float | np.floating):
        return float(v) if np.isfinite(v) else None
    return v.item() if isinstance(v, np.generic) else v


def parse_families(text: str) -> dict[str, int]:
    out = {}
    for item in text.split(","):
        fam, _, n = item.partition("=")
        out[fam.strip()] = int(n or 1)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="3 frames, 30 friction QPs per frame, 2 MIQP frames (< 3 min)")
    ap.add_argument("--frames", default=None, help="family=count list, e.g. planar=4,3d=2")
    ap.add_argument("--solvers", default=None, help="comma list (default: every installed)")
    ap.add_argument("--parts", default=",".join(ALL_PARTS),
                    help=f"comma list of {', '.join(ALL_PARTS)} (default: all)")
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"),
                    help="directory for solvers.md, solvers.json and the runtime figure")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    names = set(args.solvers.lower().split(",")) if args.solvers else all_names()
    unknown = names - all_names()
    if unknown:
        print(f"error: --solvers: not installed: {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    parts = tuple(args.parts.split(","))
    if set(parts) - set(ALL_PARTS):
        print(f"error: --parts: unknown {', '.join(sorted(set(parts) - set(ALL_PARTS)))}",
              file=sys.stderr)
        return 2
    warnings.filterwarnings("ignore", module="cvxpy")
    with stdout_to_stderr():
        frames = make_frames(parse_families(args.frames) if args.frames else cfg["families"],
                             args.seed)
        res = run_benchmark(frames, names, parts, cfg["friction_cap"], cfg["miqp_frames"],
                            cfg["miqp_limit_s"], cfg["pipeline_limit_s"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figures = [] if args.no_plots or not res.runs else [plot_runtimes(res.runs, out)]
    text = report(res, f"python benchmarks/solvers.py {' '.join(argv)}".strip(), names, figures)
    print(text)
    (out / "solvers.md").write_text(text + "\n")
    (out / "solvers.json").write_text(json.dumps(_jsonable(
        {"runs": [asdict(r) for r in res.runs], "pipeline": res.pipeline})))
    return 0


if __name__ == "__main__":
    sys.exit(main())
