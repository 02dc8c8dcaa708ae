"""Simulated calibration benches: wires, frames with known loads, held-back contact frames.

Every shape comes from the independent nonlinear simulator
(:func:`rodforce.solver.simulate.rod.simulate`), never from the linear model. A wire is
200 mm long, clamped at the base (its tangent +x), with EI of 150–5000 N·mm²
(log-uniform), uniform or with a soft tip of 10–60 mm at 5–50 % of the body's stiffness
(a sharp step). A calibration frame carries one or two dead loads (a hanging mass or a
load cell's probe: fixed vectors) of 50–500 mN (log-uniform) at 5–140 mm from the tip,
at least 10 mm apart, pushing across the straight wire within ±30° of its normal; a
held-back frame carries one or two contact loads (normal 50–500 mN, friction up to
μ = 0.3), as in the force benchmarks. Shapes bending more than 60° or touching themselves
are redrawn from the same generator, so a wire is a deterministic function of the seed;
calibration frames are also redrawn when they bend tighter than a 15 mm radius (a bench
stays in the elastic range).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from rodforce.solver.evaluation.synthetic import Case, bend_angle_deg, self_contact
from rodforce.solver.simulate.rod import PointLoad, Rod, Simulation, simulate

LENGTH_MM = 200.0
MIN_RADIUS_MM = 15.0
"""Calibration frames bend the wire no tighter than this radius (mm): 3 % strain at the
surface of a 0.035" wire, within superelastic nitinol's range (and the tightest the
softest wires of the ranges allow under 50 mN at the tip)."""
N_NODES = 532
STEP_MM = 1e-3


@dataclass
class Wire:
    """A simulated wire: its true profile and the frames imaged of it.

    Attributes
    ----------
    kind : {"uniform", "soft_tip"}
    body_Nmm2, tip_Nmm2 : float
        EI (N·mm²) of the body and of the soft tip (equal for a uniform wire).
    tip_length_mm : float
        Length of the soft tip (0 for a uniform wire).
    frames : list of Simulation
        Calibration frames (dead loads; ``load_s_mm``, ``forces_mN`` are the known loads).
    held_back : list of Simulation
        Frames with contact loads for checking forces estimated with the profile.
    """

    kind: str
    body_Nmm2: float
    tip_Nmm2: float
    tip_length_mm: float
    frames: list[Simulation] = field(default_factory=list)
    held_back: list[Simulation] = field(default_factory=list)

    @property
    def ei_table(self) -> list[tuple[float, float]]:
        """The true EI(s) as the model's table (a step as two rows 1e-3 mm apart)."""
        if self.kind == "uniform":
            return [(0.0, self.body_Nmm2), (LENGTH_MM, self.body_Nmm2)]
        L = self.tip_length_mm
        return [(0.0, self.tip_Nmm2), (L, self.tip_Nmm2), (L + STEP_MM, self.body_Nmm2),
                (LENGTH_MM, self.body_Nmm2)]

    def rod(self) -> Rod:
        rows = ([(0.0, self.body_Nmm2)] if self.kind == "uniform" else
                [(0.0, self.tip_Nmm2), (self.tip_length_mm, self.tip_Nmm2),
                 (self.tip_length_mm, self.body_Nmm2), (LENGTH_MM, self.body_Nmm2)])
        return Rod(length_mm=LENGTH_MM, bending_stiffness_Nmm2=rows, dim=2)


def _log_uniform(rng: np.random.Generator, lo: float, hi: float, size=None):
    return np.exp(rng.uniform(np.log(lo), np.log(hi), size))


def _accept(sim: Simulation, max_bend_deg: float, min_radius_mm: float = 0.0) -> bool:
    if not (sim.converged and bend_angle_deg(sim.tangents) <= max_bend_deg
            and not self_contact(sim.points_mm, sim.s_mm)):
        return False
    kappa = np.max(np.abs(np.asarray(sim.curvature_per_mm, dtype=float).reshape(len(sim.s_mm), -1)))
    return min_radius_mm <= 0 or kappa <= 1.0 / min_radius_mm


def _positions(rng, k: int, lo: float, hi: float, spacing: float = 10.0) -> np.ndarray:
    span = hi - lo - spacing * (k - 1)
    return lo + np.sort(rng.uniform(0.0, span, k)) + spacing * np.arange(k)


