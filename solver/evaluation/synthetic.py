"""Synthetic guidewire cases for tests and benchmarks.

Each case is a rod, a set of contact loads with friction, and the *nonlinear* equilibrium
shape from :func:`rodforce.solver.simulate.rod.simulate` — never the linearized model. Ranges follow
the seed paper's experiment: L = 200 mm, 532 nodes, EI = 600 N·mm², 1–2 forces (3 for
``three_forces``) with normal parts 8–577 mN (log-uniform, so small and large forces both
occur) at 0–139 mm from the tip, at least 10 mm apart; Coulomb friction μ ~ U(0, 0.3)
per case, one sliding direction per case.

Cases that no bench could produce are rejected and redrawn *from the same generator*, so
a case list is a deterministic function of the seed: the simulation did not converge,
the tangent turns by more than ``max_bend_deg`` (60°) anywhere relative to the base
tangent, or the wire comes closer to itself than its diameter.

Families: ``planar`` (2D); ``3d`` (two forces in different planes, RMS distance to the
best-fit plane >= 0.1 mm: one force alone would bend the rod in a plane); ``soft_tip``
(EI/5 over the distal 30 mm); ``three_forces``; ``preshaped`` (a J-tip or a gentle arc as
rest curvature).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rodforce.solver.simulate.rod import PointLoad, Rod, Simulation, simulate

__all__ = ["FAMILIES", "Case", "bend_angle_deg", "linear_bend_rad", "make_case", "make_cases",
           "out_of_plane_mm", "self_contact", "spaced_positions"]

FAMILIES = ("planar", "3d", "soft_tip", "three_forces", "preshaped")
WIRE_DIAMETER_MM = 0.889  # 0.035"
SOFT_TIP_LENGTH_MM = 30.0


@dataclass
class Case:
    """One synthetic case: inputs, nonlinear equilibrium and the true forces.

    Attributes
    ----------
    family : str
    dim : int
    rod : Rod
    loads : list of PointLoad
        Contact loads, sorted by s.
    sim : Simulation
        Equilibrium shape, ``sim.points_mm`` (n, dim) mm, tip → base.
    ei_table : list of (s_mm, EI_Nmm2)
        EI(s), piecewise linear (a constant gives two rows).
    rest_points_mm : ndarray (n, dim) or None
        Unloaded rest shape (mm) of a pre-shaped rod, else None.
    mu : float or None
        Friction coefficient of the case; every ``|F_t| <= mu |F_n|`` (None: none sent).
    sliding_sign : int
        Common sign of all tangential parts (+1: friction along +t, i.e. inserting).
    bend_deg : float
        Max angle between any tangent and the base tangent (deg).
    true_s_mm : ndarray (K,)
    true_forces_mN : ndarray (K, dim)
        Realized global force vectors at equilibrium (mN).
    true_normal_mN, true_tangential_mN : ndarray (K,)
        2D: signed normal along n = (−t_y, t_x); 3D: normal magnitude. Tangential = F·t.
    """

    family: str
    dim: int
    rod: Rod
    loads: list[PointLoad]
    sim: Simulation
    ei_table: list[tuple[float, float]]
    rest_points_mm: np.ndarray | None
    mu: float | None
    sliding_sign: int
    bend_deg: float
    true_s_mm: np.ndarray
    true_forces_mN: np.ndarray
    true_normal_mN: np.ndarray
    true_tangential_mN: np.ndarray

    @classmethod
    def from_simulation(cls, family: str, rod: Rod, loads: list[PointLoad], sim: Simulation,
                        ei_table, rest_points_mm: np.ndarray | None, mu: float | None,
                        sliding_sign: int, bend_deg: float) -> Case:
        """A case whose truth is what the simulator realized: the loads' arclengths,
        force vectors, normal and tangential parts."""
        return cls(
            family=family, dim=rod.dim, rod=rod, loads=loads, sim=sim,
            ei_table=[(float(a), float(b)) for a, b in ei_table],
            rest_points_mm=rest_points_mm, mu=mu, sliding_sign=sliding_sign,
            bend_deg=bend_deg, true_s_mm=sim.load_s_mm.copy(),
            true_forces_mN=sim.forces_mN.copy(), true_normal_mN=sim.normal_mN.copy(),
            true_tangential_mN=sim.tangential_mN.copy(),
        )

    @property
    def points_mm(self) -> np.ndarray:
        """Noise-free centerline (n, dim), mm, tip → base."""
        return self.sim.points_mm

    def noisy_points(self, sigma_mm: float, rng: np.random.Generator) -> np.ndarray:
        """Centerline plus iid Gaussian noise of std ``sigma_mm`` per coordinate, (n, dim)."""
        return self.sim.points_mm + rng.normal(0.0, sigma_mm, self.sim.points_mm.shape)

    def correlated_noisy_points(
        self,
        amplitude_mm: float,
        rng: np.random.Generator,
        wavelength_mm: tuple[float, float] = (20.0, 100.0),
        n_modes: int = 4,
    ) -> np.ndarray:
        """Centerline plus a smooth error of peak magnitude ``amplitude_mm``, (n, dim).

        A sum of ``n_modes`` random sinusoids along s per coordinate (wavelengths uniform
        in ``wavelength_mm``), made normal to the curve (segmentation bias shifts the
        centerline across the wire, not along it) and scaled so that the largest
        pointwise error norm equals ``amplitude_mm``.
        """
        s, t = self.sim.s_mm, self.sim.tangents
        err = np.zeros_like(self.sim.points_mm)
        for c in range(self.dim):
            for _ in range(n_modes):
                wl = rng.uniform(*wavelength_mm)
                err[:, c] += rng.normal() * np.sin(2 * np.pi * s / wl + rng.uniform(0, 2 * np.pi))
        err -= np.sum(err * t, axis=1, keepdims=True) * t
        peak = float(np.max(np.linalg.norm(err, axis=1)))
        return self.sim.points_mm + err * (amplitude_mm / peak if peak > 0 else 0.0)

    def to_simulate_spec(self) -> dict[str, Any]:
        """The JSON spec of this case for
        :func:`rodforce.solver.simulate.rod.simulate_from_dict`."""
        rod: dict[str, Any] = {
            "length_mm": self.rod.length_mm,
            "bending_stiffness_Nmm2": [list(r) for r in self.ei_table],
            "dim": self.dim,
            "base_position_mm": list(self.rod.base_position_mm),
            "base_tangent": list(self.rod.base_tangent),
        }
        if self.rod.rest_curvature_per_mm is not None:
            rod["rest_curvature_per_mm"] = [list(r) for r in self.rod.rest_curvature_per_mm]
        loads = []
        for ld in self.loads:
            d: dict[str, Any] = {"s_mm": ld.s_mm, "kind": ld.kind, "normal_mN": ld.normal_mN,
                                 "tangential_mN": ld.tangential_mN}
            if ld.normal_direction is not None:
                d["normal_direction"] = list(ld.normal_direction)
            loads.append(d)
        return {"rod": rod, "loads": loads, "n_nodes": len(self.sim.s_mm)}

    def to_dict(self) -> dict[str, Any]:
        """JSON-able record (spec, shape and truth), e.g. to commit as a fixture."""
        return {
            "family": self.family,
            "spec": self.to_simulate_spec(),
            "mu": self.mu,
            "sliding_sign": self.sliding_sign,
            "points_mm": self.sim.points_mm.tolist(),
            "rest_points_mm": None if self.rest_points_mm is None else self.rest_points_mm.tolist(),
            "true_s_mm": self.true_s_mm.tolist(),
            "true_forces_mN": self.true_forces_mN.tolist(),
            "true_normal_mN": self.true_normal_mN.tolist(),
            "true_tangential_mN": self.true_tangential_mN.tolist(),
        }


def bend_angle_deg(tangents: np.ndarray) -> float:
    """Max angle (deg) between any tangent (n, dim) and the base tangent (the last row)."""
    c = np.clip(tangents @ tangents[-1], -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min())))


def out_of_plane_mm(points: np.ndarray) -> float:
    """RMS distance (mm) of points (n, 3) to their least-squares plane."""
    centred = points - points.mean(axis=0)
    return float(np.linalg.svd(centred, compute_uv=False)[-1] / np.sqrt(len(points)))


def self_contact(points: np.ndarray, s: np.ndarray, gap_mm: float = WIRE_DIAMETER_MM) -> bool:
    """True if two points farther apart than 3 gaps along s are closer than ``gap_mm``."""
    step = max(1, int(np.floor(0.5 * gap_mm / max(s[1] - s[0], 1e-12))))
    p, ss = points[::step], s[::step]
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    far = np.abs(ss[:, None] - ss[None, :]) > 3.0 * gap_mm
    return bool(np.any(d[far] < gap_mm))


def linear_bend_rad(s_k, lateral, ei_of, length) -> float:
    """Small-deflection estimate (rad) of the largest tangent rotation: a cheap pre-check.

    ``lateral`` (K, c): the forces' lateral components (c = 1 in 2D, 2 in 3D).
    """
    s = np.linspace(0.0, length, 201)
    arm = np.clip(s[:, None] - np.asarray(s_k)[None, :], 0.0, None)  # (201, K)
    curv = (arm @ np.asarray(lateral)) / (1000.0 * ei_of(s))[:, None]
    seg = 0.5 * (curv[1:] + curv[:-1]) * np.diff(s)[:, None]
    rot = np.concatenate([np.cumsum(seg[::-1], axis=0)[::-1], np.zeros((1, seg.shape[1]))])
    return float(np.max(np.linalg.norm(rot, axis=1)))


def spaced_positions(rng: np.random.Generator, k: int, lo: float, hi: float, spacing: float
                     ) -> np.ndarray:
    """``k`` sorted positions in [lo, hi] (mm) at least ``spacing`` apart, uniform over all
    such sets (raises ``ValueError`` when they do not fit)."""
    span = hi - lo - spacing * (k - 1)
    if span < 0:
        raise ValueError(f"{k} forces at {spacing} mm spacing do not fit in [{lo}, {hi}] mm")
    return lo + np.sort(rng.uniform(0.0, span, k)) + spacing * np.arange(k)


def make_case(
    rng: np.random.Generator,
    *,
    family: str = "planar",
    n_forces: int | None = None,
    length_mm: float = 200.0,
    ei_Nmm2: float = 600.0,
    n_nodes: int = 532,
    force_range_mN: tuple[float, float] = (8.0, 577.0),
    s_range_mm: tuple[float, float] = (0.0, 139.0),
    min_spacing_mm: float = 10.0,
    mu_max: float = 0.3,
    friction_mobilization: tuple[float, float] = (0.5, 1.0),
    max_bend_deg: float = 60.0,
    soft_tip_taper_mm: float = 1.0,
    dim: int | None = None,
    min_out_of_plane_mm: float = 0.1,
    max_tries: int = 500,
) -> Case:
    """Draw one valid case from ``rng`` (rejection sampling with the same generator).

    Parameters
    ----------
    rng : numpy.random.Generator
    family : {"planar", "3d", "soft_tip", "three_forces", "preshaped"}
    n_forces : int or None
        Number of forces; default 1–2 (``3d``: 2, ``three_forces``: 3).
    friction_mobilization : (lo, hi)
        Each ``|F_t| = u μ |F_n|`` with ``u ~ U(lo, hi)``: (1, 1) is full sliding.
    soft_tip_taper_mm : float
        ``soft_tip``: EI/5 on [0, 30] mm, then linear to EI over this length (a step
        would make the table ambiguous exactly at the step for interpolating consumers).
    dim : int or None
        Override the family's dimension (``soft_tip``, ``three_forces``, ``preshaped``).
    min_out_of_plane_mm : float
        ``3d``: reject shapes whose RMS distance to their best-fit plane is smaller.
    max_tries : int
        Give up (RuntimeError) after this many rejected draws.

    Returns
    -------
    Case
    """
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    fam_dim = 3 if family == "3d" else 2
    if dim is not None and family in ("planar", "3d") and dim != fam_dim:
        raise ValueError(f"family {family!r} is {fam_dim}D")
    dim = dim or fam_dim
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    ei_table = [(0.0, ei_Nmm2), (length_mm, ei_Nmm2)]
    if family == "soft_tip":
        soft = ei_Nmm2 / 5.0
        ei_table = [(0.0, soft), (SOFT_TIP_LENGTH_MM, soft),
                    (SOFT_TIP_LENGTH_MM + soft_tip_taper_mm, ei_Nmm2), (length_mm, ei_Nmm2)]
    ei_s, ei_v = np.array(ei_table).T
    base = dict(length_mm=length_mm, bending_stiffness_Nmm2=ei_table, dim=dim,
                base_position_mm=(0.0,) * dim, base_tangent=(1.0,) + (0.0,) * (dim - 1))
    lo_f, hi_f = np.log(force_range_mN[0]), np.log(force_range_mN[1])

    for _ in range(max_tries):
        if n_forces is not None:
            k = n_forces
        elif family == "three_forces":
            k = 3
        elif family == "3d":
            k = 2
        else:
            k = int(rng.integers(1, 3))
        rest, rest_angle = None, 0.0
        if family == "preshaped":
            rest, rest_angle = _rest_curvature(rng, length_mm, dim)
        s_k = spaced_positions(rng, k, *s_range_mm, min_spacing_mm)
        mag = np.exp(rng.uniform(lo_f, hi_f, k))
        mu = float(rng.uniform(0.0, mu_max))
        sliding = int(rng.choice([-1, 1]))
        ft = sliding * mu * rng.uniform(*friction_mobilization, k) * mag
        if dim == 2:
            fn = mag * rng.choice([-1.0, 1.0], k)
            dirs: list[tuple[float, float, float] | None] = [None] * k
        else:
            fn = mag
            beta = rng.uniform(0.0, 2 * np.pi, k)
            # hints ⊥ the base tangent stay >= 30° away from t while the bend is <= 60°
            dirs = [(0.0, float(np.cos(b)), float(np.sin(b))) for b in beta]
            if k >= 2 and family == "3d" and np.max(np.abs(np.sin(beta[1:] - beta[0]))) < 0.5:
                continue  # nearly coplanar forces: not the non-planar case this family is for
        lateral = fn[:, None] if dim == 2 else fn[:, None] * np.asarray(dirs)[:, 1:]
        estimate = linear_bend_rad(s_k, lateral, lambda s: np.interp(s, ei_s, ei_v), length_mm)
        if estimate > np.radians(1.6 * max_bend_deg + rest_angle):
            continue  # hopeless: skip the (costlier) nonlinear solve
        loads = [
            PointLoad(float(s), "contact", normal_mN=float(a), tangential_mN=float(b),
                      normal_direction=d)
            for s, a, b, d in zip(s_k, fn, ft, dirs, strict=True)
        ]
        rod = Rod(**base, rest_curvature_per_mm=rest)
        sim = simulate(rod, loads, n_nodes)
        if not sim.converged:
            continue
        bend = bend_angle_deg(sim.tangents)
        if bend > max_bend_deg or self_contact(sim.points_mm, sim.s_mm):
            continue
        if family == "3d" and k >= 2 and out_of_plane_mm(sim.points_mm) < min_out_of_plane_mm:
            continue  # e.g. a tiny second force: the shape is planar in all but name
        rest_pts = simulate(rod, [], n_nodes).points_mm if rest is not None else None
        return Case.from_simulation(family, rod, loads, sim, ei_table, rest_pts, mu, sliding,
                                    bend)
    raise RuntimeError(f"no valid {family!r} case in {max_tries} draws; widen the ranges")


def _rest_curvature(rng, length_mm: float, dim: int) -> tuple[tuple, float]:
    """A J-tip (constant κ0 on the distal 20–30 mm, 3 mm ramp) or a gentle arc; (table, deg)."""
    sign = float(rng.choice([-1.0, 1.0]))
    if rng.uniform() < 0.5:
        c = rng.uniform(20.0, 30.0)
        angle = rng.uniform(20.0, 45.0)
        k0 = sign * np.radians(angle) / (c + 1.5)  # the ramp adds half its length
        rows = [(0.0, k0), (c, k0), (c + 3.0, 0.0), (length_mm, 0.0)]
    else:
        angle = rng.uniform(10.0, 30.0)
        k0 = sign * np.radians(angle) / length_mm
        rows = [(0.0, k0), (length_mm, k0)]
    if dim == 3:  # in the Bishop frame, k1 bends within the rod's initial plane
        return tuple((s, k, 0.0) for s, k in rows), angle
    return tuple(rows), angle


def make_cases(seed: int, count: int, family: str = "planar", **kw: Any) -> list[Case]:
    """``count`` cases drawn in sequence from ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    return [make_case(rng, family=family, **kw) for _ in range(count)]
