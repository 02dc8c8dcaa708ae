"""Candidate contact grids and their reduced Gram system.

A grid ``s_1 < … < s_M`` over the search range carries one force vector per candidate.
Its design ``A_all = model.design(lin, s)`` (n·d, M·d) is dense and tall; every method
that searches over the grid only needs the *reduced* least-squares data

    ‖P⊥(A F − y)‖² = Fᵀ H F − 2 gᵀ F + ‖P⊥ y‖²,   H = Aᵀ P⊥ A,  g = Aᵀ P⊥ y,

with P⊥ the projector that removes the free anchor's affine columns (identity for a
known anchor). With ``H + βI = Rᵀ R`` (Cholesky, R upper triangular), the fit term is
``‖R F − c‖² + const`` where ``c = R⁻ᵀ g``: M·d rows instead of n·d, which is what
makes an interior-point solve fast. :class:`GridSystem` holds these per shape.

Also here, shared by the search methods: the model-free noise estimate
(:func:`noise_sigma_mm`) that sets their regularization, the count rule
(:mod:`rodforce.solver.model.count_rule`, re-exported: an added force must lower the residual by
more
than noise alone would at any position, false-alarm probability 1 %; the path length
of the grid's columns it needs is :meth:`GridSystem.path_length`), and
:class:`NormalSearch`, a vectorized exchange search over supports on the grid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cho_factor, solve_triangular

from rodforce.constraints.bounds import SearchRange
from rodforce.errors import InputError
from rodforce.solver.model.count_rule import (  # noqa: F401  (re-exported: the methods import them here)
    FALSE_ALARM,
    SIGMA_FLOOR_MM,
    count_noise_variance,
    count_penalty,
    path_length,
    select_count,
)
from rodforce.solver.model.preprocess import noise_sigma_mm  # noqa: F401  (re-exported for the methods)
from rodforce.solver.model.rod import Linearization, RodModel

MAX_CANDIDATES = 2000
"""Most candidates a grid may have (the dense Gram is (M·d)² doubles)."""



def candidate_grid(search_range: SearchRange, spacing_mm: float) -> np.ndarray:
    """Candidates (M,) mm from ``lo`` to ``hi`` inclusive, ``spacing_mm`` apart (last one
    placed at ``hi``).

    Raises
    ------
    ValueError
        ``contacts.grid_spacing_mm`` when not positive, or when the grid would exceed
        :data:`MAX_CANDIDATES`.
    """
    if not (np.isfinite(spacing_mm) and spacing_mm > 0):
        raise InputError("contacts.grid_spacing_mm", f"must be > 0, got {spacing_mm}")
    width = search_range.width_mm
    m = int(np.floor(width / spacing_mm + 1e-9)) + 1
    if m + 1 > MAX_CANDIDATES:
        raise InputError(
            "contacts.grid_spacing_mm", f"{spacing_mm} mm over {width:.1f} mm gives more than "
            f"{MAX_CANDIDATES} candidates; use at least {width / (MAX_CANDIDATES - 1):.3f} mm"
        )
    s = search_range.lo_mm + spacing_mm * np.arange(m)
    if search_range.hi_mm - s[-1] > 1e-6 * max(spacing_mm, 1.0):
        s = np.append(s, search_range.hi_mm)
    return s


def grid_for_problem(problem) -> np.ndarray:
    """The candidate arclengths (M,) mm a search method would use for ``problem``
    (a :class:`rodforce.solver.problem.Problem`), on the smoothed curve's length.

    Raises
    ------
    ValueError
        ``contacts.search_range_mm`` beyond the instrument, or a grid over the limits.
    """
    from rodforce.solver.model.preprocess import prepare

    length = prepare(problem.points_mm, problem.smoothing).length_mm
    rng = SearchRange.for_instrument(problem.contacts.search_range_mm, length)
    return candidate_grid(rng, problem.contacts.grid_spacing_mm)


@dataclass
class GridSystem:
    """The reduced least-squares data of one candidate grid on one shape.

    Attributes
    ----------
    s_mm : ndarray, shape (M,)
        Candidate arclengths (mm).
    dim : int
    H : ndarray, shape (M*d, M*d)
        ``Aᵀ P⊥ A`` (mm²/mN²).
    g : ndarray, shape (M*d,)
        ``Aᵀ P⊥ (y − offset)`` (mm²/mN).
    yy : float
        ``‖P⊥ (y − offset)‖²`` (mm²): the residual of F = 0.
    tangents : ndarray, shape (M, d)
        Unit tangents at the candidates on the linearization.
    scale : ndarray, shape (M,)
        ``sqrt(trace(H_jj) / d)``: rms displacement (mm) per mN at candidate j; the
        group penalty is weighted with it so that it does not favour stiff spots.
    n_rows : int
        Number of data rows ``n·d``.
    n_free : int
        Anchor parameters projected out (0 for a known anchor).
    """

    s_mm: np.ndarray
    dim: int
    H: np.ndarray
    g: np.ndarray
    yy: float
    tangents: np.ndarray
    scale: np.ndarray
    n_rows: int
    n_free: int
    _factors: dict = field(default_factory=dict, repr=False)

    @classmethod
    def build(
        cls, model: RodModel, s_mm: np.ndarray, lin: Linearization | None = None
    ) -> GridSystem:
        """Design, project and reduce for candidates ``s_mm`` (M,) on ``lin`` (default:
        the first linearization, i.e. the smoothed measured shape)."""
        lin = lin or model.first_linearization()
        s_mm = np.asarray(s_mm, dtype=float)
        A = model.design(lin, s_mm)
        off = model.offset(lin)
        yr = model.project(model.y - off)
        Ar = model.project(A)
        H = Ar.T @ Ar
        g = Ar.T @ yr
        d = model.dim
        diag = np.diag(H).reshape(-1, d).sum(1) / d
        return cls(
            s_mm=s_mm,
            dim=d,
            H=H,
            g=g,
            yy=float(yr @ yr),
            tangents=model.tangents_at(lin, s_mm),
            scale=np.sqrt(np.maximum(diag, 1e-300)),
            n_rows=model.n * d,
            n_free=model.n_anchor_params,
        )

    @property
    def M(self) -> int:
        return len(self.s_mm)

    def ridge(self, rel: float = 1e-9) -> float:
        """A numerical ridge β (mm²/mN²): ``rel`` times the mean diagonal of H."""
        return float(rel * np.mean(np.diag(self.H)))

    def factor(self, beta: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``R`` (M*d, M*d) upper triangular and ``c`` (M*d,) with
        ``‖R F − c‖² = Fᵀ (H + βI) F − 2 gᵀ F + ‖c‖²``.

        ``β`` (default :meth:`ridge`) makes the Gram definite: neighbouring candidates on
        a fine grid have nearly parallel columns. Cached per β.
        """
        beta = self.ridge() if beta is None else float(beta)
        if beta not in self._factors:
            Hb = self.H + beta * np.eye(len(self.H))
            for _ in range(6):
                try:
                    c_and_lower = cho_factor(Hb, lower=False, check_finite=False)
                    break
                except np.linalg.LinAlgError:
                    beta = 10.0 * beta + 1e-12
                    Hb = self.H + beta * np.eye(len(self.H))
            else:  # pragma: no cover - a Gram matrix plus a ridge is definite
                raise np.linalg.LinAlgError("Gram matrix is not positive definite")
            R = np.triu(c_and_lower[0])
            c = solve_triangular(R, self.g, trans="T", lower=False, check_finite=False)
            self._factors[beta] = (R, c)
        return self._factors[beta]

    def rss(self, F: np.ndarray) -> float:
        """Residual sum of squares (mm²) of stacked forces F (M*d,) on this shape."""
        F = np.ravel(F)
        return float(F @ self.H @ F - 2.0 * self.g @ F + self.yy)

    def block(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sub-Gram ``H[S, S]`` and ``g[S]`` for candidate indices ``idx`` (K,)."""
        d = self.dim
        cols = (np.asarray(idx)[:, None] * d + np.arange(d)[None, :]).ravel()
        return self.H[np.ix_(cols, cols)], self.g[cols]

    def normal_basis(self) -> np.ndarray:
        """(M, d, d−1) orthonormal bases of the plane normal to each candidate's tangent."""
        t = self.tangents
        if self.dim == 2:
            return np.stack([-t[:, 1], t[:, 0]], 1)[:, :, None]
        seed = np.eye(3)[np.argmin(np.abs(t), axis=1)]
        n1 = seed - np.einsum("md,md->m", seed, t)[:, None] * t
        n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
        return np.stack([n1, np.cross(t, n1)], 2)

    def normal_gram(self) -> np.ndarray:
        """(M, q, M, q) Gram of the normal components, q = d − 1 (mm²/mN²). Cached."""
        if "normal_gram" not in self._factors:
            N = self.normal_basis()
            M, d, _ = N.shape
            H4 = self.H.reshape(M, d, M, d)
            self._factors["normal_gram"] = np.einsum(
                "jaq,jakb,kbr->jqkr", N, H4, N, optimize=True)
        return self._factors["normal_gram"]

    def path_length(self, dof: int) -> float:
        """Λ (rad) of the count rule (:func:`rodforce.solver.model.count_rule.path_length`) for
        forces
        with ``dof`` free components: the normal ones (d − 1) or all d."""
        key = ("path_length", int(dof))
        if key not in self._factors:
            G = (self.normal_gram() if dof == self.dim - 1
                 else self.H.reshape(self.M, self.dim, self.M, self.dim))
            self._factors[key] = path_length(G)
        return self._factors[key]

    def normal_fit(self, idx: np.ndarray) -> tuple[float, np.ndarray]:
        """Least squares with purely normal forces at candidates ``idx`` (K,).

        Returns the residual (mm²) and the forces (K, d) mN. Friction keeps the
        tangential parts within μ ≤ 0.3 of the normal ones, so this is the cheap proxy
        the search methods screen supports with: a free tangential part would let a
        support fit with forces no contact can exert.
        """
        idx = np.asarray(idx)
        H, g = self.block(idx)
        K, d = len(idx), self.dim
        Nb = self.normal_basis()[idx]  # (K, d, d-1)
        N = np.zeros((K * d, K * (d - 1)))
        for k in range(K):
            N[k * d : (k + 1) * d, k * (d - 1) : (k + 1) * (d - 1)] = Nb[k]
        Hn, gn = N.T @ H @ N, N.T @ g
        x = np.linalg.lstsq(Hn, gn, rcond=None)[0]
        return float(self.yy - gn @ x), (N @ x).reshape(K, d)

    def correlation(self, residual_g: np.ndarray) -> np.ndarray:
        """Per-candidate ``‖r_j‖ / scale_j`` (mm) for a gradient-like vector (M*d,), e.g.
        ``g − H F``: how strongly each candidate explains the current residual."""
        return np.linalg.norm(np.reshape(residual_g, (self.M, self.dim)), axis=1) / self.scale


class NormalSearch:
    """Exchange search over supports on a grid with purely normal forces (vectorized).

    Friction keeps tangential parts within μ ≤ 0.3 of the normal ones, and tangential
    parts are barely observable from shape, so the residual of normal forces at a
    support is the cheap, robust score to *place* contacts with (a free tangential part
    lets a wrong support fit with forces no contact can exert). Moving one force to
    every candidate at once costs one Schur complement per candidate
    (:meth:`add_profile`), so a cyclic exchange over all positions is a few
    milliseconds. Exact constrained forces come later (``fit_support``).
    """

    def __init__(self, gs: GridSystem, spacing_mm: float):
        self.gs, self.spacing = gs, float(spacing_mm)
        N = gs.normal_basis()  # (M, d, q)
        M, d, q = N.shape
        self.q = q
        self.Hn = gs.normal_gram()  # (M, q, M, q)
        self.gn = np.einsum("jaq,ja->jq", N, gs.g.reshape(M, d))  # (M, q)
        self.N = N

    def _blocks(self, idx: np.ndarray):
        q = self.q
        Hoo = self.Hn[np.ix_(idx, range(q), idx, range(q))].reshape(len(idx) * q, -1)
        return Hoo, self.gn[idx].ravel()

    def fit(self, idx: np.ndarray) -> tuple[float, np.ndarray]:
        """Residual (mm²) and normal forces (K, d) mN at candidate indices ``idx``."""
        idx = np.asarray(idx, dtype=int)
        if len(idx) == 0:
            return self.gs.yy, np.zeros((0, self.gs.dim))
        Hoo, go = self._blocks(idx)
        x = np.linalg.lstsq(Hoo, go, rcond=None)[0]
        xk = x.reshape(len(idx), self.q)
        return float(self.gs.yy - go @ x), np.einsum("kdq,kq->kd", self.N[idx], xk)

    def add_profile(self, idx: np.ndarray) -> np.ndarray:
        """Residual (M,) mm² after adding one force at each candidate to the support
        ``idx``; ``inf`` where the spacing rule forbids it."""
        gs, q = self.gs, self.q
        idx = np.asarray(idx, dtype=int)
        Hjj = self.Hn[np.arange(gs.M), :, np.arange(gs.M), :]  # (M, q, q)
        gj = self.gn
        if len(idx):
            Hoo, go = self._blocks(idx)
            Hoj = self.Hn[idx].reshape(len(idx) * q, gs.M, q)  # (Ko q, M, q)
            sol = np.linalg.lstsq(Hoo, np.concatenate(
                [go[:, None], Hoj.reshape(len(idx) * q, -1)], 1), rcond=None)[0]
            w_g, w_j = sol[:, 0], sol[:, 1:].reshape(len(idx) * q, gs.M, q)
            rss_o = gs.yy - go @ w_g
            S = Hjj - np.einsum("omq,omr->mqr", Hoj, w_j)
            r = gj - np.einsum("omq,o->mq", Hoj, w_g)
        else:
            rss_o, S, r = gs.yy, Hjj, gj
        if q == 1:
            gain = r[:, 0] ** 2 / np.maximum(S[:, 0, 0], 1e-300)
        else:
            det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
            quad = (S[:, 1, 1] * r[:, 0] ** 2 - (S[:, 0, 1] + S[:, 1, 0]) * r[:, 0] * r[:, 1]
                    + S[:, 0, 0] * r[:, 1] ** 2)
            gain = quad / np.maximum(det, 1e-300)
        out = rss_o - np.maximum(gain, 0.0)
        for j in idx:
            out[np.abs(gs.s_mm - gs.s_mm[j]) < self.spacing - 1e-9] = np.inf
        return out

    def exchange(self, idx: np.ndarray, sweeps: int = 6) -> tuple[np.ndarray, float]:
        """Cyclic exchange: move each force to its best position given the others,
        until no move lowers the residual. Returns sorted indices and the residual."""
        idx = np.array(sorted(int(i) for i in idx))
        best = self.fit(idx)[0] if len(idx) else self.gs.yy
        for _ in range(sweeps):
            moved = False
            for k in range(len(idx)):
                others = np.delete(idx, k)
                prof = self.add_profile(others)
                j = int(np.argmin(prof))
                if prof[j] < best - 1e-12 * max(best, 1.0) and j != idx[k]:
                    idx[k], best, moved = j, float(prof[j]), True
            idx.sort()
            if not moved:
                break
        return idx, best

    def refine(self, idx: np.ndarray) -> tuple[np.ndarray, float]:
        """Sub-grid positions (K,) mm by a parabola through each force's residual at its
        grid neighbours (others fixed), and the residual so predicted (mm²)."""
        gs = self.gs
        s = gs.s_mm[idx].astype(float)
        base = self.fit(idx)[0] if len(idx) else gs.yy
        gain = 0.0
        for k, j in enumerate(idx):
            if j == 0 or j == gs.M - 1:
                continue
            prof = self.add_profile(np.delete(idx, k))
            rm, r0, rp = prof[j - 1], prof[j], prof[j + 1]
            curv = rm - 2 * r0 + rp
            if not (np.isfinite(rm) and np.isfinite(rp)) or curv <= 0:
                continue
            delta = float(np.clip(0.5 * (rm - rp) / curv, -0.5, 0.5))
            h = gs.s_mm[j + 1] - gs.s_mm[j] if delta > 0 else gs.s_mm[j] - gs.s_mm[j - 1]
            s[k] += delta * h
            # The parabola's value at the clipped step, not at its vertex: the vertex
            # formula overstates the gain when the step is clipped (and overflows on
            # huge residuals).
            gain += float(0.5 * delta * (rm - rp) - 0.5 * curv * delta * delta)
        return s, base - gain
