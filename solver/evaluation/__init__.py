"""Ground-truth evaluation, used by tests and benchmarks only (never by the service).

- :mod:`.synthetic` — simulated guidewire cases (the nonlinear simulator's equilibria);
- :mod:`.runs` — running a method on a noisy view of a case;
- :mod:`.imaging` — centerlines segmented from simulated X-ray images of a case;
- :mod:`.scoring` — matching estimates to the truth, the paper's Table I, and the gated
  (15 mm) scoring of the error-model figures;
- :mod:`.sequences` — simulated recordings (contacts that persist, appear and vanish);
- :mod:`.extreme` — dead loads nearly along the wire, loads along one line;
- :mod:`.errors`, :mod:`.error_split` — centerline error models (white, Gaussian, Matérn,
  sinusoids; normal or every coordinate; smoothed as workstations do) and the fixed
  validation and training splits;
- :mod:`.calibration` — simulated bench frames for stiffness calibration;
- :mod:`.kalman` — the plain baseline for sequences (single frames, Hungarian association,
  Kalman filter and RTS smoother).
"""
