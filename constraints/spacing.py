"""Minimum spacing between active contacts (constraint ii).

Two contacts closer than ``Δs_min`` along the instrument are one contact seen twice;
the constraint keeps every pair of active contacts at least ``Δs_min`` apart.

Backends:
- a support (exact search, fixed-support fits): :meth:`MinSpacing.feasible_support`;
- binaries ``z`` on a candidate grid (mixed-integer): one "window" row
  ``Σ_{j ∈ window} z_j ≤ 1`` per maximal run of candidates shorter than ``Δs_min``
  (:meth:`MinSpacing.windows`, :meth:`MinSpacing.linear_rows`, :meth:`MinSpacing.cvxpy`);
  on a line the conflict graph is an interval graph, so these windows (its maximal
  cliques) state the pairwise rule exactly;
- continuous, sorted positions ``s_1 < … < s_K`` (Gauss–Newton):
  ``s_k − s_{k+1} ≤ −Δs_min`` (:meth:`MinSpacing.position_rows`).

Arclengths are in mm from the tip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rodforce.errors import InputError


@dataclass(frozen=True)
class MinSpacing:
    """Active contacts at least ``min_spacing_mm`` apart (0 disables the rule).

    Parameters
    ----------
    min_spacing_mm : float
        ``Δs_min`` in mm, ≥ 0.
    """

    min_spacing_mm: float = 10.0
    name: str = "spacing"

    def __post_init__(self) -> None:
        if not np.isfinite(self.min_spacing_mm) or self.min_spacing_mm < 0:
            raise InputError(
                "contacts.min_spacing_mm", f"must be a finite number >= 0, "
                f"got {self.min_spacing_mm}"
            )

    # -- supports -------------------------------------------------------------------------
    def min_gap(self, s_mm: np.ndarray) -> float:
        """Smallest distance (mm) between two contacts of a support; inf below two."""
        s = np.sort(np.asarray(s_mm, dtype=float).ravel())
        return float(np.min(np.diff(s))) if len(s) > 1 else float("inf")

    def violation(self, s_mm: np.ndarray) -> float:
        """mm by which the closest pair of ``s_mm`` (K,) falls short of ``Δs_min`` (0: ok)."""
        return float(max(0.0, self.min_spacing_mm - self.min_gap(s_mm)))

    def feasible_support(self, s_mm: np.ndarray, tol_mm: float = 1e-9) -> bool:
        """True when every pair of contacts ``s_mm`` (K,) is at least ``Δs_min`` apart."""
        return self.violation(s_mm) <= tol_mm

    def max_count(self, lo_mm: float, hi_mm: float) -> int:
        """Most contacts that fit in ``[lo_mm, hi_mm]`` at this spacing."""
        if self.min_spacing_mm <= 0:
            return np.iinfo(np.int64).max
        return int(np.floor((hi_mm - lo_mm) / self.min_spacing_mm + 1e-9)) + 1

    # -- candidate grids (binaries z, shape (M,)) ----------------------------------------
    def conflicts(self, s_candidates: np.ndarray) -> np.ndarray:
        """(M, M) bool: ``True`` where two distinct candidates may not both be active."""
        s = np.asarray(s_candidates, dtype=float)
        C = np.abs(s[:, None] - s[None, :]) < self.min_spacing_mm - 1e-9
        np.fill_diagonal(C, False)
        return C

    def windows(self, s_candidates: np.ndarray) -> list[np.ndarray]:
        """Maximal sets of mutually conflicting candidates (index arrays into the grid).

        ``s_candidates`` (M,) must be sorted. Each window holds the candidates in
        ``[s_j, s_j + Δs_min)``; windows contained in a previous one are dropped.
        """
        s = np.asarray(s_candidates, dtype=float)
        if len(s) and np.any(np.diff(s) < 0):
            raise ValueError("s_candidates: must be sorted")
        out: list[np.ndarray] = []
        last_end = -1
        for j in range(len(s)):
            end = int(np.searchsorted(s, s[j] + self.min_spacing_mm - 1e-9, side="left"))
            if end - j >= 2 and end > last_end:
                out.append(np.arange(j, end))
                last_end = end
        return out

    def linear_rows(self, s_candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Window rows ``G z ≤ h`` on candidate binaries (or their relaxation) z (M,)."""
        wins = self.windows(s_candidates)
        G = np.zeros((len(wins), len(s_candidates)))
        for r, w in enumerate(wins):
            G[r, w] = 1.0
        return G, np.ones(len(wins))

    def cvxpy(self, z, s_candidates: np.ndarray) -> list:
        """The window rows as CVXPY constraints on a (M,) variable ``z`` (binary or in [0,1])."""
        G, h = self.linear_rows(s_candidates)
        return [G @ z <= h] if len(G) else []

    # -- continuous positions ------------------------------------------------------------
    def position_rows(self, K: int) -> tuple[np.ndarray, np.ndarray]:
        """``G s ≤ h`` (K−1 rows) for sorted continuous positions s (K,) mm."""
        G = np.zeros((max(K - 1, 0), K))
        for k in range(K - 1):
            G[k, k], G[k, k + 1] = 1.0, -1.0
        return G, np.full(max(K - 1, 0), -self.min_spacing_mm)

    def cvxpy_positions(self, s) -> list:
        """``s_{k+1} − s_k ≥ Δs_min`` on a (K,) CVXPY variable of sorted positions."""
        if s.shape[0] < 2:
            return []
        return [s[1:] - s[:-1] >= self.min_spacing_mm]

    def merge(self, s_mm: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """Greedy clustering: contacts closer than ``Δs_min`` become their weighted mean.

        Parameters
        ----------
        s_mm : (K,) mm; weights : (K,) non-negative (e.g. force magnitudes), default 1.
        """
        s = np.asarray(s_mm, dtype=float)
        w = np.ones_like(s) if weights is None else np.asarray(weights, dtype=float)
        order = np.argsort(s)
        s, w = s[order], w[order]
        out, grp_s, grp_w = [], [s[0]] if len(s) else [], [w[0]] if len(s) else []
        for sk, wk in zip(s[1:], w[1:], strict=True):
            if sk - grp_s[0] < self.min_spacing_mm:
                grp_s.append(sk)
                grp_w.append(wk)
                continue
            out.append(np.average(grp_s, weights=np.asarray(grp_w) + 1e-300))
            grp_s, grp_w = [sk], [wk]
        if grp_s:
            out.append(np.average(grp_s, weights=np.asarray(grp_w) + 1e-300))
        return np.asarray(out)
