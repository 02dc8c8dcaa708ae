"""Ground-truth evaluation, used by tests and benchmarks only (never by the service).

- :mod:`.synthetic` — simulated guidewire cases (the nonlinear simulator's equilibria);
- :mod:`.runs` — running a method on a noisy view of a case;
- :mod:`.imaging` — centerlines segmented from simulated X-ray images of a case;
- :mod:`.scoring` — matching estimates to the truth, the paper's Table I.
"""
