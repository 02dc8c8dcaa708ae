"""The centerline's error model: white noise plus a correlated part along the arclength.

The error of every coordinate of every point is modelled as

    e_c(s) = w_c(s) + u_c(s),   w ~ white, variance σ_w²;
    u_c ~ a stationary Gaussian process along s, variance σ_c², correlation length ℓ,

the same, independent, in every coordinate c. Kernels (τ = |s − s'|, mm):

- ``squared_exponential``: k(τ) = σ_c² exp(−τ²/(2ℓ²)). An error convolved with a Gaussian
  of standard deviation σ_g has this kernel with ℓ = √2 σ_g.
- ``matern52``: k(τ) = σ_c² (1 + √5 τ/ℓ + 5τ²/(3ℓ²)) exp(−√5 τ/ℓ).
- ``matern32``: k(τ) = σ_c² (1 + √3 τ/ℓ) exp(−√3 τ/ℓ).

So the covariance of the stacked points (node-major, n·d rows) is
``Σ = (σ_w² I_n + σ_c² K_ℓ) ⊗ I_d``.

**Reduced rank.** ``K_ℓ`` is represented by the Hilbert-space basis of Solin & Särkkä
(2020): on [−L_e, L_e] around the wire (half its length plus :data:`MARGIN_MM`),
``k(s, s') ≈ Σ_j S(ω_j) φ_j(s) φ_j(s')`` with ``φ_j = sin(ω_j (x + L_e)) / √L_e``,
``ω_j = π j / (2 L_e)`` and S the kernel's spectral density. Only the ``m`` frequencies
where S is above 1e-6 of its peak are kept (at most :data:`MAX_RANK`). With the
eigen-decomposition of the small m×m matrix, ``K_ℓ ≈ U D² Uᵀ`` (U orthonormal, n×r), and

    Σ = σ_w² (I + ρ U D² Uᵀ) ⊗ I_d,   ρ = σ_c² / σ_w²,
    W = σ_w Σ^(−1/2) = (I − U diag(1 − (1 + ρ D²)^(−½)) Uᵀ) ⊗ I_d.

``W`` is the whitening every method applies to its data and design
(:meth:`rodforce.solver.model.rod.RodModel.with_noise`): after it the error is white with
variance σ_w², so the least squares are generalized least squares under Σ, the count
rule's likelihood ratio is the one under Σ (its penalty is computed on the whitened
columns), and the intervals use the same covariance. White noise is W = I.

**Estimation** (:func:`estimate_noise`): restricted maximum likelihood of (σ_w, ρ, ℓ) and
the kernel, the fixed effects being the anchor's nuisance columns and the columns of the
forces a first fit found (so force-free stretches keep their rest shape and the error
has no part in the forces' own columns). σ_w² is profiled out in closed form; ρ and ℓ
are searched on a grid (:data:`RHO_GRID`, :data:`LENGTH_GRID_MM`), then refined jointly
from the grid's minimum (:func:`joint_minimum`: ρ profiled out at each ℓ, a scalar search
in log ℓ). σ_c and ℓ trade along a ridge of the likelihood, so a parabola in each one at
the other's grid value stops short of the minimum (on pooled frames of a 0.1 mm, ℓ 42 mm
error it gave σ_c 0.084 and ℓ 36 mm, −2 log L 12–26 above the joint minimum at 0.100 and
42 mm). The correlated part is kept only when the REML likelihood-ratio statistic against
white noise exceeds :data:`LR_THRESHOLD`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import gammaln

from rodforce.solver.model.count_rule import SIGMA_FLOOR_MM
from rodforce.solver.problem import KERNELS, NoiseModel  # noqa: F401  (re-exported)

ESTIMATED_KERNELS = ("squared_exponential", "matern52")
"""Kernels the estimator compares (the one of the higher REML likelihood is kept)."""
MARGIN_MM = 60.0
"""Extension of the basis's domain beyond each end of the wire (mm)."""
MAX_RANK = 160
"""Most basis functions of one kernel (frequencies beyond are left to the white part)."""
SPECTRUM_CUT = 1e-4
"""Frequencies whose spectral density is below this share of its peak are dropped."""
LENGTH_GRID_MM = np.geomspace(2.0, 240.0, 14)
"""Correlation lengths ℓ (mm) the estimator tries."""
SCREEN_LENGTHS_MM = (3.0, 10.0, 30.0, 90.0)
"""Lengths (squared exponential) at which :func:`select_noise` compares fixed-effect sets
and white against correlated error; the chosen one is then estimated on the full grids."""
RHO_GRID = np.concatenate([[0.0], np.geomspace(1e-2, 1e6, 57)])
"""Ratios ρ = σ_c²/σ_w² the estimator tries (0: white)."""
LR_THRESHOLD = 11.45
"""REML likelihood ratio (2 Δ log L) above which the correlated part is kept: a 1 % test,
Bonferroni over the 14 lengths and 2 kernels, each a 50:50 mixture of χ²₀ and χ²₁ at the
boundary ρ = 0: 0.5·P(χ²₁ > u) = 0.01 / 28."""
MAX_CORRELATED_MM = 0.5
"""Largest correlated part the estimator considers (RMS per coordinate, mm): segmentation
bias and workstation splines stay well below it (0.03–0.3 mm); above it a smooth "error"
of long correlation length would be the bending of the forces themselves (unbounded, the
estimate took 1.5–17 mm on white-noise frames and left their forces out)."""
FLOOR_MM = SIGMA_FLOOR_MM
"""The white part's floor (mm): the count rule's resolution floor."""


