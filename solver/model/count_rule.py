"""How many forces: the statistical rule every search method shares.

Adding a force is a test of "one more contact" against "noise alone", where the new
contact's position is a parameter that exists only under the alternative. The
statistic is the largest residual drop over all positions,

    T = max_s ‖U(s)ᵀ e‖² / σ²,   U(s): orthonormal (data metric) basis of the q free
                                     force components at s (q = d − 1 normal ones),

and under noise alone each ``‖U(s)ᵀ e‖²/σ²`` is χ²_q. Neighbouring positions have
nearly the same columns, so the M grid candidates are far from M independent tests:
the Bonferroni threshold ``χ²_q isf(α/M)`` is valid but about twice too strict
(measured on 60 one-force planar frames at 0.1 mm: the largest spurious drop was
8.0 σ², the Bonferroni threshold 16.4 σ²). The sharper valid threshold is the
Rice / Davies upcrossing bound for a smooth χ²_q process (Davies 1977, 1987):

    P(T > u) ≤ P(χ²_q > u) + √(2/π) Λ u^((q−1)/2) e^(−u/2) 2^(−q/2) / Γ(q/2),

where Λ = ∫ ‖(I − U Uᵀ) U'‖_rms ds is the length of the path U(s) sweeps (the root
mean square of its principal-angle speeds, which bounds E|d√S/ds| from above by
Jensen). It is computed here from the reduced Gram matrix of the grid: consecutive
candidates' principal angles, summed. The grid is a sampling of the continuous
path, so the grid's maximum is bounded by the same formula. The penalty τ is the
smaller of the two thresholds (both are valid bounds, so their minimum is).

**Correlated noise.** For noise of covariance Σ the drop of a unit column u has the
mean ``uᵀ Σ u``, not the pointwise variance: it is the noise *at the scale of the
columns* that counts. The columns are smooth (double integrals of ramps), so a smooth
error (segmentation bias along the wire, linearization error) reaches them almost
whole, while the model-free estimate (4th differences) does not see it at all: on the
``corr0.1`` benchmark tier (0.1 mm, wavelengths 20–100 mm) global and convex returned
too many forces on every one- and two-force frame. :func:`smooth_noise_variance`
estimates the variance at the columns' scale from a fitted model's residual: the
Bartlett long-run variance of its part normal to the wire, calibrated so that white
noise gives σ² in expectation, as a one-sided 99 % lower confidence bound (white
noise raises the rule's σ² in 1 % of frames). The largest model's residual is the
wrong one to measure it on: its extra forces absorbed the smooth error they fitted
(on the planar ``corr0.1`` frames its estimate was a median 1.9 and up to 10 times
below the same estimate on the true error, while the true count's residual matched it,
median ratio 1.02; with it 15 of 40 frames got the count right, with the rule below
24). So :func:`select_count` measures the noise of each test on the residual of the
smaller count, the test's null hypothesis, and moves up in count while the test
rejects.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.fft import irfft, next_fast_len, rfft
from scipy.optimize import brentq
from scipy.special import chdtrc, chdtri, gammaln
from scipy.stats import chi2

FALSE_ALARM = 0.01
"""Probability that noise alone adds a force anywhere in the search range."""

SIGMA_FLOOR_MM = 0.01
# Resolution floor of the noise used by the count rule (mm). No imaging chain resolves
# a centerline better than ~1/25 of a 0.25 mm pixel, and the linear model itself is
# only that exact; below it, fitting model error with extra forces would look
# "significant" (on noise-free simulated frames the search methods then picked too
# many forces in 96-100 % of frames).


COUNT_RULE_TEXT = (
    "min_K rss_K / sigma^2 + tau K; tau: 1 % false-alarm threshold of the largest "
    "chi2_q drop over the search range (Rice/Davies bound on the grid's column path, "
    "or Bonferroni over the M candidates if smaller); sigma^2 also at least the noise "
    "at the columns' scale in the residual of the count being tested (99 % lower "
    "bound of its long-run variance), increasing the count while the test rejects"
)


def path_length(Hn: np.ndarray) -> float:
    """Λ (rad): length of the path of the q-dimensional column space along the grid.

    Parameters
    ----------
    Hn : ndarray, shape (M, q, M, q)
        Reduced Gram matrix of the free components (mm²/mN²), e.g. the normal parts:
        ``Hn[j, a, k, b] = (A N)_{j,a} · (A N)_{k,b}``.
    """
    M, q = Hn.shape[0], Hn.shape[1]
    if M < 2:
        return 0.0
    j = np.arange(M)
    diag = Hn[j, :, j, :]  # (M, q, q)
    off = Hn[j[:-1], :, j[1:], :]  # (M-1, q, q)
    scale = np.sqrt(np.maximum(np.einsum("mqq->m", diag) / q, 1e-300))
    diag = diag / (scale[:, None, None] ** 2)
    off = off / (scale[:-1, None, None] * scale[1:, None, None])
    # Whiten each block: U_j = a_j L_j^-T, so U_jᵀ U_{j+1} = L_j^-1 off L_{j+1}^-T.
    eye = np.eye(q)
    L = np.linalg.cholesky(diag + 1e-12 * eye)
    Li = np.linalg.inv(L)
    C = Li[:-1] @ off @ np.swapaxes(Li[1:], 1, 2)
    cosines = np.clip(np.linalg.svd(C, compute_uv=False), 0.0, 1.0)
    angles = np.arccos(cosines)  # principal angles (M-1, q)
    return float(np.sum(np.sqrt(np.mean(angles**2, axis=1))))


def rice_tail(u: float, dof: int, length: float) -> float:
    """Upper bound on P(max over the path of a χ²_dof process > u), see module doc."""
    q = dof
    log_term = (
        0.5 * np.log(2.0 / np.pi) + np.log(max(length, 1e-300)) + 0.5 * (q - 1) * np.log(u)
        - 0.5 * u - 0.5 * q * np.log(2.0) - gammaln(0.5 * q)
    )
    return float(chdtrc(q, u) + np.exp(log_term))  # chdtrc: χ² survival, ~50x chi2.sf


def count_penalty(
    n_candidates: int, dof: int, false_alarm: float = FALSE_ALARM,
    path_length_rad: float | None = None,
) -> float:
    """Residual drop (in units of σ²) a new force must beat.

    The smaller of the Bonferroni threshold (the ``1 − α/M`` quantile of χ²_dof over
    the M candidates) and, when ``path_length_rad`` is given, the Rice/Davies
    threshold for the whole continuous range (:func:`rice_tail`).
    """
    bonferroni = float(chi2.isf(false_alarm / max(n_candidates, 1), dof))
    if path_length_rad is None or not np.isfinite(path_length_rad):
        return bonferroni
    lo = float(chi2.isf(false_alarm, dof))  # no threshold for one position is lower
    if rice_tail(bonferroni, dof, path_length_rad) > false_alarm:
        return bonferroni
    if rice_tail(lo, dof, path_length_rad) <= false_alarm:
        return lo  # a path of (nearly) zero length: one position, one test
    return float(brentq(lambda u: rice_tail(u, dof, path_length_rad) - false_alarm,
                        lo, bonferroni, xtol=1e-5))


def count_noise_variance(
    rss: dict[int, float], sigma_mm: float, n_rows: int, dof: int
) -> float:
    """σ² of the count rule (mm²): the larger of the model-free noise estimate, the
    residual variance of the largest model, and the resolution floor."""
    k_top = max(rss)
    s2_fit = rss[k_top] / max(n_rows - k_top * (dof + 1), 1)
    return max(sigma_mm**2, s2_fit, SIGMA_FLOOR_MM**2)


def select_count(
    rss: dict[int, float], sigma_mm: float, n_rows: int, n_candidates: int, dof: int,
    false_alarm: float = FALSE_ALARM, path_length_rad: float | None = None,
    tau: float | None = None, smooth_s2: Mapping[int, float] | None = None,
) -> int:
    """Number of forces: minimize ``rss_K / σ² + τ K`` with τ = :func:`count_penalty`.

    Each added force is a test: does it lower the residual by more than noise alone
    would at its best position, with false-alarm probability ``false_alarm``?
    ``dof`` is the number of force components the residuals were fitted with per
    force. σ² is the larger of the model-free noise estimate and the residual
    variance of the largest model (so model misfit does not turn into forces), and
    never below :data:`SIGMA_FLOOR_MM`.

    With ``smooth_s2`` the noise of each test is also at least the noise at the
    columns' scale in the residual of the smaller count (the test's null hypothesis):
    from the smallest count K, σ²_K = max(σ², smooth_s2[K]) picks the best count
    K' ≥ K; the count moves to K' and is tested again until it stays. A count absent
    from ``smooth_s2`` uses σ² alone, and without ``smooth_s2`` the rule is the single
    minimization above.

    Parameters
    ----------
    rss : {K: residual sum of squares (mm²) of the best support with K forces}
    tau : float, optional
        The penalty, when the caller has it already (then ``n_candidates``,
        ``false_alarm`` and ``path_length_rad`` are not used).
    smooth_s2 : {K: mm²}, optional
        :func:`smooth_noise_variance` of each count's fitted residual
        (:func:`smooth_noise_by_count`).
    """
    ks = sorted(rss)
    s2 = count_noise_variance(rss, sigma_mm, n_rows, dof)
    if tau is None:
        tau = count_penalty(n_candidates, dof, false_alarm, path_length_rad)
    K = ks[0] if smooth_s2 else min(ks, key=lambda k: rss[k] / s2 + tau * k)
    while smooth_s2:
        # A larger σ² can only make a count stay: estimate the smooth noise only when
        # the plain σ² would move up (most frames never need it; ~1 ms each).
        if min((k for k in ks if k >= K), key=lambda k: rss[k] / s2 + tau * k) == K:
            break
        s2_k = max(s2, smooth_s2[K] if K in smooth_s2 else 0.0)
        nxt = min((k for k in ks if k >= K), key=lambda k: rss[k] / s2_k + tau * k)
        if nxt == K:
            break
        K = nxt
    return K


# -- the noise at the columns' scale ----------------------------------------------------
def _normal_part(x: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Part of per-node vectors x (n, d, ...) normal to the unit tangents (n, d)."""
    t = tangents.reshape(tangents.shape + (1,) * (x.ndim - 2))
    return x - t * np.sum(x * t, axis=1, keepdims=True)


