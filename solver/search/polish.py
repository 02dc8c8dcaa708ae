"""Polish a grid support off the grid and re-linearize it (``global``'s step 3).

A support found on the candidate grid is moved continuously: Gauss–Newton steps on the
positions with the forces free on the optimum's face of the friction set, limited to a
per-force trust radius, inside the search range and the spacing, then re-linearization
on the fitted shape, until positions and forces settle or the residual stops changing
on the scale the count rule uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.solver.fit.batch_qp import constrained_batch
from rodforce.solver.model.rod import RodModel

RSS_SETTLED = 0.05
"""Polish stops when an accepted step changes the residual by less than this many σ²
(the count rule compares residuals in units of σ², with penalties of 12–17)."""


@dataclass
class _Point:
    """Constrained fit at positions s (K,) on one linearization."""

    s: np.ndarray
    rss: float
    x: np.ndarray
    face: np.ndarray
    A: np.ndarray
    off: np.ndarray
    Ar: np.ndarray
    yr: np.ndarray


def _evaluate(model: RodModel, lin, s: np.ndarray, cs: ConstraintSet) -> _Point:
    A = model.design(lin, s)
    off = model.offset(lin)
    Ar = model.project(A)
    yr = model.project(model.y - off)
    sol = constrained_batch((Ar.T @ Ar)[None], (Ar.T @ yr)[None],
                            model.tangents_at(lin, s)[None], cs.friction, cs.sliding)
    return _Point(s, float(yr @ yr + 2.0 * sol.value[0]), sol.x[0], sol.face[0], A, off, Ar, yr)


@dataclass
class Polished:
    """A support moved off the grid and re-linearized: positions (K,) mm, the final
    linearization and its constrained residual (mm²); the last evaluation's forces
    ``x_mN`` (K·d,), projected design ``Ar`` (n·d, K·d) and data ``yr`` (n·d,) (None
    without forces)."""

    s_mm: np.ndarray
    lin: object
    rss: float
    x_mN: np.ndarray | None = None
    Ar: np.ndarray | None = None
    yr: np.ndarray | None = None


def polish(
    model: RodModel, s_mm: np.ndarray, cs: ConstraintSet, iterations: int = 10,
    step_mm: float = 1.0, lin=None,
) -> Polished:
    """Move a grid support off the grid and re-linearize it (fixed point).

    Each pass, on the current shape: solve the constrained forces exactly, take a
    Gauss–Newton step on the positions with the forces free to move on the optimum's
    face of the friction set (``[A U, ∂p/∂s] [Δz; Δs] ≈ r``), limited per force to a
    trust radius (``step_mm``, halved when that force's step reverses, quartered when
    a whole step loses), inside the range and the spacing, halved until the residual
    drops; then re-linearize on the fitted shape. Stops when the positions and forces
    settle, or when a step of less than half ``step_mm`` changes the residual by less
    than :data:`RSS_SETTLED` σ² (σ the model-free noise estimate). On the 25 two-force
    frames of ``benchmarks/speed_global.py`` this cut the mean evaluations per polish
    from 6.0/6.2 (one/two forces) to 4.2/3.4 (settled: moves below 0.02 mm and force
    changes below 0.1 mN; the final fit re-solves the forces on the last shape anyway).
    """
    s = np.sort(np.asarray(s_mm, dtype=float))
    K, d = len(s), model.dim
    sigma2 = model.cl.noise_sigma_mm**2
    lin = lin or model.first_linearization()
    if K == 0:
        r = model.project(model.y - model.offset(lin))
        return Polished(s, lin, float(r @ r))
    lo, hi, gap = cs.search_range.lo_mm, cs.search_range.hi_mm, cs.spacing.min_spacing_mm

    def feasible(step: np.ndarray) -> np.ndarray:
        step = step.copy()
        for _ in range(K):  # contacts pressed together by the spacing move as one
            tight = np.flatnonzero(np.diff(s + step) < gap - 1e-9)
            if len(tight) == 0:
                break
            for k in tight:
                step[k] = step[k + 1] = 0.5 * (step[k] + step[k + 1])
        s_new = np.clip(s + step, lo, hi)
        if K > 1 and np.min(np.diff(s_new)) < gap - 1e-9:
            s_new = s + step * _spacing_fraction(s, step, gap)
        return s_new

    cur = _evaluate(model, lin, s, cs)
    # Per-force trust radius, halved when that force's step reverses: the position
    # Gauss–Newton can otherwise cycle between two points ~0.2 mm apart until the
    # iteration limit (seen on a third of the two-force frames).
    radius, previous = np.full(K, float(step_mm)), np.zeros(K)
    for _ in range(iterations):
        J = model.project(model.position_jacobian_s(lin, s, cur.x.reshape(K, d)))
        U = cur.Ar @ cur.face
        step = np.linalg.lstsq(np.hstack([U, J]), cur.yr - cur.Ar @ cur.x, rcond=None)[0]
        step = step[U.shape[1]:]
        radius[step * previous < 0] *= 0.5
        step = previous = np.clip(step, -radius, radius)
        lin = model.relinearize(model.predict(cur.A, cur.x, cur.off))
        nxt = _evaluate(model, lin, feasible(step), cs)
        # A step that loses (beyond what the re-linearization itself changes) is halved,
        # then dropped; a point already evaluated (a step the range clips away) is not
        # evaluated again.
        for t in (0.5, 0.0):
            if nxt.rss <= cur.rss * (1 + 1e-4):
                break
            s_t = feasible(t * step)
            if not np.array_equal(s_t, nxt.s):
                nxt = _evaluate(model, lin, s_t, cs)
            if t == 0.0:  # the whole step lost: try a quarter of it next time
                radius = np.minimum(radius, 0.25 * np.abs(step))
        moved = float(np.max(np.abs(nxt.s - s)))
        settled = float(np.max(np.abs(nxt.x - cur.x)))
        # The count compares residuals in units of σ²; a change of 5 % of σ² within
        # half a step decides nothing (without this, frames circled between points
        # 0.1–1 mm apart whose residuals differ by 1e-4 σ²).
        flat = abs(nxt.rss - cur.rss) < RSS_SETTLED * sigma2 and moved < 0.5 * step_mm
        s, cur = nxt.s, nxt
        if (moved < 0.02 and settled < 0.1) or flat:
            break
    return Polished(s, lin, cur.rss, cur.x, cur.Ar, cur.yr)


def _spacing_fraction(s: np.ndarray, step: np.ndarray, gap: float) -> float:
    """Largest t in [0, 1] keeping ``s + t step`` at least ``gap`` apart (s sorted, feasible)."""
    t = 1.0
    ds, dstep = np.diff(s), np.diff(step)
    for a, b in zip(ds, dstep, strict=True):
        if b < 0:
            t = min(t, max((a - gap) / -b, 0.0))
    return t