def spectral_density(kernel: str, omega: np.ndarray, ell: float) -> np.ndarray:
    """S(ω) (mm) of the unit-variance kernel, ``k(τ) = (1/2π) ∫ S(ω) e^{iωτ} dω``."""
    omega = np.asarray(omega, dtype=float)
    if kernel == "squared_exponential":
        return np.sqrt(2 * np.pi) * ell * np.exp(-0.5 * (omega * ell) ** 2)
    nu = {"matern52": 2.5, "matern32": 1.5}[kernel]
    lam2 = 2 * nu / ell**2
    log_c = (np.log(2) + 0.5 * np.log(np.pi) + gammaln(nu + 0.5) - gammaln(nu)
             + nu * np.log(lam2))
    return np.exp(log_c - (nu + 0.5) * np.log(lam2 + omega**2))


class SineBasis:
    """The Hilbert-space sine basis on nodes ``s_mm`` (n,) and its Gram, shared by every
    kernel and length of one frame (see the module docstring)."""

    def __init__(self, s_mm: np.ndarray, max_rank: int = MAX_RANK):
        s = np.asarray(s_mm, dtype=float)
        self.half = 0.5 * (s[-1] - s[0]) + MARGIN_MM  # L_e
        x = s - 0.5 * (s[0] + s[-1]) + self.half
        self.omega = np.pi * np.arange(1, max_rank + 1) / (2 * self.half)
        self.phi = np.sin(np.outer(x, self.omega)) / np.sqrt(self.half)  # (n, m)
        self.gram = self.phi.T @ self.phi
        self._factors: dict = {}
        self._last: tuple | None = None  # the latest factor not cached: (key, factor)

    def rank(self, kernel: str, ell: float) -> int:
        """Frequencies kept for ``kernel`` at ``ell``: S above :data:`SPECTRUM_CUT` of S(0)."""
        S = spectral_density(kernel, self.omega, ell)
        keep = np.flatnonzero(S > SPECTRUM_CUT * spectral_density(kernel, np.zeros(1), ell)[0])
        return int(max(keep[-1] + 1 if len(keep) else 1, 2))

    def factor(self, kernel: str, ell: float, cache: bool = True
               ) -> tuple[np.ndarray, np.ndarray]:
        """``(C, D²)`` with ``K_ℓ ≈ (Φ C)(D²)(Φ C)ᵀ`` and ``Φ C`` orthonormal: C (m, r)
        maps the basis to the kernel's orthonormal eigenvectors, D² (r,) their variances.
        Cached per (kernel, ℓ) unless ``cache`` is false (a continuous search's lengths:
        then only the latest is kept, for the next call at the same length)."""
        key = (kernel, float(ell))
        if key in self._factors:
            return self._factors[key]
        if not cache:
            if self._last is None or self._last[0] != key:
                self._last = (key, self._factor(kernel, float(ell)))
            return self._last[1]
        self._factors[key] = self._factor(kernel, float(ell))
        return self._factors[key]

    def _factor(self, kernel: str, ell: float) -> tuple[np.ndarray, np.ndarray]:
        m = self.rank(kernel, ell)
        root = np.sqrt(spectral_density(kernel, self.omega[:m], ell))
        G = root[:, None] * self.gram[:m, :m] * root[None, :]
        d2, V = np.linalg.eigh(0.5 * (G + G.T))
        keep = d2 > 1e-10 * d2.max()
        d2, V = d2[keep], V[:, keep]
        return root[:, None] * V / np.sqrt(d2)[None, :], d2


