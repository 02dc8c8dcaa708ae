"""Extreme cases: dead loads pushing nearly along the wire, bending it 42–136°.

The stress case of the validation (not the common one: contact forces act mostly normal to
the wire). A fixed global load at 0–60 mm from the tip, within ``max_angle_deg`` of the
straight rod's axis and pushing toward the base, buckles the 200 mm wire (EI 600 N·mm²,
clamped at the base) into a large bend. Where the load ends up nearly along the deformed
tangent, the shape barely sees its tangential part; where it makes a large angle with the
tangent it breaks any realistic friction rule (μ = 0.3 allows 16.7° from the normal). With
``two_forces`` a second load 15–40 mm further up pushes along nearly the same line, so the
shape sees mostly their sum.

Each case is a :class:`rodforce.solver.evaluation.synthetic.Case` (family ``"dead_along"``)
with the nonlinear simulator's equilibrium, usable by
:func:`rodforce.solver.evaluation.runs.run_case`; ``mu`` is the friction coefficient a user
would send (0.3 by default), which these loads are not bound by.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rodforce.solver.evaluation.runs import run_case
from rodforce.solver.evaluation.synthetic import Case, bend_angle_deg, self_contact
from rodforce.solver.simulate.rod import PointLoad, Rod, simulate

BEND_RANGE_DEG = (42.0, 136.0)


def dead_load_case(
    rng: np.random.Generator,
    *,
    two_forces: bool = False,
    max_angle_deg: float = 30.0,
    magnitude_mN: tuple[float, float] = (50.0, 600.0),
    mu: float | None = 0.3,
    n_nodes: int = 532,
    max_tries: int = 400,
) -> Case:
    """One case with a 42–136° bend, drawn by rejection from ``rng``.

    Parameters
    ----------
    rng : numpy.random.Generator
    two_forces : bool
        A second dead load 15–40 mm above the first, within 5° of its direction.
    max_angle_deg : float
        Largest angle (deg) between a load and the straight rod's axis.
    magnitude_mN : (lo, hi)
        Magnitude range of the (first) load (mN), uniform.
    mu : float or None
        Friction coefficient recorded in the case (what a user would send).

    Returns
    -------
    Case
        ``true_forces_mN`` (K, 2) are the dead loads (mN), ``true_s_mm`` (K,) their
        arclengths from the tip (mm).
    """
    ei = 600.0
    rod = Rod(length_mm=200.0, bending_stiffness_Nmm2=ei, dim=2,
              base_position_mm=(0.0, 0.0), base_tangent=(1.0, 0.0))
    for _ in range(max_tries):
        s1 = float(rng.uniform(0.0, 60.0))
        phi = np.deg2rad(rng.uniform(0.5, max_angle_deg)) * float(rng.choice([-1.0, 1.0]))
        mag = float(rng.uniform(*magnitude_mN))
        loads = [PointLoad(s_mm=s1, kind="dead",
                           force_mN=(mag * np.cos(phi), mag * np.sin(phi)))]
        if two_forces:
            s2 = s1 + float(rng.uniform(15.0, 40.0))
            phi2 = phi + np.deg2rad(rng.uniform(-5.0, 5.0))
            mag2 = mag * float(rng.uniform(0.3, 1.0))
            loads.append(PointLoad(s_mm=s2, kind="dead",
                                   force_mN=(mag2 * np.cos(phi2), mag2 * np.sin(phi2))))
        sim = simulate(rod, loads, n_nodes)
        if not sim.converged:
            continue
        bend = bend_angle_deg(sim.tangents)
        if not BEND_RANGE_DEG[0] <= bend <= BEND_RANGE_DEG[1]:
            continue
        if self_contact(sim.points_mm, sim.s_mm):
            continue
        return Case.from_simulation("dead_along", rod, loads, sim,
                                    [(0.0, ei), (rod.length_mm, ei)], None, mu, 1, bend)
    raise RuntimeError(f"no dead-load case with a {BEND_RANGE_DEG} deg bend in {max_tries} draws")


def dead_load_cases(seed: int, count: int, **kw) -> list[Case]:
    """``count`` cases from ``numpy.random.default_rng(seed)``; every other one has two
    loads unless ``two_forces`` is given."""
    rng = np.random.default_rng(seed)
    fixed = kw.pop("two_forces", None)
    return [dead_load_case(rng, two_forces=bool(i % 2) if fixed is None else fixed, **kw)
            for i in range(count)]


def interval_outcomes(cases: list[Case], mu: float | None, sigma_mm: float,
                      seed: int = 5) -> dict[str, np.ndarray]:
    """``known`` (free anchor) on each case seen with ``sigma_mm`` white noise and the
    friction coefficient ``mu`` sent, per true force (F,): ``covered`` (the magnitude's
    95 % interval holds the simulator's), ``relative_error`` (|Δ|F|| / |F|),
    ``identifiable`` (the reply's flag) and ``half_width`` (half the interval over the
    estimate)."""
    rng = np.random.default_rng(seed)
    rows = []
    for case in cases:
        case = replace(case, mu=mu)
        pts = case.noisy_points(sigma_mm, rng) if sigma_mm > 0 else case.sim.points_mm
        res, _ = run_case(case, pts, method="known")
        for force, true in zip(res.forces, case.true_forces_mN, strict=True):
            mag = float(np.linalg.norm(true))
            lo, hi = force.ci95_range_mN
            est = force.magnitude_mN
            rows.append((lo <= mag <= hi, abs(est - mag) / mag, force.identifiable is not False,
                         (hi - lo) / 2 / est if est > 0 else np.inf))
    cols = list(zip(*rows, strict=True)) if rows else [(), (), (), ()]
    return {"covered": np.array(cols[0], bool), "relative_error": np.array(cols[1], float),
            "identifiable": np.array(cols[2], bool), "half_width": np.array(cols[3], float)}
