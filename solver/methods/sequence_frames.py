"""What the sequence method keeps of each frame: its model, grid costs and fits.

Each frame is checked and oriented as a single frame is
(:func:`rodforce.solver.methods.input_checks.orient`), then reduced on the sequence's
common candidate grid ``s_j`` (M,) to the unconstrained residual of every support of up
to two grid forces (:func:`rodforce.solver.search.bounds.enumerate_unconstrained`), in
units of the frame's noise variance:

    c_f(S) = rss_f(S) / σ_f²,   σ_f² = max(σ_points², rss_f(best pair) / (n·d − 2(d+1)), floor²)

(the larger of the model-free noise and the residual variance of the largest model, as
the single-frame count rule takes it, so that model misfit does not become forces).
Costs of three forces are computed for a given pair only (:meth:`FrameData.third_costs`),
from the frame's grid system, which is kept only when three forces may be pooled.
Polished supports and their fits are cached per frame and per support, since
overlapping windows ask for the same ones. A frame's data is a function of the frame,
its settings and the grid alone: a recording's frames may be prepared and solved in
any order (and a long recording in chunks) with the same answers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rodforce.constraints import ConstraintSet
from rodforce.errors import InputError
from rodforce.solver.methods.common import point_noise_mm
from rodforce.solver.methods.estimate import check_grid_size
from rodforce.solver.methods.global_search import grid_count_tau
from rodforce.solver.methods.input_checks import Oriented, input_notes, orient
from rodforce.solver.methods.noise import points_white, under_noise
from rodforce.solver.model.count_rule import SIGMA_FLOOR_MM
from rodforce.solver.model.design import build_grid_system
from rodforce.solver.model.grid import GridSystem
from rodforce.solver.model.rod import RodModel
from rodforce.solver.problem import Problem
from rodforce.solver.search.bounds import enumerate_unconstrained
from rodforce.solver.search.polish import Polished, polish
from rodforce.solver.uncertainty.intervals import correlation_factor

__all__ = ["TANGENTIAL_PRIOR_MN", "FrameData", "PolishCache", "frame_state_bytes",
           "prepare_frame", "prior_system"]


class PolishCache:
    """A frame's polished supports (:func:`rodforce.solver.search.polish.polish`) and
    their position information, keyed by the exact support (grid indices): a support
    is polished once however many windows ask for it, and the answer never depends on
    which window asked first."""

    def __init__(self, model: RodModel, grid: np.ndarray, cs: ConstraintSet) -> None:
        self.model, self.grid, self.cs = model, grid, cs
        self.step_mm = float(np.median(np.diff(grid))) if len(grid) > 1 else 1.0
        self._fits: dict[tuple[int, ...], Polished] = {}
        self._info: dict[tuple[int, ...], tuple] = {}

    def get(self, support: tuple[int, ...]) -> Polished:
        key = tuple(int(i) for i in support)
        pol = self._fits.get(key)
        if pol is None:
            pol = self._fits[key] = polish(self.model, self.grid[list(key)], self.cs,
                                           step_mm=self.step_mm)
        return pol

    def info(self, support: tuple[int, ...]) -> tuple | None:
        return self._info.get(tuple(int(i) for i in support))

    def set_info(self, support: tuple[int, ...], info: tuple) -> None:
        self._info[tuple(int(i) for i in support)] = info


@dataclass
class FrameData:
    """One frame of a sequence, reduced on the common grid.

    Attributes
    ----------
    index : int
        Position in the sequence (0-based).
    problem : Problem
        The frame's problem, oriented tip → base.
    model : RodModel
    oriented : Oriented
        The orientation record (its checks run on the frame's result).
    notes : list of str
        Input warnings of this frame.
    cs : ConstraintSet
    gs : PriorSystem
        Reduced system on the common grid, with the tangential prior (``H`` and ``g``
        only when three forces may be pooled: they are (M·d)² numbers).
    s2_mm2 : float
        σ_f² (mm²) the costs are divided by.
    costs : {0: float array (), 1: (M,), 2: (M, M)}
        ``c_f`` of every support (σ² units; ``inf`` where the spacing or the frame's
        search range forbids it).
    tau : float
        The single-frame count penalty on this grid (σ² units).
    prep_ms : float
        Time spent preparing it (ms).
    fits : PolishCache
        Its polished supports.
    """

    index: int
    problem: Problem
    model: RodModel
    oriented: Oriented
    notes: list[str]
    cs: ConstraintSet
    gs: PriorSystem
    s2_mm2: float
    costs: dict[int, np.ndarray]
    tau: float
    prep_ms: float
    fits: PolishCache = field(repr=False)

    @property
    def grid(self) -> np.ndarray:
        return self.gs.s_mm

    def support_cost(self, support) -> float:
        """``c_f`` of a support of 0–2 grid indices (increasing)."""
        return float(self.costs[len(support)][tuple(support)])

    def third_costs(self, i: int, j: int) -> np.ndarray:
        """``c_f({i, j, k})`` for every candidate k (M,); ``inf`` where k is closer than
        the spacing to i or j or outside the frame's search range."""
        gs, d = self._system(), self.gs.dim
        M = len(gs.s_mm)
        k = np.arange(M)
        ok = self._allowed() & (np.abs(gs.s_mm - gs.s_mm[i]) >= self._gap()) & \
            (np.abs(gs.s_mm - gs.s_mm[j]) >= self._gap())
        out = np.full(M, np.inf)
        if not ok.any():
            return out
        kk = k[ok]
        blocks = np.concatenate([np.broadcast_to(np.r_[i * d:(i + 1) * d, j * d:(j + 1) * d],
                                                 (len(kk), 2 * d)),
                                 kk[:, None] * d + np.arange(d)], axis=1)
        Hs = gs.H[blocks[:, :, None], blocks[:, None, :]]
        gsub = gs.g[blocks]
        ridge = 1e-12 * np.trace(Hs, axis1=1, axis2=2)[:, None, None] * np.eye(3 * d)
        try:
            x = np.linalg.solve(Hs + ridge, gsub[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return out
        out[ok] = np.maximum(gs.yy - np.sum(gsub * x, axis=1), 0.0) / self.s2_mm2
        return out

    def pair_costs_given(self, k: int) -> np.ndarray:
        """``c_f({i, j, k})`` for every pair (i, j), i < j, with the force at candidate k
        fixed (M, M); ``inf`` where the spacing (to k too) or the range forbids it. The
        pair enumeration on the system with k's block eliminated (Schur complement)."""
        gs, d = self._system(), self.gs.dim
        grid = gs.s_mm
        blk = np.arange(k * d, (k + 1) * d)
        Hk = gs.H[:, blk]
        try:
            Wk = np.linalg.inv(gs.H[np.ix_(blk, blk)])
        except np.linalg.LinAlgError:
            return np.full((len(grid), len(grid)), np.inf)
        H = gs.H - Hk @ Wk @ Hk.T
        g = gs.g - Hk @ (Wk @ gs.g[blk])
        yy = gs.yy - float(gs.g[blk] @ Wk @ gs.g[blk])
        en = enumerate_unconstrained(H, g, yy, grid, d, (2,), self.cs.spacing.min_spacing_mm)
        sys_k = PriorSystem(grid, d, H, g, yy)
        i, j = en[2].supports.T
        c = np.full((len(grid), len(grid)), np.inf)
        c[i, j] = _exact(sys_k, en[2].supports, en[2].rss)
        bad = ~self._allowed() | (np.abs(grid - grid[k]) < self._gap())
        c[bad, :] = np.inf
        c[:, bad] = np.inf
        return np.maximum(c, 0.0) / self.s2_mm2

    def _gap(self) -> float:
        return self.cs.spacing.min_spacing_mm - 1e-9

    def _allowed(self) -> np.ndarray:
        s = self.gs.s_mm
        rng = self.cs.search_range
        return (s >= rng.lo_mm - 1e-9) & (s <= rng.hi_mm + 1e-9)

    def _system(self) -> PriorSystem:
        if self.gs.H is None:
            raise RuntimeError("three-force costs asked of a frame prepared for at most "
                               "two pooled forces")
        return self.gs

    def polished(self, support: tuple[int, ...]) -> Polished:
        """The support (grid indices) polished off the grid; cached per support."""
        return self.fits.get(support)

    def shift_information(self, support: tuple[int, ...]) -> np.ndarray:
        """Fisher information (1/mm²) of each polished position of ``support`` in this
        frame, the forces' normal parts and the other positions profiled out:
        ``1 / (c σ_f² [(XᵀX)⁻¹]_kk)`` with ``X = [A N, ∂p/∂s]`` at the polished fit and
        c the correlation factor of its residual
        (:func:`rodforce.solver.uncertainty.intervals.correlation_factor`)."""
        return self._information(support)[0]

    def magnitude_variance(self, support: tuple[int, ...]) -> np.ndarray:
        """Variance (mN²) of each polished force's magnitude of ``support`` in this frame
        at its polished positions, through its normal part ``c`` (the tangential part
        in proportion, as the friction cone pins it): ``ρ² c_f σ_f² ĉᵀ [(X_NᵀX_N)⁻¹]_kk ĉ``
        with ``X_N = A N`` the normal columns, ρ = |F| / |c| and c_f as in
        :meth:`shift_information` (``inf`` for a force without a normal part)."""
        return self._information(support)[1]

    def magnitude_slope(self, support: tuple[int, ...]) -> np.ndarray:
        """``∂|F̂_k|/∂s_k`` (K,) mN/mm of each polished force of ``support``, the data
        fixed: ``ρ ĉᵀ [−(X_NᵀX_N)⁻¹ X_Nᵀ ∂p/∂s]_k`` (Gauss–Newton, the notation of
        :meth:`magnitude_variance`): what a frame's magnitude becomes at a position a
        little off its own."""
        return self._information(support)[2]

    def _information(self, support: tuple[int, ...]) -> Information:
        info = self.fits.info(support)
        if info is None:
            pol = self.polished(support)
            K = len(pol.s_mm)
            info = _no_information(K) if K == 0 or pol.Ar is None \
                else self._shift_information(pol)
            self.fits.set_info(support, info)
        return info

    def _shift_information(self, pol: Polished) -> Information:
        K = len(pol.s_mm)
        m, d = self.model, self.model.dim
        J = m.project(m.position_jacobian_s(pol.lin, pol.s_mm, pol.x_mN.reshape(K, d)))
        # Normal parts only: the friction cone pins the tangential part, which otherwise
        # trades against the position and understates what a frame knows of it ~5x
        # (see rodforce.solver.uncertainty.positions).
        t = m.tangents_at(pol.lin, pol.s_mm)
        cols, bases = [], []
        for k in range(K):
            basis = np.linalg.svd(np.eye(d) - np.outer(t[k], t[k]))[0][:, :d - 1]
            bases.append(basis)
            cols.append(pol.Ar[:, k * d:(k + 1) * d] @ basis)
        Xn = np.hstack(cols)
        X = np.hstack([Xn, J])
        # Correlated residuals (smooth segmentation error) carry less information than
        # their count says: the same variance factor as the frame's own intervals.
        H = pol.Ar.T @ pol.Ar
        cf = correlation_factor(pol.Ar, pol.yr - pol.Ar @ pol.x_mN, H, pol.x_mN, m.n, d,
                                float(np.median(np.diff(m.s))))
        s2 = self.s2_mm2 * cf
        try:
            cov = np.linalg.inv(X.T @ X)
            cov_n = np.linalg.inv(Xn.T @ Xn)
        except np.linalg.LinAlgError:
            return _no_information(K)
        diag = np.diag(cov)[K * (d - 1):]
        info = np.where(diag > 0, 1.0 / (np.maximum(diag, 1e-300) * s2), 0.0)
        # The magnitude through the normal part (the tangential part kept in proportion,
        # as the friction cone pins it): its variance at fixed positions, and its slope
        # in each force's own position with the data fixed (Gauss–Newton).
        slope_n = -cov_n @ (Xn.T @ J)  # (K(d−1), K) mN/mm
        x = pol.x_mN.reshape(K, d)
        var, slope = np.full(K, np.inf), np.zeros(K)
        for k in range(K):
            c = bases[k].T @ x[k]
            cn = float(np.linalg.norm(c))
            if cn <= 1e-9 * max(float(np.linalg.norm(x[k])), 1e-300):
                continue
            blk = slice(k * (d - 1), (k + 1) * (d - 1))
            u, ratio = c / cn, float(np.linalg.norm(x[k])) / cn
            var[k] = ratio**2 * s2 * float(u @ cov_n[blk, blk] @ u)
            slope[k] = ratio * float(u @ slope_n[blk, k])
        return info, var, slope


Information = tuple[np.ndarray, np.ndarray, np.ndarray]
"""A polished support's position information (K,) 1/mm², magnitude variances (K,) mN²
and magnitude slopes (K,) mN/mm: :meth:`FrameData.shift_information`,
:meth:`FrameData.magnitude_variance`, :meth:`FrameData.magnitude_slope`."""


def _no_information(K: int) -> Information:
    return np.zeros(K), np.full(K, np.inf), np.zeros(K)


TANGENTIAL_PRIOR_MN = 200.0
"""The search's prior scale of a tangential part: ``μ × 200 mN`` (μ the request's
friction coefficient, 0.3 when none is given)."""


@dataclass
class PriorSystem:
    """The grid system with a Gaussian prior on each force's tangential part: ``H``
    (M·d, M·d) plus ``λ t_j t_jᵀ`` on each candidate's block, λ = σ₀² / T², T =
    :data:`TANGENTIAL_PRIOR_MN` × μ. Friction, the exact cone, is fitted after the
    search; with the tangential parts left free a force near the tip (whose tangential
    part moves nothing) and pairs whose tangential parts mimic the anchor make the
    residuals meaningless, and with them left out (normal parts only) a strong force's
    friction shifts the fitted positions by millimetres."""

    s_mm: np.ndarray
    dim: int
    H: np.ndarray | None
    g: np.ndarray | None
    yy: float


def prior_system(gs: GridSystem, lam_mm2_per_mN2: float) -> PriorSystem:
    """``gs`` with the tangential prior of weight ``lam_mm2_per_mN2`` on every candidate."""
    M, d = len(gs.s_mm), gs.dim
    H = gs.H.copy()
    t = gs.tangents
    for j in range(M):
        H[j * d:(j + 1) * d, j * d:(j + 1) * d] += lam_mm2_per_mN2 * np.outer(t[j], t[j])
    return PriorSystem(gs.s_mm, d, H, gs.g, gs.yy)


def _exact(gs: PriorSystem, supports: np.ndarray, rss: np.ndarray) -> np.ndarray:
    """``rss`` with the supports the batched enumeration left without a value (an
    ill-conditioned block, e.g. a force at the very tip, whose tangential part moves
    nothing) solved by least squares (pseudo-inverse), batched."""
    rss = np.array(rss, dtype=float)
    bad = np.flatnonzero(~np.isfinite(rss))
    if len(bad) == 0:
        return rss
    d = gs.dim
    idx = (supports[bad][:, :, None] * d + np.arange(d)).reshape(len(bad), -1)
    Hs = gs.H[idx[:, :, None], idx[:, None, :]]
    gsub = gs.g[idx]
    x = np.einsum("nab,nb->na", np.linalg.pinv(Hs, rcond=1e-10, hermitian=True), gsub)
    rss[bad] = np.maximum(gs.yy - np.sum(gsub * x, axis=1), 0.0)
    return rss


def _grid_costs(model: RodModel, grid: np.ndarray, cs: ConstraintSet, lin=None):
    """``(normal system, {1: c1 (M,), 2: c2 (M, M)} in mm², the full grid system)`` on
    ``lin`` (default: the first linearization)."""
    gs = build_grid_system(model, grid, lin)
    M = len(grid)
    mu = cs.friction.mu if cs.friction.mu is not None else 0.3
    s2_0 = max(point_noise_mm(model) ** 2, SIGMA_FLOOR_MM**2)
    ns = prior_system(gs, s2_0 / max(mu * TANGENTIAL_PRIOR_MN, 1.0) ** 2)
    en = enumerate_unconstrained(ns.H, ns.g, ns.yy, grid, ns.dim, (0, 1, 2),
                                 cs.spacing.min_spacing_mm)
    rng = cs.search_range
    allowed = (grid >= rng.lo_mm - 1e-9) & (grid <= rng.hi_mm + 1e-9)
    c1 = np.where(allowed, _exact(ns, en[1].supports, en[1].rss), np.inf)
    c2 = np.full((M, M), np.inf)
    i, j = en[2].supports.T
    c2[i, j] = _exact(ns, en[2].supports, en[2].rss)
    c2[~allowed, :] = np.inf
    c2[:, ~allowed] = np.inf
    return ns, {1: c1, 2: c2}, gs


def _own_support(c: dict, yy_cost: float, s2: float, tau: float) -> tuple[int, ...]:
    """The frame's own best grid support of up to two forces by the single-frame
    penalty (``c`` in mm², τ per force)."""
    options = [((), yy_cost), ((int(np.argmin(c[1])),), float(np.min(c[1])))]
    if np.isfinite(c[2]).any():
        ij = np.unravel_index(int(np.argmin(c[2])), c[2].shape)
        options.append(((int(ij[0]), int(ij[1])), float(c[2][ij])))
    return min(options, key=lambda o: o[1] / s2 + tau * len(o[0]))[0]


def frame_state_bytes(n_candidates: int, dim: int, three_forces: bool) -> int:
    """What one prepared frame holds that grows with the grid (bytes): the pair costs
    (M²) and, when three forces may be pooled, the grid system (M·d)² and its right
    side; 8-byte numbers."""
    md = n_candidates * dim
    return 8 * (n_candidates**2 + (md * md + md if three_forces else 0))


def sequence_noise(problem: Problem, model: RodModel) -> RodModel:
    """``model`` under the frame's stated error model (white noise of the points' own σ
    when none is stated), as single frames fit it
    (:func:`rodforce.solver.methods.noise.under_noise`).

    Raises :class:`InputError` for a ``kernel: estimate`` still unresolved here: a
    recording resolves it before (one model pooled over its frames,
    :func:`rodforce.solver.methods.noise_recording.with_recording_noise`), a live source
    as it goes (:class:`~rodforce.solver.methods.noise_recording.LiveNoise`).
    """
    stated = problem.stated_noise()
    if stated == "estimate":
        raise InputError("centerline.error_model.kernel",
                         "'estimate' needs the recording's frames to pool over; this "
                         "frame could not be solved to give its part")
    if stated is None:
        stated = points_white(model)
    return under_noise(model, stated)


def prepare_frame(index: int, problem: Problem, grid: np.ndarray,
                  three_forces: bool = True) -> FrameData:
    """Check, orient and reduce one frame on the common ``grid`` (M,) mm.

    The costs are taken on the shape fitted by the frame's own best support of up to
    two forces, polished and re-linearized (as ``global`` polishes before it counts):
    on the first linearization, the misfit a strong force's linearization leaves (tens
    of σ² on a large bend) is consistent from frame to frame, and the window would
    pool it into a spurious force. ``three_forces`` False drops the grid system once
    the costs are taken (the window search then pools at most two forces).

    The result depends on the frame, its settings and ``grid`` only (no state carried
    from other frames), so that every order of preparing a recording's frames agrees.

    Raises :class:`rodforce.errors.InputError` on bad input, as a single frame would.
    """
    t0 = time.perf_counter()
    problem.validate()
    o = orient(problem)
    problem, model = o.problem, o.model
    model = sequence_noise(problem, model)
    notes = o.notes + input_notes(problem, model)
    if problem.max_grid_candidates is not None:
        check_grid_size(problem, model.cl.length_mm)
    cs = ConstraintSet.from_problem(problem, model.cl.length_mm)
    d = model.dim
    rows = model.n * d - model.n_anchor_params
    s2_0 = max(point_noise_mm(model) ** 2, SIGMA_FLOOR_MM**2)
    fits = PolishCache(model, grid, cs)
    ns, c, gs = _grid_costs(model, grid, cs)
    tau = grid_count_tau(gs, cs)
    support = _own_support(c, ns.yy, s2_0, tau)
    if support:
        ns, c, gs = _grid_costs(model, grid, cs, fits.get(support).lin)
    best_pair = float(np.min(c[2])) if np.isfinite(c[2]).any() else float(np.min(c[1]))
    s2 = max(s2_0, best_pair / max(rows - 2 * (d + 1), 1))
    if not three_forces:
        ns = PriorSystem(ns.s_mm, d, None, None, ns.yy)
    costs = {0: np.array(ns.yy / s2), 1: c[1] / s2, 2: c[2] / s2}
    return FrameData(index, problem, model, o, notes, cs, ns, s2, costs, tau,
                     (time.perf_counter() - t0) * 1e3, fits)