@dataclass
class Whitening:
    """``W = σ_w Σ^(−½)`` on node-major rows (n·d, ...): ``M − U (w ⊙ (Uᵀ M))`` per
    coordinate, U (n, r) orthonormal, w = 1 − (1 + ρ D²)^(−½)."""

    U: np.ndarray
    w: np.ndarray
    dim: int

    def apply(self, M: np.ndarray) -> np.ndarray:
        M = np.asarray(M, dtype=float)
        n = self.U.shape[0]
        shape = M.shape
        X = M.reshape(n, -1)  # rows are (node, coordinate): node i holds d·cols numbers
        out = X - self.U @ (self.w[:, None] * (self.U.T @ X))
        return out.reshape(shape)


def whitening(noise: NoiseModel, s_mm: np.ndarray, dim: int,
              basis: SineBasis | None = None) -> Whitening | None:
    """The whitening of ``noise`` on nodes ``s_mm``, or None for white noise."""
    if not noise.correlated:
        return None
    basis = basis or SineBasis(s_mm)
    rho = (noise.correlated_mm / max(noise.white_mm, FLOOR_MM)) ** 2
    return Whitening(*_root(basis, noise.kernel, float(noise.correlation_length_mm), rho), dim)


@dataclass
class Moments:
    """What REML needs of one frame's data R (n, d) and fixed effects X (n, d, p):
    their projections on the sine basis and their own products."""

    PhiR: np.ndarray  # (m, d)
    PhiX: np.ndarray  # (m, d, p)
    XX: np.ndarray
    Xr: np.ndarray
    rr: float
    n: int
    d: int
    p: int

    @classmethod
    def of(cls, basis: SineBasis, R: np.ndarray, X: np.ndarray) -> Moments:
        """Of data R (n, d) and fixed effects X (n*d, p) on node-major rows, X's columns
        scaled to unit norm (the likelihood does not depend on their scale)."""
        n, d = R.shape
        X = X / np.maximum(np.linalg.norm(X, axis=0), 1e-300)[None, :]
        p = X.shape[1]
        return cls(basis.phi.T @ R,
                   (basis.phi.T @ X.reshape(n, d * p)).reshape(-1, d, p),
                   X.T @ X, X.T @ R.reshape(-1), float(np.sum(R * R)), n, d, p)


