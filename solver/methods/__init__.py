"""Estimation methods behind one entry point, :func:`.estimate.estimate`.

- :mod:`.common` — the method registry and what every method shares (rendering a fit
  as a :class:`~rodforce.solver.problem.Result`, stage timing, polish settings);
- :mod:`.known`, :mod:`.paper`, :mod:`.convex`, :mod:`.global_search` — one method each;
- :mod:`.estimate` — preprocessing, method choice and the one fallback chain.
"""
