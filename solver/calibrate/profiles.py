"""The compliance profiles ``c(s) = 1/EI(s)`` a calibration can find, and their linear solves.

Each profile is linear in its parameters ``θ`` given its shape, ``c(s) = Σ_j θ_j φ_j(s)``, so
on one linearization of every frame the fit is the small bounded least-squares problem

    min_θ  Σ_f w_f² ‖Π_f (y_f − X_f θ)‖² + λ ‖D θ‖²,    c_min ≤ θ_j ≤ c_max,

with ``X_f = [J²(φ_j b_f)]_j`` (:mod:`.frames`), ``Π_f`` the projection off the frame's
anchor terms, ``w_f = 1/σ_f`` its noise, and the bounds those of a real instrument's EI.

- ``constant``: ``φ = 1``.
- ``soft_tip``: ``c = c_tip φ_L + c_body (1 − φ_L)`` with ``φ_L = 1`` on the distal ``L`` mm
  and 0 proximal to ``L + w`` (linear in between; a sharp step, ``w = 0``, is smeared over
  one node spacing so that the residual is continuous in ``L``). ``L`` enters nonlinearly:
  it is found by its profile likelihood, the two-parameter solve inside a search over a
  0.5 mm grid refined by golden section.
- ``table``: ``φ_j`` the piecewise-linear hats of a grid, with a smoothness penalty
  (:mod:`.table`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from rodforce.solver.calibrate.inputs import ProfileSpec
from rodforce.solver.checks import EI_RANGE_NMM2
from rodforce.solver.model.rod import Linearization

C_MIN, C_MAX = 1.0 / EI_RANGE_NMM2[1], 1.0 / EI_RANGE_NMM2[0]
"""Bounds of the compliance ((N·mm²)⁻¹): the EI range an instrument may have."""
L_STEP_MM = 0.5
"""Grid of the tip-length search (refined by golden section to :data:`GOLDEN_TOL_MM`)."""
GOLDEN_TOL_MM = 1e-3
CURVE_STEP_MM = 0.25
"""Grid of the tip length's profile likelihood (its interval)."""


@dataclass
class FrameState:
    """One frame on one linearization: what every profile's solve needs.

    ``bend`` (n, d) the bending vector; ``y`` (n*d,) the projected data (mm); ``off``
    (n*d,) the known offset; ``w`` its weight 1/σ (1/mm).
    """

    system: object  # FrameSystem
    lin: Linearization
    bend: np.ndarray
    y: np.ndarray
    off: np.ndarray
    w: float

    def design(self, phi: np.ndarray) -> np.ndarray:
        """Unprojected design (n*d, P) of the basis ``phi`` (n, P) at the nodes."""
        return self.system.columns(self.lin, phi, self.bend)


@dataclass
class Estimate:
    """A profile's solve on one linearization.

    Attributes
    ----------
    theta : ndarray, shape (P,)
        Compliance parameters ((N·mm²)⁻¹).
    designs : list of ndarray, each (n*d, P)
        Each frame's design, not projected (for the reconstructed shapes).
    extra : list of ndarray, each (n*d, E)
        Each frame's columns of the parameters that enter nonlinearly (``soft_tip``:
        ``∂p/∂L``), not projected; E = 0 for the others.
    informed : ndarray of bool, shape (P,)
        Parameters the data carry information on (some load distal to their support).
    penalty : ndarray, shape (P + E, P + E) or None
        ``λ DᵀD`` (in θ units) of a ``table``.
    info : dict
        Per profile: ``L_mm``, the profile of ``L`` (``L_grid_mm``, ``rss_grid``), ``lambda``.
    """

    theta: np.ndarray
    designs: list[np.ndarray]
    extra: list[np.ndarray]
    informed: np.ndarray
    penalty: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def params(self) -> np.ndarray:
        """θ and the nonlinear parameters (soft tip: L), shape (P + E,)."""
        L = self.info.get("L_mm")
        return self.theta if L is None else np.concatenate([self.theta, [L]])


def stacked(states: list[FrameState], designs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)``: every frame's projected, weighted design and data, stacked."""
    A = np.concatenate([st.w * st.system.model.project(X) for st, X in zip(states, designs,
                                                                          strict=True)])
    b = np.concatenate([st.w * st.y for st in states])
    return A, b


def bounded_lsq(A: np.ndarray, b: np.ndarray, pen: np.ndarray | None = None) -> np.ndarray:
    """``argmin ‖Aθ − b‖² + ‖pen θ‖²`` over ``C_MIN ≤ θ ≤ C_MAX`` (columns scaled first)."""
    if pen is not None:
        A = np.vstack([A, pen])
        b = np.concatenate([b, np.zeros(len(pen))])
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    As = A / scale
    x0, *_ = np.linalg.lstsq(As, b, rcond=None)
    if np.all((x0 >= C_MIN * scale) & (x0 <= C_MAX * scale)):
        return x0 / scale
    sol = lsq_linear(As, b, bounds=(C_MIN * scale, C_MAX * scale), method="bvls",
                     tol=1e-12)
    return sol.x / scale