def profiles(basis: SineBasis, kernel: str, ell: float, mo: Moments,
              rho: np.ndarray, cache: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """−2 log L (σ_w² profiled) for each ρ (k,) at one kernel and length: restricted
    (REML, to estimate ρ and ℓ) and full (ML, to compare fixed effects). ``cache``: keep
    the basis's factor at ``ell`` (:meth:`SineBasis.factor`)."""
    n, d, p = mo.n, mo.d, mo.p
    C, d2 = basis.factor(kernel, ell, cache)
    m = C.shape[0]
    Ur = C.T @ mo.PhiR[:m]  # (r, d)
    UX = np.einsum("mr,mdp->rdp", C, mo.PhiX[:m], optimize=True)
    w = rho[:, None] * d2[None, :] / (1.0 + rho[:, None] * d2[None, :])  # (k, r)
    q = mo.rr - np.einsum("kr,rd->k", w, Ur**2)
    logdet_s = d * np.log1p(rho[:, None] * d2[None, :]).sum(1)
    if p:
        A = mo.XX[None] - np.einsum("rdp,kr,rdq->kpq", UX, w, UX, optimize=True)
        b = mo.Xr[None] - np.einsum("rdp,kr,rd->kp", UX, w, Ur, optimize=True)
        sol = np.linalg.solve(A, b[..., None])[..., 0]
        q = q - np.einsum("kp,kp->k", b, sol)
        logdet_x = np.linalg.slogdet(A)[1]
    else:
        logdet_x = np.zeros(len(rho))
    quad = np.maximum(q, 1e-300)
    N, Nt = n * d - p, n * d
    # σ_w² profiled, but not below the resolution floor: a centerline with no white part
    # (a spline's output) would otherwise drive σ_w to 0 and ρ to the grid's end.
    s2r = np.maximum(quad / N, FLOOR_MM**2)
    s2m = np.maximum(quad / Nt, FLOOR_MM**2)
    reml = N * np.log(s2r) + logdet_s + logdet_x + quad / s2r
    ml = Nt * np.log(s2m) + logdet_s + quad / s2m
    # σ_c = √(ρ σ̂_w²) above MAX_CORRELATED_MM is not a centerline's error but bending
    # the GP would take from the forces.
    beyond = rho * s2r > MAX_CORRELATED_MM**2
    reml[beyond] = np.inf
    ml[beyond] = np.inf
    return reml, ml


@dataclass
class Choice:
    """The error model chosen by :func:`select_noise`: which fixed-effect set, the
    model, and the penalized ML criterion of every set (white, correlated)."""

    index: int
    noise: NoiseModel
    scores: list[tuple[float, float]]


def fixed_ml(basis: SineBasis, kernel: str, ell: float, mo: Moments, rho: float) -> float:
    """−2 log L (ML, σ_w² profiled) at one (kernel, ℓ, ρ)."""
    return float(profiles(basis, kernel, ell, mo, np.array([rho]))[1][0])


def profile_grid(basis: SineBasis, kernel: str, mo: Moments,
                 lengths: np.ndarray | tuple = LENGTH_GRID_MM, restricted: bool = True
                 ) -> np.ndarray:
    """−2 log L (lengths, ρ of :data:`RHO_GRID`), restricted (REML) or full (ML)."""
    k = 0 if restricted else 1
    return np.array([profiles(basis, kernel, ell, mo, RHO_GRID)[k] for ell in lengths])


def grid_minimum(vals: np.ndarray) -> tuple[float, int, int, float, float]:
    """The correlated minimum (ρ > 0) of a (:data:`LENGTH_GRID_MM`, :data:`RHO_GRID`)
    table: ``(value, i, j, ℓ, ρ)``, j indexing the full ρ grid, ℓ and ρ refined by
    parabolas in their logarithms."""
    i, j = np.unravel_index(np.argmin(vals[:, 1:]), vals[:, 1:].shape)
    i, j = int(i), int(j) + 1
    return (float(vals[i, j]), i, j, parabola_log(LENGTH_GRID_MM, vals[:, j], i),
            parabola_log(RHO_GRID[1:], vals[i, 1:], j - 1))


def reml_at(basis: SineBasis, kernel: str, mo: Moments, ell: float, rho):
    """−2 log L_R (σ_w² profiled) at one (kernel, ℓ) for ``rho`` (a float, or an array
    of ratios, all at the cost of one); the factor at ``ell`` not cached."""
    vals = profiles(basis, kernel, ell, mo, np.atleast_1d(np.asarray(rho, float)),
                    cache=False)[0]
    return vals if np.ndim(rho) else float(vals[0])


FINE_RHO = 33
"""Ratios tried between the two coarse neighbours of a length's best ρ (1 % apart)."""


def joint_minimum(objective: Callable[[float, np.ndarray], np.ndarray], vals: np.ndarray
                  ) -> tuple[float, float, float]:
    """The correlated minimum of −2 log L_R over (ℓ, ρ), from the minimum of its
    (:data:`LENGTH_GRID_MM`, :data:`RHO_GRID`) table ``vals``: ρ profiled out at each ℓ
    (``objective(ℓ, ratios)``, every ratio at the cost of one: the kernel's factor at ℓ
    is the expensive part), then a bounded scalar search in log ℓ between the grid
    minimum's neighbours (moved a cell outwards while the optimum sits on an end).
    Returns ``(value, ℓ, ρ)``; the grid's point when the search does not go below it.

    σ_c and ℓ trade along a ridge of the likelihood, so ρ must follow ℓ: refined one
    at a time, each at the other's grid value, the two stop short of the minimum."""
    value, i, j, _, _ = grid_minimum(vals)
    grid_point = (value, float(LENGTH_GRID_MM[i]), float(RHO_GRID[j]))
    if not np.isfinite(value):
        return grid_point
    coarse = RHO_GRID[1:]
    best: dict[float, tuple[float, float]] = {}

    def profile(log_ell: float) -> float:
        ell = float(np.exp(log_ell))
        v = np.asarray(objective(ell, coarse), float)
        k = int(np.argmin(v))
        fine = np.geomspace(coarse[max(k - 1, 0)], coarse[min(k + 1, len(coarse) - 1)],
                            FINE_RHO)
        vf = np.asarray(objective(ell, fine), float)
        m = int(np.argmin(vf))
        best[log_ell] = (float(vf[m]), float(fine[m]))
        return float(vf[m]) if np.isfinite(vf[m]) else 1e300

    logs = np.log(LENGTH_GRID_MM)
    lo, hi = max(i - 1, 0), min(i + 1, len(logs) - 1)
    for _ in range(len(logs)):
        res = minimize_scalar(profile, bounds=(logs[lo], logs[hi]), method="bounded",
                              options={"xatol": 2e-3})
        at_lo = res.x - logs[lo] < 5e-3 and lo > 0
        at_hi = logs[hi] - res.x < 5e-3 and hi < len(logs) - 1
        if not (at_lo or at_hi):
            break
        lo, hi = (lo - 1, lo + 1) if at_lo else (hi - 1, hi + 1)
    if res.x not in best:
        profile(res.x)
    found, rho = best[res.x]
    if not found < value:
        return grid_point
    return found, float(np.exp(res.x)), rho


def subsets(k: int) -> list[tuple[int, ...]]:
    """Every subset of ``k`` forces, smallest first."""
    return [c for m in range(k + 1) for c in itertools.combinations(range(k), m)]


def select_noise(R: np.ndarray, sets: list[tuple[int, ...]], A: np.ndarray, N: np.ndarray,
                 s_mm: np.ndarray, tau: float, basis: SineBasis | None = None
                 ) -> tuple[Choice, SineBasis]:
    """Choose which forces are real and the error model together, by the count rule under
    the correlated model; then estimate the model's parameters by REML.

    For each count K, the subset of K forces of the least −2 log L under correlated error
    (squared exponential at :data:`SCREEN_LENGTHS_MM`, ρ on :data:`RHO_GRID`) is kept with
    its parameters θ_K. The count is the smallest K at which no other force lowers
    −2 log L by more than ``tau`` *at fixed θ_K* (the count rule's test under that error
    model). Comparing likelihoods across error models instead would not do: under white
    noise a search's extra forces soak up a smooth error, and the white likelihood of the
    full set wins whenever they do. On the chosen set, correlated error is kept when it
    beats white noise by :data:`LR_THRESHOLD`.

    Parameters
    ----------
    R : ndarray, shape (n, d)
        Measured points minus the force-independent offset (mm).
    sets : list of tuple of int
        Candidate subsets of the forces (indices into the force blocks of ``A``).
    A : ndarray, shape (n*d, K*d)
        Design of the forces found, node-major rows.
    N : ndarray, shape (n*d, q)
        The anchor's nuisance columns (always fixed effects).
    s_mm : ndarray, shape (n,)
        Node arclengths (mm).
    tau : float
        The count rule's penalty (−2 log L units).
    """
    basis = basis or SineBasis(s_mm)
    return choose_set(FixedEffects(R, A, N, basis), sets, tau), basis


def choose_set(effects: FixedEffects, sets: list[tuple[int, ...]], tau: float) -> Choice:
    """:func:`select_noise` on fixed effects whose moments may already be cached."""
    basis, R = effects.basis, effects.R
    screen = {keep: effects.screen(keep) for keep in sets}
    chosen = max(sets, key=len)
    for K in sorted({len(k) for k in sets}):
        best = min((k for k in sets if len(k) == K), key=lambda k: screen[k][:, 1:].min())
        _, _, _, ell, rho = grid_minimum(profile_grid(basis, "squared_exponential",
                                                      effects.moments(best)))
        here = fixed_ml(basis, "squared_exponential", ell, effects.moments(best), rho)
        gains = [here - fixed_ml(basis, "squared_exponential", ell, effects.moments(k), rho)
                 for k in sets if len(k) == K + 1 and set(best) <= set(k)]
        if not gains or max(gains) <= tau:
            chosen = best
            break
    scores = [(float(screen[k][0, 0]), float(screen[k][:, 1:].min())) for k in sets]
    return Choice(sets.index(chosen), _decide(basis, effects.moments(chosen), R,
                                              effects.design(chosen), screen[chosen]),
                  scores)


class FixedEffects:
    """A frame's data and the fixed-effect sets made of some of its forces' columns and
    its nuisance columns, with their REML moments cached per set."""

    def __init__(self, R: np.ndarray, A: np.ndarray, N: np.ndarray, basis: SineBasis):
        self.R, self.A, self.N, self.basis = R, A, N, basis
        self._cache: dict[tuple[int, ...], tuple[Moments, np.ndarray]] = {}

    def _get(self, keep: tuple[int, ...]) -> tuple[Moments, np.ndarray]:
        if keep not in self._cache:
            d = self.R.shape[1]
            X = np.concatenate([self.A[:, [k * d + c for k in keep for c in range(d)]],
                                self.N], 1)
            self._cache[keep] = (Moments.of(self.basis, self.R, X), X)
        return self._cache[keep]

    def moments(self, keep: tuple[int, ...]) -> Moments:
        return self._get(keep)[0]

    def design(self, keep: tuple[int, ...]) -> np.ndarray:
        """X (n*d, p): the columns of the forces ``keep`` and the nuisance columns."""
        return self._get(keep)[1]

    def screen(self, keep: tuple[int, ...]) -> np.ndarray:
        """ML of the squared exponential at :data:`SCREEN_LENGTHS_MM` (lengths, ρ)."""
        return profile_grid(self.basis, "squared_exponential", self.moments(keep),
                            SCREEN_LENGTHS_MM, restricted=False)


def _decide(basis: SineBasis, mo: Moments, R: np.ndarray, X: np.ndarray,
            screen: np.ndarray) -> NoiseModel:
    """White noise unless the correlated screen beats it by :data:`LR_THRESHOLD`, else
    the REML fit."""
    stat = float(screen[0, 0] - screen[:, 1:].min())
    if stat <= LR_THRESHOLD:
        return NoiseModel("white", profiled_sigma(basis, None, 0.0, R, X, 0.0),
                          lr_statistic=max(stat, 0.0))
    return _reml_fit(basis, mo, R, X)


def _reml_fit(basis: SineBasis, mo: Moments, R: np.ndarray, X: np.ndarray) -> NoiseModel:
    """REML of (kernel, ℓ, ρ, σ_w): each kernel's grid minimum refined jointly in
    (log ℓ, log ρ) (:func:`joint_minimum`), the kernel of the lower one kept."""
    tables = {k: profile_grid(basis, k, mo) for k in ESTIMATED_KERNELS}
    fits = {k: joint_minimum(lambda ell, rhos, k=k: reml_at(basis, k, mo, ell, rhos), v)
            for k, v in tables.items()}
    kernel = min(fits, key=lambda k: fits[k][0])
    value, ell, rho = fits[kernel]
    white = tables[ESTIMATED_KERNELS[0]][0, 0]
    sw = profiled_sigma(basis, kernel, ell, R, X, rho)
    return NoiseModel(kernel, sw, sw * float(np.sqrt(rho)), ell, "estimated",
                      float(white - value))


def estimate_noise(R: np.ndarray, X: np.ndarray, s_mm: np.ndarray,
                   basis: SineBasis | None = None) -> tuple[NoiseModel, SineBasis]:
    """The error model with the fixed effects ``X`` (n*d, p) all taken as given: white
    unless correlated error beats it by :data:`LR_THRESHOLD`, then REML."""
    basis = basis or SineBasis(s_mm)
    mo = Moments.of(basis, R, X)
    screen = profile_grid(basis, "squared_exponential", mo, SCREEN_LENGTHS_MM,
                          restricted=False)
    return _decide(basis, mo, R, X, screen), basis


def parabola_log(grid: np.ndarray, vals: np.ndarray, i: int) -> float:
    """The minimum of a parabola through three neighbouring values, in log grid."""
    if i == 0 or i == len(grid) - 1:
        return float(grid[i])
    x = np.log(grid[i - 1: i + 2])
    y = vals[i - 1: i + 2]
    if not np.all(np.isfinite(y)):
        return float(grid[i])
    den = (x[0] - x[1]) * (x[0] - x[2]) * (x[1] - x[2])
    a = (x[2] * (y[1] - y[0]) + x[1] * (y[0] - y[2]) + x[0] * (y[2] - y[1])) / den
    b = (x[2] ** 2 * (y[0] - y[1]) + x[1] ** 2 * (y[2] - y[0]) + x[0] ** 2 * (y[1] - y[2])) / den
    if a <= 0:
        return float(grid[i])
    return float(np.exp(np.clip(-b / (2 * a), x[0], x[2])))


def profiled_sigma(basis: SineBasis, kernel: str | None, ell: float, R: np.ndarray,
                    X: np.ndarray, rho: float) -> float:
    """σ̂_w (mm) at (kernel, ℓ, ρ): the REML scale ``quad / (n·d − p)``, at least
    :data:`FLOOR_MM` (white: kernel None)."""
    n, d = R.shape
    p = X.shape[1]
    Wr, WX = R.reshape(-1), X
    if kernel is not None and rho > 0:
        wh = Whitening(*_root(basis, kernel, ell, rho), d)
        Wr, WX = wh.apply(R).reshape(-1), wh.apply(X)
    coef, *_ = np.linalg.lstsq(WX, Wr, rcond=None)
    e = Wr - WX @ coef
    return float(max(np.sqrt(max(e @ e / max(n * d - p, 1), 0.0)), FLOOR_MM))


def _root(basis: SineBasis, kernel: str, ell: float, rho: float):
    C, d2 = basis.factor(kernel, ell)
    return basis.phi[:, : C.shape[0]] @ C, 1.0 - 1.0 / np.sqrt(1.0 + rho * d2)
