"""Forces on a given support: constrained least squares, small QPs, Gauss–Newton.

- :mod:`.support_fit` — the fit every method ends with (friction, re-linearization,
  intervals);
- :mod:`.small_qp` — tiny dense QPs (DAQP, Clarabel fallback);
- :mod:`.batch_qp` — exact constrained fits of many small supports at once;
- :mod:`.batch_friction` — friction-constrained residuals of many supports (scoring);
- :mod:`.gauss_newton` — the seed paper's Gauss–Newton on ``x = [F, s]``.
"""
