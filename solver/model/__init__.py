"""The linearized rod model: centerline preprocessing, the design ``p = A(p*) F``, grids.

- :mod:`.preprocess` — units, point order, de-duplication, smoothing, arclength, noise;
- :mod:`.rod` — :class:`~.rod.RodModel`: the design matrix of a support on a shape;
- :mod:`.grid`, :mod:`.design` — candidate grids and their reduced Gram system;
- :mod:`.low_rank` — the low-rank factor of a grid Gram;
- :mod:`.count_rule` — how many forces the data can support (noise statistics).
"""