def calibration_frame(rng: np.random.Generator, rod: Rod, *, s_range_mm=(5.0, 140.0),
                      force_range_mN=(50.0, 500.0), n_loads: int | None = None,
                      max_bend_deg: float = 60.0, min_radius_mm: float = MIN_RADIUS_MM,
                      max_tries: int = 2000) -> Simulation:
    """One frame with one or two dead loads (module docstring)."""
    for _ in range(max_tries):
        k = int(rng.integers(1, 3)) if n_loads is None else n_loads
        s = _positions(rng, k, *s_range_mm)
        mag = _log_uniform(rng, *force_range_mN, k)
        ang = np.radians(rng.uniform(-30.0, 30.0, k)) + np.pi / 2 * rng.choice([-1, 1], k)
        loads = [PointLoad(float(si), "dead", force_mN=(float(m * np.cos(a)), float(m * np.sin(a))))
                 for si, m, a in zip(s, mag, ang, strict=True)]
        sim = simulate(rod, loads, N_NODES)
        if _accept(sim, max_bend_deg, min_radius_mm):
            return sim
    raise RuntimeError("no valid calibration frame; widen the ranges")


def contact_frame(rng: np.random.Generator, rod: Rod, *, max_bend_deg: float = 60.0,
                  max_tries: int = 400) -> Simulation:
    """A held-back frame: one or two contact loads (normal 50–500 mN at 0–139 mm, at
    least 10 mm apart, friction ``|F_t| = u μ |F_n|`` with μ ≤ 0.3, one sliding sign)."""
    for _ in range(max_tries):
        k = int(rng.integers(1, 3))
        s = _positions(rng, k, 0.0, 139.0)
        fn = _log_uniform(rng, 50.0, 500.0, k) * rng.choice([-1.0, 1.0], k)
        mu, sign = rng.uniform(0.0, 0.3), rng.choice([-1.0, 1.0])
        ft = sign * mu * rng.uniform(0.5, 1.0, k) * np.abs(fn)
        loads = [PointLoad(float(a), "contact", normal_mN=float(b), tangential_mN=float(c))
                 for a, b, c in zip(s, fn, ft, strict=True)]
        sim = simulate(rod, loads, N_NODES)
        if _accept(sim, max_bend_deg):
            return sim
    raise RuntimeError("no valid contact frame; widen the ranges")


def make_wire(rng: np.random.Generator, kind: str = "uniform", n_frames: int = 3, *,
              n_held_back: int = 2, ei_range_Nmm2=(150.0, 5000.0),
              tip_length_range_mm=(10.0, 60.0), tip_ratio_range=(0.05, 0.5),
              tip_loaded_frames: int = 2, s_range_mm=(5.0, 140.0),
              force_range_mN=(50.0, 500.0), tip_load_fraction: float = 1.0) -> Wire:
    """A wire with ``n_frames`` calibration frames and ``n_held_back`` contact frames.

    ``soft_tip``: at least ``tip_loaded_frames`` frames carry a load inside or distal
    to the soft segment (the first ones drawn, with their loads between 5 mm and
    ``tip_load_fraction`` of the tip's length).
    """
    body = float(_log_uniform(rng, *ei_range_Nmm2))
    tip, L = body, 0.0
    if kind == "soft_tip":
        L = float(rng.uniform(*tip_length_range_mm))
        tip = body * float(rng.uniform(*tip_ratio_range))
    elif kind != "uniform":
        raise ValueError(f"kind must be 'uniform' or 'soft_tip', got {kind!r}")
    wire = Wire(kind, body, tip, L)
    rod = wire.rod()
    for i in range(n_frames):
        rng_s = s_range_mm
        if kind == "soft_tip" and i < tip_loaded_frames:
            rng_s = (s_range_mm[0], max(tip_load_fraction * L, s_range_mm[0] + 1.0))
        n_loads = 1 if rng_s[1] - rng_s[0] < 10.0 else None
        wire.frames.append(calibration_frame(rng, rod, s_range_mm=rng_s, n_loads=n_loads,
                                             force_range_mN=force_range_mN))
    wire.held_back = [contact_frame(rng, rod) for _ in range(n_held_back)]
    return wire


def noisy(sim: Simulation, rng: np.random.Generator, white_mm: float = 0.1,
          correlated_mm: float = 0.0) -> np.ndarray:
    """The frame's points (n, 2) with white noise of ``white_mm`` per coordinate and,
    when ``correlated_mm`` > 0, a smooth error normal to the wire of that peak size
    (:meth:`rodforce.solver.evaluation.synthetic.Case.correlated_noisy_points`)."""
    pts = sim.points_mm + rng.normal(0.0, white_mm, sim.points_mm.shape)
    if correlated_mm > 0:
        view = SimpleNamespace(sim=sim, dim=sim.points_mm.shape[1])
        pts = pts + Case.correlated_noisy_points(view, correlated_mm, rng) - sim.points_mm
    return pts


def request_frames(wire: Wire, rng: np.random.Generator, white_mm: float = 0.1,
                   correlated_mm: float = 0.0) -> list[dict]:
    """The calibration frames as the library takes them: ``{"points_mm", "loads"}``."""
    return [{"points_mm": noisy(sim, rng, white_mm, correlated_mm),
             "loads": [{"s_mm": float(s), "force_mN": f.tolist()}
                       for s, f in zip(sim.load_s_mm, sim.forces_mN, strict=True)]}
            for sim in wire.frames]