class ConstantProfile:
    """``c(s) = θ``."""

    kind = "constant"

    def basis(self, s: np.ndarray, est: Estimate | None = None) -> np.ndarray:
        return np.ones((len(s), 1))

    def solve(self, states: list[FrameState], prev: Estimate | None) -> Estimate:
        designs = [st.design(self.basis(st.system.s)) for st in states]
        A, b = stacked(states, designs)
        theta = bounded_lsq(A, b)
        return Estimate(theta, designs, [np.zeros((len(d), 0)) for d in designs],
                        np.linalg.norm(A, axis=0) > 0)

    def resolve(self, states: list[FrameState], est: Estimate) -> np.ndarray:
        """θ (P,) on other linearizations, everything else as in ``est`` (for
        :func:`.intervals.iteration_jacobians`)."""
        designs = [st.design(self.basis(st.system.s)) for st in states]
        return bounded_lsq(*stacked(states, designs))

    def compliance(self, s: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``c`` (m,) at ``s`` (m,) and its gradient (m, P + E) in the parameters."""
        return np.full(len(s), params[0]), np.ones((len(s), 1))


class SoftTipProfile:
    """``c = c_tip φ_L + c_body (1 − φ_L)``; parameters ``(c_tip, c_body)`` and ``L``."""

    kind = "soft_tip"

    def __init__(self, spec: ProfileSpec, lengths_mm: list[float]):
        self.w = float(spec.transition_mm)
        short = min(lengths_mm)
        lo, hi = spec.tip_length_range_mm or (1.0, max(short - 10.0, 2.0))
        self.range = (float(lo), float(min(hi, short - 1.0)))

    def phi(self, s: np.ndarray, L: float | np.ndarray, exact: bool = False) -> np.ndarray:
        """``φ_L`` at nodes ``s`` (n,), for one L or a grid (nL,) -> (n, nL). On nodes a
        sharp step is a ramp over one node spacing (``exact``: the step itself)."""
        L = np.atleast_1d(np.asarray(L, dtype=float))[None, :]
        s = np.asarray(s, dtype=float)[:, None]
        if self.w > 0:
            return np.clip((L + self.w - s) / self.w, 0.0, 1.0)
        if exact:
            return (s <= L).astype(float)
        h = float(np.median(np.diff(s[:, 0]))) if len(s) > 1 else 1.0
        return np.clip((L - s) / h + 0.5, 0.0, 1.0)

    def dphi(self, s: np.ndarray, L: float) -> np.ndarray:
        """``∂φ_L/∂L`` (n,) at the nodes (the node ramp's slope)."""
        if self.w > 0:
            width = self.w
            lo, hi = L, L + self.w
        else:
            width = float(np.median(np.diff(s)))
            lo, hi = L - width / 2, L + width / 2
        return ((s > lo) & (s < hi)).astype(float) / width

    def basis(self, s: np.ndarray, est: Estimate) -> np.ndarray:
        p = self.phi(s, est.info["L_mm"])[:, 0]
        return np.stack([p, 1.0 - p], 1)

    def search(self, states: list[FrameState]) -> float:
        """The tip length (mm) that fits best on these linearizations: the 0.5 mm grid over
        the range, refined by golden section (the start of :func:`.fit.soft_tip_fit`)."""
        ones, ys = self._ones(states)
        grid = np.arange(self.range[0], self.range[1] + 1e-9, L_STEP_MM)
        rss, _ = self._profile(states, ones, ys, grid)
        i = int(np.argmin(rss))
        a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        L = golden_min(lambda v: float(self._profile(states, ones, ys, np.array([v]))[0][0]),
                    a, b, tol=GOLDEN_TOL_MM)
        return float(grid[i]) if self.residual_at(states, L) > rss[i] else float(L)

    def at(self, L: float) -> FixedTip:
        """This profile with its tip length held at ``L`` (mm)."""
        return FixedTip(self, float(L))

    def solve_at(self, states: list[FrameState], L: float) -> Estimate:
        """``(c_tip, c_body)`` for tip length ``L`` on these linearizations."""
        theta = self._profile(states, *self._ones(states), np.array([L]))[1][0]
        est = Estimate(theta, [], [], np.ones(2, bool), info={"L_mm": float(L)})
        est.designs = [st.design(self.basis(st.system.s, est)) for st in states]
        est.extra = [st.design(((theta[0] - theta[1]) * self.dphi(st.system.s, L))[:, None])
                     for st in states]
        est.informed = np.array([any(np.any(d[:, 0] != 0) for d in est.designs), True])
        return est

    def curve(self, states: list[FrameState]) -> dict[str, np.ndarray]:
        """The profile of the tip length on a fine grid: per ``L`` (nL,) the weighted
        residual, the best ``(c_tip, c_body)`` (nL, 2) and their variances given ``L``
        (nL, 2) in units of the noise (for the profile-likelihood intervals)."""
        ones, ys = self._ones(states)
        grid = np.arange(self.range[0], self.range[1] + 1e-9, CURVE_STEP_MM)
        rss, theta, G = self._profile(states, ones, ys, grid, with_gram=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] ** 2
            var = np.stack([G[:, 1, 1] / det, G[:, 0, 0] / det], 1)
        return {"L_mm": grid, "rss": rss, "theta": theta, "var": var}

    def resolve(self, states: list[FrameState], est: Estimate) -> np.ndarray:
        """``(c_tip, c_body)`` on other linearizations at ``est``'s tip length."""
        return self._profile(states, *self._ones(states), np.array([est.info["L_mm"]]))[1][0]

    def residual_at(self, states: list[FrameState], L: float) -> float:
        """The weighted residual with both compliances at their best for tip length L."""
        return float(self._profile(states, *self._ones(states), np.array([L]))[0][0])

    def _ones(self, states) -> tuple[list[np.ndarray], list[np.ndarray]]:
        ones = [st.system.model.project(st.design(np.ones((st.system.n, 1))))[:, 0] * st.w
                for st in states]
        return ones, [st.w * st.y for st in states]

    def _profile(self, states, ones, ys, Ls, with_gram: bool = False):
        """Weighted residual (nL,) and ``(c_tip, c_body)`` (nL, 2) at each tip length
        (and their Gram matrices (nL, 2, 2) with ``with_gram``)."""
        G = np.zeros((len(Ls), 2, 2))
        g = np.zeros((len(Ls), 2))
        yy = 0.0
        for st, one, y in zip(states, ones, ys, strict=True):
            Xt = st.w * st.system.model.project(st.design(self.phi(st.system.s, Ls)))
            Xb = one[:, None] - Xt
            G[:, 0, 0] += np.einsum("ij,ij->j", Xt, Xt)
            G[:, 0, 1] += np.einsum("ij,ij->j", Xt, Xb)
            G[:, 1, 1] += np.einsum("ij,ij->j", Xb, Xb)
            g[:, 0] += Xt.T @ y
            g[:, 1] += Xb.T @ y
            yy += float(y @ y)
        G[:, 1, 0] = G[:, 0, 1]
        rss, theta = _two_param_bounded(G, g, yy)
        return (rss, theta, G) if with_gram else (rss, theta)

    def compliance(self, s: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ct, cb, L = params
        p = self.phi(s, L, exact=True)[:, 0]
        grad = np.zeros((len(s), 3))
        grad[:, 0], grad[:, 1] = p, 1.0 - p
        if self.w > 0:
            ramp = (s > L) & (s < L + self.w)
            grad[ramp, 2] = (ct - cb) / self.w
        return ct * p + cb * (1.0 - p), grad


class FixedTip:
    """A :class:`SoftTipProfile` whose tip length is held (the inner fit of the search)."""

    kind = "soft_tip"

    def __init__(self, parent: SoftTipProfile, L: float):
        self.parent, self.L = parent, L

    def basis(self, s: np.ndarray, est: Estimate) -> np.ndarray:
        return self.parent.basis(s, est)

    def solve(self, states: list[FrameState], prev: Estimate | None) -> Estimate:
        return self.parent.solve_at(states, self.L)

    def resolve(self, states: list[FrameState], est: Estimate) -> np.ndarray:
        return self.parent.resolve(states, est)


def _two_param_bounded(G: np.ndarray, g: np.ndarray, yy: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``G`` (m, 2, 2), ``g`` (m, 2): the best θ in [C_MIN, C_MAX]² of
    ``yy − 2gᵀθ + θᵀGθ`` (every face of the box tried) and its value."""
    m = len(G)
    cands = []
    det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        free = np.stack([(G[:, 1, 1] * g[:, 0] - G[:, 0, 1] * g[:, 1]) / det,
                         (G[:, 0, 0] * g[:, 1] - G[:, 0, 1] * g[:, 0]) / det], 1)
        cands.append(np.where(np.isfinite(free), free, C_MIN))
        for j in (0, 1):
            o = 1 - j
            for v in (C_MIN, C_MAX):
                th = np.empty((m, 2))
                th[:, j] = v
                th[:, o] = np.clip(np.where(G[:, o, o] > 0, (g[:, o] - G[:, o, j] * v)
                                            / G[:, o, o], C_MIN), C_MIN, C_MAX)
                cands.append(th)
    best_val = np.full(m, np.inf)
    best = np.full((m, 2), C_MIN)
    for th in cands:
        ok = np.all((th >= C_MIN) & (th <= C_MAX), axis=1)
        val = yy - 2 * np.einsum("mi,mi->m", g, th) + np.einsum("mi,mij,mj->m", th, G, th)
        better = ok & (val < best_val)
        best_val[better], best[better] = val[better], th[better]
    return best_val, best


def golden_min(f, a: float, b: float, tol: float) -> float:
    """Minimizer of ``f`` on [a, b] by golden-section search to ``tol`` (the better of
    the last two points)."""
    r = (np.sqrt(5.0) - 1) / 2
    c, d = b - r * (b - a), a + r * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - r * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + r * (b - a)
            fd = f(d)
    return c if fc < fd else d