def _lag_products(x: np.ndarray) -> np.ndarray:
    """``c[h] = Σ_i x_i · x_{i+h}`` (h = 0..n−1), summed over the trailing axes of x (n, ...)."""
    n = x.shape[0]
    L = next_fast_len(2 * n, real=True)  # any L ≥ 2n − 1 avoids wrap-around
    f = rfft(x.reshape(n, -1), L, axis=0)
    return irfft(np.sum(np.abs(f) ** 2, axis=1), L)[:n]


def _lag_window_apply(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``W x`` along axis 0 for the symmetric Toeplitz W with first row w (b+1,), x (n, ...)."""
    n, b = x.shape[0], len(w) - 1
    L = next_fast_len(2 * n, real=True)
    ker = np.zeros(L)
    ker[: b + 1] = w
    if b:
        ker[-b:] = w[:0:-1]
    f = rfft(x.reshape(n, -1), L, axis=0) * rfft(ker)[:, None]
    return irfft(f, L, axis=0)[:n].reshape(x.shape)


def smooth_noise_variance(
    residual: np.ndarray, basis: np.ndarray, tangents: np.ndarray, tau: float,
    false_alarm: float = FALSE_ALARM,
) -> float:
    """Noise variance at the force columns' scale (mm²) from a fitted model's residual.

    The statistic is the Bartlett lag-window form ``X = r_⊥ᵀ W r_⊥`` of the residual's
    part normal to the wire (``W_ij = 1 − |i − j|/(b + 1)`` for ``|i − j| ≤ b``, per
    coordinate), i.e. its long-run variance. Under white noise of variance σ² and
    ``r = P⊥ e`` (P⊥ removing ``basis``), ``E X = σ² E1`` and ``Var X = 2 σ⁴ E2`` with
    ``E1 = tr(P⊥ Π W Π P⊥)``, ``E2 = tr((P⊥ Π W Π P⊥)²)`` (Π: normal projector), so
    ``X / E1`` is σ² in expectation even though the fit removed the smoothest
    directions; for correlated noise it is the variance the columns see. Returned is
    the one-sided ``1 − false_alarm`` lower confidence bound ``X/E1 · ν/χ²_ν(α)``, with
    Satterthwaite's ``ν = E1²/E2`` and χ²_ν(α) the upper α quantile: on white noise it
    exceeds σ² with probability α.

    The lag b is the largest with ``(b + 1) τ ≤ E1`` (22–31 samples at 532 nodes in 2D).
    A force the fit left out, with drop S, adds at most ``λ_max(W) S/E1 ≤ (b + 1) S/E1
    ≤ S/τ`` to ``X/E1``: one exactly at the threshold (S = τσ²) at most doubles the
    estimate, which the confidence bound (÷ 1.7–1.9 at ν ≈ 25–30) takes most of back,
    and a single strong one cannot hide itself (S/σ² tends to τ χ²_ν(α)/ν > τ; several
    missing forces share that margin). A wider window sees more of a smooth error's
    variance: with ``(b + 1) 2τ ≤ E1`` (half the lag) 19 instead of 24 of the 40 planar
    ``corr0.1`` frames got the count right with ``global``, 25 instead of 32 of the
    mixed white + smooth ones.

    Parameters
    ----------
    residual : ndarray, shape (n, d)
        Residual (mm) of a least-squares fit, orthogonal to ``basis``.
    basis : ndarray, shape (n*d, p)
        Orthonormal basis of everything the fit removed (nuisance and force columns).
    tangents : ndarray, shape (n, d)
        Unit tangents of the shape the fit was made on.
    tau : float
        The count penalty (σ² units): sets the lag, see above.
    false_alarm : float
        α of the lower confidence bound.
    """
    n, d = tangents.shape
    rn = _normal_part(np.asarray(residual, float).reshape(n, d), tangents)
    Qn = _normal_part(np.asarray(basis, float).reshape(n, d, -1), tangents)
    n_normal = n * (d - 1)  # tr Π
    c_q = _lag_products(Qn)
    # E1(b) = tr Π − tr(Qᵀ Π W Π Q) for every lag at once, b + 1 ≤ tr Π / τ.
    h = np.arange(min(int(n_normal / max(tau, 1e-9)), n))
    cs1, csh = np.cumsum(c_q[: len(h)]), np.cumsum(h * c_q[: len(h)])
    e1 = n_normal - (2.0 * ((cs1 - c_q[0]) - (csh / (h + 1))) + c_q[0])
    ok = np.flatnonzero((h + 1) * tau <= e1)
    b = int(ok[-1]) if len(ok) else 0
    w = 1.0 - np.arange(b + 1) / (b + 1)
    E1 = float(e1[b]) if len(e1) else float(n_normal - c_q[0])
    if E1 <= 0:
        return 0.0
    c_r = _lag_products(rn)
    X = float(c_r[0] + 2.0 * np.sum(w[1:] * c_r[1 : b + 1]))
    # tr((Π W Π)²) = Σ_ij w_ij² tr(Π_i Π_j), tr(Π_i Π_j) = d − 2 + (t_i · t_j)².
    lags = np.arange(b + 1)
    tt = (n - lags) * (d - 2) + _lag_products(np.einsum("ia,ib->iab", tangents, tangents))[lags]
    trw2 = float(tt[0] + 2.0 * np.sum(w[1:] ** 2 * tt[1:]))
    V = _normal_part(_lag_window_apply(Qn, w), tangents).reshape(n * d, -1)  # Π W Π Q
    Q = np.asarray(basis, float)
    E2 = trw2 - 2.0 * float(np.sum(V * V)) + float(np.sum((Q.T @ V) ** 2))
    nu = E1**2 / max(E2, 1e-300)
    return X / E1 * nu / float(chdtri(nu, false_alarm))


def support_noise_variance(model, lin, s_mm: np.ndarray, tau: float) -> float:
    """:func:`smooth_noise_variance` (mm²) of the unconstrained least-squares fit with
    forces at ``s_mm`` (K,) on linearization ``lin`` of ``model`` (a
    :class:`rodforce.solver.model.rod.RodModel`), the anchor nuisance projected out as in every fit.

    Unconstrained, so that the residual is an exact projection (what the calibration
    needs); friction changes its level, not how smooth it is.
    """
    s = np.asarray(s_mm, dtype=float)
    cols = [model.Q]
    if len(s):
        cols.append(model.project(model.design(lin, s)))
    U, sv, _ = np.linalg.svd(np.hstack(cols), full_matrices=False)
    Q = U[:, sv > 1e-10 * sv[0]]
    yr = model.project(model.y - model.offset(lin))
    r = yr - Q @ (Q.T @ yr)
    return smooth_noise_variance(r.reshape(model.n, model.dim), Q, lin.tangents, tau)


class SmoothNoiseByCount(Mapping):
    """``{K: support_noise_variance}`` (mm²), computed on first access.

    :func:`select_count` steps up from the smallest count and reads only the counts it
    visits (a two-force frame never needs the three-force residual's estimate, ~1 ms
    each), so nothing is computed that the rule does not use.
    """

    def __init__(self, model, supports: dict, tau: float) -> None:
        self._model, self._supports, self._tau = model, supports, tau
        self._done: dict[int, float] = {}

    def __getitem__(self, K: int) -> float:
        if K not in self._done:
            s, lin = self._supports[K]
            self._done[K] = support_noise_variance(self._model, lin, s, self._tau)
        return self._done[K]

    def __iter__(self):
        return iter(self._supports)

    def __len__(self) -> int:
        return len(self._supports)

    def computed(self) -> dict[int, float]:
        """The estimates computed so far (for a certificate)."""
        return dict(self._done)


def smooth_noise_by_count(model, supports: dict, tau: float) -> SmoothNoiseByCount:
    """``{K: support_noise_variance}`` (mm²) for ``supports`` = {K: (s_mm (K,), lin)}, the
    ``smooth_s2`` of :func:`select_count` (lazy: :class:`SmoothNoiseByCount`)."""
    return SmoothNoiseByCount(model, supports, tau)
