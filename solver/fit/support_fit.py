"""Constrained least squares on a fixed support, re-linearized to a fixed point.

Given contact arclengths ``s̃`` (the support), this finds the forces that best fit
the measured points under the friction cone and the sliding rule, rebuilding ``A``
on the model-reconstructed shape until the forces stop changing (``A``
built from the noisy measured shape is itself noisy). Every method ends here: the
``known`` method directly, the search methods to polish their support.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from rodforce.constraints.friction import FrictionCone, SlidingDirection, tangential_normal
from rodforce.solver import jit
from rodforce.solver.fit import normals_jit
from rodforce.solver.fit.inner_cones import InnerCones
from rodforce.solver.fit.small_qp import ScaledQP
from rodforce.solver.model.count_rule import SIGMA_FLOOR_MM
from rodforce.solver.model.rod import Linearization, RodModel
from rodforce.solver.uncertainty.intervals import (
    correlation_factor,
    free_estimate,
    hull,
    magnitude_intervals,
    model_error_mN,
    position_augmented,
    with_model_error,
)
from rodforce.solver.uncertainty.positions import profiled_intervals

Z95 = 1.959963984540054


class IntervalInputs(NamedTuple):
    """What a fit's intervals are computed from: the projected design ``Ar`` (rows, K·d),
    data ``yr`` (rows,) mm, the row count, and the noise variance ``sigma2_mm2`` (mm²)."""

    Ar: np.ndarray
    yr: np.ndarray
    rows: int
    sigma2_mm2: float


@dataclass
class SupportFit:
    """Result of a fixed-support fit.

    Attributes
    ----------
    s_mm : ndarray, shape (K,)
    forces_mN : ndarray, shape (K, d)
    tangents : ndarray, shape (K, d)
        Unit tangents at the contacts on the final linearization.
    positions_mm : ndarray, shape (K, d)
    ci95_range_mN : ndarray, shape (K, 2)
        95 % interval [lo, hi] of each magnitude (mN), see
        ``rodforce.solver.uncertainty.intervals``.
    sigma_mm : float
        Estimated noise per coordinate (mm).
    rss : float
        Residual sum of squares (mm²).
    """

    s_mm: np.ndarray
    forces_mN: np.ndarray
    tangents: np.ndarray
    positions_mm: np.ndarray
    ci95_range_mN: np.ndarray
    sigma_mm: float
    rss: float
    residuals_mm: np.ndarray
    fitted_mm: np.ndarray
    iterations: int
    status: str
    backend: str
    lin: Linearization
    violations: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    # What the intervals were computed from, for :meth:`with_estimated_positions`.
    interval_inputs: IntervalInputs | None = field(default=None, repr=False)
    # 95 % interval [lo, hi] (K, 2) mm of each position, when the positions were estimated.
    s_ci95_range_mm: np.ndarray | None = None
    # The data contradict the friction or sliding rule (:func:`friction_contradicted`):
    # the intervals hold the answers with and without it.
    rules_contradicted: bool = False

    def with_estimated_positions(
        self, model: RodModel, search: tuple[float, float] | None = None,
        shift_prior: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> SupportFit:
        """The same fit with intervals that also profile out each contact's position,
        and an interval for each position (:mod:`rodforce.solver.uncertainty.positions`).

        For the search methods, whose positions are estimates too (see
        :func:`rodforce.solver.uncertainty.intervals.position_augmented`); ``known`` keeps the
        intervals
        at the given positions. ``search`` (mm) is the range the positions were sought
        in (default: the whole instrument); the position intervals are clipped to it.
        ``shift_prior = (information, offset_mm)``, each (K,), when given, is what other
        data (the other frames of a sequence) say about each position: a quadratic
        ``information · (δs − offset_mm)²`` (mm² of residual per mm² of shift) added to
        the residual, as if those data were part of this fit.
        """
        if self.interval_inputs is None or len(self.s_mm) == 0:
            return self
        Ar, yr, rows, sigma2 = self.interval_inputs
        x = self.forces_mN.ravel()
        J = model.project(model.position_jacobian_s(self.lin, self.s_mm, self.forces_mN))
        H, g = position_augmented(Ar, yr, J)
        if shift_prior is not None:
            info, offset = (np.asarray(v, dtype=float) for v in shift_prior)
            at = len(self.s_mm) * model.dim + np.arange(len(self.s_mm))
            H[at, at] += info
            g[at] += info * offset
        where = search if search is not None else (0.0, float(model.s[-1]))
        ranges, s_ranges = profiled_intervals(self.s_mm, H, g, x, sigma2, rows, where)
        free = None
        if self.rules_contradicted:
            free, s_free = profiled_intervals(self.s_mm, H, g, free_estimate(H, g)[1][:len(x)],
                                              sigma2, unbounded_rows(len(self.s_mm), model.dim),
                                              where)
            s_ranges = hull(s_ranges, s_free)
        return replace(self, ci95_range_mN=_widened(ranges, self.forces_mN, free),
                       s_ci95_range_mm=s_ranges)

    def ci95_magnitude(self) -> np.ndarray:
        """Half-width (K,) mN: the larger distance from the estimate to an interval end."""
        mag = np.linalg.norm(self.forces_mN, axis=1)
        return np.maximum(self.ci95_range_mN[:, 1] - mag, mag - self.ci95_range_mN[:, 0])


FRICTION_DROP_SIGMA2 = 30.0
"""How much lower (σ² units) the residual must be without the friction and sliding rules
before the data are said to contradict them: a χ² with at most K·d ≤ 18 degrees of freedom
exceeds it with probability below 1e-2 even at 18, far below for one force."""


def friction_contradicted(Ar: np.ndarray, yr: np.ndarray, rss: float, sigma2: float,
                          s_mm: np.ndarray, friction: FrictionCone,
                          sliding: SlidingDirection) -> list[str]:
    """A warning when the shape wants forces that the friction or sliding rule forbids.

    A dead load pushing along the wire, or a coefficient set too low, leaves the
    constrained fit on its bound with a residual far above the unconstrained one; the
    forces and their intervals are then those of the bound, not of the data.

    Parameters
    ----------
    Ar : ndarray, shape (n*d, K*d)
        The support's design, nuisance projected out; ``yr`` (n*d,) the data (mm).
    rss, sigma2 : the constrained fit's residual (mm²) and its variance (mm²).
    s_mm : ndarray, shape (K,)
        The contacts (mm), for the message.
    """
    x_free = np.linalg.lstsq(Ar, yr, rcond=None)[0]
    r = yr - Ar @ x_free
    drop = (rss - float(r @ r)) / max(sigma2, 1e-300)
    if drop <= FRICTION_DROP_SIGMA2:
        return []
    where = ", ".join(f"{s:.1f}" for s in s_mm)
    rules = [f"friction.coefficient {friction.mu:g}"] if friction.mu is not None else []
    rules += [f"friction.sliding '{sliding.sliding}'"] if sliding.sliding != "unknown" else []
    return [f"friction: the shape wants tangential forces at s = {where} mm that "
            f"{' and '.join(rules)} forbid (the residual falls by {drop:.0f} σ² without "
            "them): the forces sit on those bounds, and their intervals assume the bounds hold"]


def normal_directions_2d(tangents: np.ndarray, sides: tuple[int, ...]) -> np.ndarray:
    """``±n`` with n = R(+90°) t, per contact, shape (K, 2)."""
    n = np.stack([-tangents[:, 1], tangents[:, 0]], 1)
    return n * np.asarray(sides, dtype=float)[:, None]


def _unit_normals(forces: np.ndarray, tangents: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    if jit.CACHED:  # the same operations, compiled (normals_jit)
        return normals_jit.unit_normals(np.ascontiguousarray(forces, dtype=float),
                                        np.ascontiguousarray(tangents, dtype=float),
                                        np.ascontiguousarray(fallback, dtype=float))
    _, fn = tangential_normal(forces, tangents)
    nrm = np.linalg.norm(fn, axis=1, keepdims=True)
    out = np.where(nrm > 1e-12, fn / np.maximum(nrm, 1e-300), fallback)
    out -= np.einsum("kd,kd->k", out, tangents)[:, None] * tangents
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _any_perpendicular(tangents: np.ndarray) -> np.ndarray:
    if jit.CACHED:  # the same operations, compiled (normals_jit)
        return normals_jit.any_perpendicular(np.ascontiguousarray(tangents, dtype=float))
    seed = np.eye(tangents.shape[1])[np.argmin(np.abs(tangents), axis=1)]
    v = seed - np.einsum("kd,kd->k", seed, tangents)[:, None] * tangents
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@dataclass
class _QPResult:
    x: np.ndarray
    objective: float
    G: np.ndarray
    h: np.ndarray
    Aeq: np.ndarray
    backend: str
    pattern: tuple
    normal_dirs: np.ndarray


def constrained_forces(
    H: np.ndarray,
    g: np.ndarray,
    tangents: np.ndarray,
    friction: FrictionCone,
    sliding: SlidingDirection,
    guess: np.ndarray | None = None,
    patterns: list[tuple] | None = None,
) -> _QPResult | None:
    """Best stacked forces under friction and sliding for one linearization.

    2D enumerates the side of each contact (the bowtie's two cones) and the
    sliding signs; 3D takes the normal direction from ``guess`` (or the
    unconstrained solution) and refines it (see ``rodforce.constraints.friction``).
    """
    K, d = tangents.shape
    best: _QPResult | None = None
    qp = ScaledQP.of(H, g)  # one objective for every constraint set tried below
    if d == 2:
        side_choices = (1, -1) if friction.mu is not None else (1,)
        side_sets = patterns or [
            (sg, sides)
            for sg in sliding.signs()
            for sides in itertools.product(side_choices, repeat=K)
        ]
        cones: dict[int, InnerCones] = {}
        # One pattern is solved whatever its bound: the bounds only order and prune.
        order: np.ndarray | range = range(1)
        if len(side_sets) > 1:
            x_free, *_ = np.linalg.lstsq(H, g, rcond=None)
            bounds = _pattern_bounds(H, g, x_free, tangents, side_sets,
                                     friction.mu is not None)
            order = np.argsort(bounds, kind="stable")
        for i in order:
            if best is not None and bounds[i] >= best.objective - 1e-12:
                break  # every remaining pattern is bounded below by the incumbent
            sg, sides = side_sets[i]
            if sg not in cones:
                cones[sg] = InnerCones(qp, tangents, friction, sliding.linear_rows(tangents, sg))
            res = _solve_pattern(cones[sg], normal_directions_2d(tangents, sides), (sg, sides))
            if res is not None and (best is None or res.objective < best.objective - 1e-12):
                best = res
        return best
    # Starts for the normal directions: the caller's guess, and (on a full search)
    # the best fit with purely normal forces. The unconstrained fit is no start: its
    # tangential parts are poorly observed and can be huge, and a start whose normal
    # part points the wrong way clamps a force to zero, where the iteration is stuck.
    starts = [] if guess is None else [np.asarray(guess, dtype=float)]
    if guess is None or patterns is None:
        starts.append(_normal_plane_fit(H, g, tangents))
    for sg in sliding.signs() if patterns is None else [p[0] for p in patterns]:
        for start in starts:
            res = _iterate_normals(qp, tangents, friction, sliding, sg, start)
            if res is not None and (best is None or res.objective < best.objective - 1e-12):
                best = res
    return best


def _normal_plane_fit(H: np.ndarray, g: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Unconstrained least-squares forces restricted to each contact's normal plane, (K, d).

    The plane, not any basis of it, fixes the answer, so it turns with the shape.
    """
    K, d = tangents.shape
    basis = np.linalg.svd(np.eye(d)[None] - tangents[:, :, None] * tangents[:, None, :])[0]
    P = np.zeros((K * d, K * (d - 1)))
    for k in range(K):
        P[k * d : (k + 1) * d, k * (d - 1) : (k + 1) * (d - 1)] = basis[k][:, : d - 1]
    y, *_ = np.linalg.lstsq(P.T @ H @ P, P.T @ g, rcond=None)
    return (P @ y).reshape(K, d)


def _iterate_normals(qp: ScaledQP, tangents, friction, sliding, sg, start
                     ) -> _QPResult | None:
    """Fix each normal direction, solve the QP, re-aim the normals at the result."""
    K, d = tangents.shape
    U = _unit_normals(start, tangents, _any_perpendicular(tangents))
    res = None
    cones = InnerCones(qp, tangents, friction, sliding.linear_rows(tangents, sg))
    for _ in range(20):
        cand = _solve_pattern(cones, U, (sg, None))
        if cand is None:
            break
        res = cand
        U_new = _unit_normals(cand.x.reshape(K, d), tangents, U)
        if np.max(np.abs(U_new - U)) < 1e-9:
            break
        U = U_new
    return res


def _pattern_bounds(H, g, x_free, tangents, side_sets, with_sides: bool) -> np.ndarray:
    """Lower bounds on each 2D pattern's objective, from single half-spaces.

    A pattern implies ``σ_k n_k·F_k ≥ 0`` (the side) and ``sign t_k·F_k ≥ 0`` (sliding).
    Minimizing the quadratic under any one of them alone has the closed form
    ``f_free + (a·x_free)² / (2 aᵀH⁻¹a)`` when ``a·x_free < 0``; the pattern's own
    optimum, with all its constraints, can only be higher than the largest of these.
    """
    K, d = tangents.shape
    Hinv = np.linalg.pinv(H)
    f_free = -0.5 * float(g @ x_free)
    normals = normal_directions_2d(tangents, (1,) * K)
    blocks = [Hinv[k * d:(k + 1) * d, k * d:(k + 1) * d] for k in range(K)]
    xk = x_free.reshape(K, d)

    def single(vecs: np.ndarray) -> np.ndarray:
        """(K, 2) bounds for the half-spaces ``±vecs[k]·F_k ≥ 0`` (columns +, −)."""
        v = np.einsum("kd,kd->k", vecs, xk)
        q = np.array([vecs[k] @ blocks[k] @ vecs[k] for k in range(K)])
        gain = f_free + v * v / (2 * np.where(q > 0, q, 1.0))
        # +vecs binds where v < 0, −vecs where v > 0 (q is the same for both).
        return np.stack([np.where((v < 0) & (q > 0), gain, f_free),
                         np.where((-v < 0) & (q > 0), gain, f_free)], 1)

    col = {1: 0, -1: 1}
    side_b, slide_b = single(normals), single(tangents)
    out = np.empty(len(side_sets))
    for i, (sg, sides) in enumerate(side_sets):
        b = f_free
        for k in range(K):
            if with_sides:
                b = max(b, side_b[k, col[sides[k]]])
            if sg != 0:
                b = max(b, slide_b[k, col[sg]])
        out[i] = b
    return out


def _solve_pattern(cones: InnerCones, U, pattern) -> _QPResult | None:
    """The QP with the inner friction cones of normal directions U (K, d), for the sign
    ``cones`` was prepared with."""
    sol, G, h = cones.solve(U)
    if sol.x is None:
        return None
    return _QPResult(sol.x, sol.objective, G, h, cones.A, sol.backend, pattern, U)


TINY = 1e-200


def _flush_tiny(a: np.ndarray) -> np.ndarray:
    return np.where(np.abs(a) < TINY, 0.0, a)


def _widened(ranges: np.ndarray, forces_mN: np.ndarray, free: np.ndarray | None) -> np.ndarray:
    """Magnitude intervals (K, 2) mN as replies give them: the hull with ``free`` (the
    intervals without the friction and sliding rules, when the data contradict them),
    then the model's own error; ``forces_mN`` (K, d) the estimates."""
    if free is not None:
        ranges = hull(ranges, free)
    mags = np.linalg.norm(forces_mN, axis=1)
    return with_model_error(ranges, mags, model_error_mN(mags))


def unbounded_rows(K: int, d: int) -> list[tuple[np.ndarray, np.ndarray, None, None]]:
    """No constraint on any of the K forces' (d,) blocks (the rows of
    :func:`per_force_rows` with every rule dropped)."""
    return [(np.zeros((0, d)), np.zeros(0), None, None)] * K


def per_force_rows(
    tangents: np.ndarray,
    normal_dirs: np.ndarray,
    friction: FrictionCone,
    sliding: SlidingDirection,
    sign: int,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Each force's own constraints on its (d,) block: (G, h, A, b)."""
    out = []
    for t, u in zip(tangents, normal_dirs, strict=True):
        Gf, hf = friction.linear_rows(t[None], u[None])
        Gs, hs, A, b = sliding.linear_rows(t[None], sign)
        out.append((np.vstack([Gf, Gs]), np.concatenate([hf, hs]), A, b))
    return out


def fit_support(
    model: RodModel,
    s_forces: np.ndarray,
    friction: FrictionCone,
    sliding: SlidingDirection,
    iterations: int = 25,
    lin: Linearization | None = None,
    tol_mN: float = 1e-4,
    intervals: bool = True,
) -> SupportFit:
    """Forces at fixed arclengths ``s_forces`` (K,) mm, re-linearized to a fixed point.

    The iteration stops when no force component moves by more than
    ``tol_mN + 1e-6 |F|``; it contracts linearly (rate 0.3–0.7 seen on simulated
    frames), so a known anchor, the slowest case, needs 10–20 iterations.
    """
    s_forces = np.asarray(s_forces, dtype=float)
    K, d = len(s_forces), model.dim
    lin = lin or model.first_linearization()
    x_prev: np.ndarray | None = None
    qp: _QPResult | None = None
    status, it = "optimal", 0
    pattern: tuple | None = None
    converged, change = False, np.inf
    notes: list[str] = []
    for it in range(1, max(iterations, 1) + 1):
        A = model.design(lin, s_forces)
        off = model.offset(lin)
        Ar = model.project(A)
        yr = model.project(model.y - off)
        # Underflowed entries (a wire straight to 1e-150 mm) break the QP solvers'
        # scaling; nothing physical in mm and mN is this small.
        H = _flush_tiny(Ar.T @ Ar)
        g = _flush_tiny(Ar.T @ yr)
        tangents = model.tangents_at(lin, s_forces)
        guess = None if x_prev is None else x_prev.reshape(K, d)
        # Sides and sliding sign are enumerated on the first and the converged
        # linearization only; in between the previous choice is kept.
        qp = constrained_forces(
            H, g, tangents, friction, sliding, guess, None if pattern is None else [pattern]
        )
        if qp is None:
            status = "failed"
            break
        change = np.inf if x_prev is None else float(np.max(np.abs(qp.x - x_prev), initial=0.0))
        converged = change < tol_mN + 1e-6 * float(np.max(np.abs(qp.x), initial=0.0))
        # (On the first pass the sides were just enumerated: nothing to re-check.)
        if (converged or it == iterations) and pattern is not None:
            full = constrained_forces(H, g, tangents, friction, sliding, guess)
            if full is not None and full.objective < qp.objective - 1e-12:
                qp, converged = full, False
        pattern = qp.pattern
        fitted = model.predict(A, qp.x, off)
        x_prev = qp.x
        if converged or it == iterations:
            break
        lin = model.relinearize(fitted)
    if qp is None:
        raise RuntimeError("no feasible forces for this support")
    if not converged and iterations > 1:
        notes.append(
            f"re-linearization stopped after {it} iterations with a last change of "
            f"{change:.3g} mN (tolerance {tol_mN:g} mN)"
        )
    if friction.mu is None:
        notes.append(
            "friction.coefficient not given: tangential parts are unbounded and poorly "
            "observable from shape"
        )
    resid_vec = yr - Ar @ qp.x
    rss = float(resid_vec @ resid_vec)
    n_rows = model.n * d
    n_active_dof = len(qp.x) + model.n_anchor_params
    sigma2 = rss / max(n_rows - n_active_dof, 1)
    contradicted = []
    if friction.mu is not None or sliding.sliding != "unknown":
        # Against the resolution floor too: a centerline without white noise (a spline's
        # output, fitted under its error model) leaves a residual far below any real
        # noise, and the model's own error would then read as a contradiction.
        contradicted = friction_contradicted(Ar, yr, rss, max(sigma2, SIGMA_FLOOR_MM**2),
                                             s_forces, friction, sliding)
    notes += contradicted
    # Correlated residuals (smooth segmentation error, pixels) widen the intervals; no
    # centerline is known better than the resolution floor (a noise-free frame's residual
    # is the model's own error, which the fit absorbs along poorly seen directions). The
    # widening is of the residual's own variance, and the floor bounds the result: the
    # factor of a residual far below the floor (a spline's output fitted under its error
    # model) is that of the model's tiny misfit, not of the floor.
    sigma2_ci = max(sigma2 * correlation_factor(
        Ar, resid_vec, H, qp.x, model.n, d, float(np.median(np.diff(model.s)))),
        SIGMA_FLOOR_MM**2)
    rows = per_force_rows(tangents, qp.normal_dirs, friction, sliding, qp.pattern[0])
    # Callers whose positions are estimated skip these: their intervals are taken with
    # the positions profiled out (:meth:`SupportFit.with_estimated_positions`).
    forces = qp.x.reshape(K, d)
    ci_range = np.full((K, 2), np.nan)
    if intervals:
        free = (magnitude_intervals(H, g, free_estimate(H, g)[1], sigma2_ci,
                                    unbounded_rows(K, d)) if contradicted else None)
        ci_range = _widened(magnitude_intervals(H, g, qp.x, sigma2_ci, rows), forces, free)
    residuals = np.linalg.norm(model.y.reshape(model.n, d) - fitted, axis=1)
    return SupportFit(
        s_mm=s_forces,
        forces_mN=forces,
        tangents=tangents,
        positions_mm=model.points_at(lin, s_forces),
        ci95_range_mN=ci_range,
        sigma_mm=float(np.sqrt(sigma2)),
        rss=rss,
        residuals_mm=residuals,
        fitted_mm=fitted,
        iterations=it,
        status=status,
        backend=qp.backend,
        lin=lin,
        violations={
            friction.name: friction.violation(forces, tangents),
            sliding.name: sliding.violation(forces, tangents),
        },
        warnings=notes,
        interval_inputs=IntervalInputs(Ar, yr, rows, sigma2_ci),
        rules_contradicted=bool(contradicted),
    )
