"""Synthetic frame sequences (fluoroscopy at 15 frames/s) for multi-frame estimators.

Every frame is the *nonlinear* equilibrium of :func:`rodforce.solver.simulate.rod.simulate`
under that frame's contact loads, with the conventions of :mod:`.synthetic`: L = 200 mm,
EI = 600 N·mm², 532 nodes, base clamped at the origin with tangent +x, arclength s from
the tip. A contact is a *track* (stable id 0, 1, 2, … numbered by its first-frame s) whose
position and magnitude evolve over the frames; a track with zero magnitude in a frame is
absent from that frame (no load, not in its truth arrays). Friction is
``F_t = sign · μ · u · |F_n|`` with one sign per sequence (+1 inserting) and ``u`` per track.

Scenarios (ranges drawn from the generator; magnitudes log-uniform unless stated):

- ``held_pushed`` — 1–2 still contacts; each magnitude grows linearly from its start
  (20–300 mN, random sign in 2D) to g × start, g ~ U(1.8, 2.2), at the last frame.
- ``advancing`` / ``withdrawing`` — 1–2 contacts (20–300 mN, ±10 % per-frame jitter)
  whose s changes by +1 / −1 mm per frame (wire pushed / pulled past fixed wall points);
  μ ~ U(0.05, 0.3), u ~ U(0.5, 1), friction positive (inserting) / negative (retracting).
- ``appearing`` — one steady contact (50–300 mN) plus a weak one absent for the first
  3–5 frames, then growing linearly from 10 mN to U(40, 60) mN at the last frame.
- ``tip_liftoff`` — a tip contact at s ~ U(0, 3) mm (30–150 mN: a larger force at the
  tip bends the wire past 60°) falling linearly to 0 at frame 6–8 and absent from then
  on, plus with probability ½ a steady contact (20–300 mN) at least 20 mm proximal to
  it.
- ``weak_third`` — three still contacts, two of 60–400 mN and one of U(15, 30) mN, each
  with ±5 % per-frame jitter.
- ``close_pair`` — two still contacts 18 mm apart with the same normal sign, 40–200 mN.
- ``soft_tip`` — ``held_pushed`` on the soft-tip rod of :mod:`.synthetic` (EI/5 over
  the distal 30 mm, 1 mm ramp back to EI).
- ``3d`` — two still contacts in different planes (hints ``(0, cos b, sin b)``,
  ``|sin(b2 − b1)| >= 0.5``), magnitudes growing linearly 1× → 1.5×.

The still scenarios draw μ ~ U(0, 0.3), a random sliding sign and u ~ U(0.5, 1). In short
sequences the ``appearing`` absence and the ``tip_liftoff`` fall are capped at
``n_frames − 2`` frames, so both phases occur. A sequence is redrawn whole, from the same
generator, when any frame has contacts closer than 10 mm or outside [0, 139] mm, bends by
more than 60° relative to the base tangent, touches itself, or does not converge.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rodforce.solver.evaluation.synthetic import (
    SOFT_TIP_LENGTH_MM,
    Case,
    bend_angle_deg,
    linear_bend_rad,
    self_contact,
    spaced_positions,
)
from rodforce.solver.simulate.rod import PointLoad, Rod, Simulation, simulate

__all__ = ["SCENARIOS", "Sequence", "SequenceFrame", "make_sequence", "make_sequences"]

SCENARIOS = ("held_pushed", "advancing", "withdrawing", "appearing", "tip_liftoff",
             "weak_third", "close_pair", "soft_tip", "3d")
LENGTH_MM, EI_NMM2, N_NODES = 200.0, 600.0, 532
S_RANGE_MM, MIN_SPACING_MM, MAX_BEND_DEG = (0.0, 139.0), 10.0, 60.0
CLOSE_PAIR_GAP_MM = 18.0
MU_MAX = 0.3


@dataclass
class SequenceFrame:
    """One frame: the noise-free equilibrium and the contacts present in it.

    Attributes
    ----------
    index : int
    t_s : float
        ``index / fps`` (s).
    sim : Simulation
        Equilibrium, ``sim.points_mm`` (n, dim) mm, tip → base.
    true_s_mm : ndarray (K_f,)
        Arclengths (mm) of the contacts present (magnitude > 0), sorted.
    true_forces_mN : ndarray (K_f, dim)
        Realized global force vectors (mN).
    true_normal_mN, true_tangential_mN : ndarray (K_f,)
        2D signed normal along n = (−t_y, t_x), 3D magnitude; tangential = F·t (mN).
    true_track : ndarray (K_f,) of int
        The track id of each contact, stable over the sequence.
    """

    index: int
    t_s: float
    sim: Simulation
    true_s_mm: np.ndarray
    true_forces_mN: np.ndarray
    true_normal_mN: np.ndarray
    true_tangential_mN: np.ndarray
    true_track: np.ndarray

    @property
    def dim(self) -> int:
        return int(self.sim.points_mm.shape[1])

    def noisy_points(self, sigma_mm: float, rng: np.random.Generator) -> np.ndarray:
        """Centerline plus iid Gaussian noise of std ``sigma_mm`` per coordinate, (n, dim)."""
        return Case.noisy_points(self, sigma_mm, rng)  # type: ignore[arg-type]

    def correlated_noisy_points(
        self,
        amplitude_mm: float,
        rng: np.random.Generator,
        wavelength_mm: tuple[float, float] = (20.0, 100.0),
        n_modes: int = 4,
    ) -> np.ndarray:
        """Centerline plus a smooth error normal to it of peak norm ``amplitude_mm``,
        (n, dim); see :meth:`.synthetic.Case.correlated_noisy_points`."""
        return Case.correlated_noisy_points(  # type: ignore[arg-type]
            self, amplitude_mm, rng, wavelength_mm, n_modes)


@dataclass
class Sequence:
    """A synthetic sequence: the rod, friction and one :class:`SequenceFrame` per frame.

    Attributes
    ----------
    scenario : str
    dim : int
    fps : float
        Frames per second.
    rod : Rod
    ei_table : list of (s_mm, EI_Nmm2)
    mu : float
        Friction coefficient; every ``|F_t| <= mu |F_n|``.
    sliding : {"inserting", "retracting"}
        The common sign of the friction (for the request's ``friction.sliding``).
    frames : list of SequenceFrame
    """

    scenario: str
    dim: int
    fps: float
    rod: Rod
    ei_table: list[tuple[float, float]]
    mu: float
    sliding: str
    frames: list[SequenceFrame]

    @property
    def n_tracks(self) -> int:
        """Number of distinct true contacts over the sequence."""
        ids = [int(i) for f in self.frames for i in f.true_track]
        return max(ids) + 1 if ids else 0

    def noisy_frames(
        self,
        rng: np.random.Generator,
        *,
        noise: Literal["white", "smooth"] = "white",
        sigma_mm: float = 0.1,
        wavelength_mm: tuple[float, float] = (20.0, 40.0),
    ) -> list[np.ndarray]:
        """One noisy centerline (n, dim) in mm per frame, fresh noise each frame.

        Parameters
        ----------
        noise : {"white", "smooth"}
            ``white``: iid N(0, sigma_mm) per coordinate; ``smooth``: a correlated error
            normal to the curve, of peak norm ``sigma_mm`` and wavelengths in
            ``wavelength_mm`` (segmentation bias).
        sigma_mm : float
        """
        if noise == "white":
            return [f.noisy_points(sigma_mm, rng) for f in self.frames]
        if noise == "smooth":
            return [f.correlated_noisy_points(sigma_mm, rng, wavelength_mm) for f in self.frames]
        raise ValueError(f"noise must be 'white' or 'smooth', got {noise!r}")

    def to_request(
        self,
        points: list[np.ndarray],
        *,
        method: str = "global",
        tracking: dict[str, Any] | None = None,
        max_forces: int | None = None,
        min_spacing_mm: float = MIN_SPACING_MM,
        search_range_mm: tuple[float, float] = (0.0, 140.0),
    ) -> dict[str, Any]:
        """The JSON body of ``POST /v1/estimate/sequence`` for these centerlines.

        Parameters
        ----------
        points : list of ndarray (n, dim)
            One centerline per frame (mm, tip → base), e.g. from :meth:`noisy_frames`.
        max_forces : int or None
            Default: 3 if some frame has three contacts, else 2.
        tracking : dict or None
            Sent as ``"tracking"`` when given.

        Returns
        -------
        dict
            Plain floats and lists; the friction coefficient is the generator's bound 0.3.
        """
        if len(points) != len(self.frames):
            raise ValueError(f"need {len(self.frames)} centerlines, got {len(points)}")
        if max_forces is None:
            max_forces = max([2] + [len(f.true_s_mm) for f in self.frames])
        req: dict[str, Any] = {
            "instrument": {"bending_stiffness_Nmm2": [[float(s), float(e)]
                                                      for s, e in self.ei_table]},
            "contacts": {"max_forces": int(max_forces), "min_forces": 0,
                         "min_spacing_mm": float(min_spacing_mm),
                         "search_range_mm": [float(v) for v in search_range_mm]},
            "friction": {"coefficient": MU_MAX, "sliding": self.sliding},
            "method": method,
            "frames": [
                {"id": f"f{f.index:02d}", "t_s": float(f.t_s),
                 "centerline": {"points": np.asarray(p, dtype=float).tolist(),
                                "order": "tip_to_base"}}
                for f, p in zip(self.frames, points, strict=True)
            ],
        }
        if tracking is not None:
            req["tracking"] = tracking
        return req


@dataclass
class _Track:
    """One true contact over the frames: s (F,) mm, normal (F,) mN (0: absent)."""

    s: np.ndarray
    fn: np.ndarray
    u: float
    direction: tuple[float, float, float] | None = None


def _logu(rng: np.random.Generator, lo: float, hi: float, size: int | None = None):
    return np.exp(rng.uniform(np.log(lo), np.log(hi), size))


def _draw(scenario: str, rng: np.random.Generator, n: int, dim: int
          ) -> tuple[list[_Track], float, int]:
    """Tracks, μ and the sliding sign of one candidate sequence of ``n`` frames."""
    f = np.arange(n, dtype=float)
    ramp = f / max(n - 1, 1)
    lo, hi = S_RANGE_MM
    ones = np.ones(n)

    def sign(k: int) -> np.ndarray:
        return rng.choice([-1.0, 1.0], k) if dim == 2 else np.ones(k)

    def still(s: float, fn: np.ndarray) -> _Track:
        return _Track(s=np.full(n, float(s)), fn=fn, u=float(rng.uniform(0.5, 1.0)))

    mu, slide = float(rng.uniform(0.0, MU_MAX)), int(rng.choice([-1, 1]))
    tracks: list[_Track] = []
    if scenario in ("held_pushed", "soft_tip"):
        k = int(rng.integers(1, 3))
        s, m, sg = spaced_positions(rng, k, lo, hi, MIN_SPACING_MM), _logu(rng, 20, 300, k), sign(k)
        g = rng.uniform(1.8, 2.2)
        tracks = [still(s[j], sg[j] * m[j] * (1 + (g - 1) * ramp)) for j in range(k)]
    elif scenario in ("advancing", "withdrawing"):
        slide = 1 if scenario == "advancing" else -1
        mu = float(rng.uniform(0.05, MU_MAX))
        k, travel = int(rng.integers(1, 3)), float(n - 1)
        rng_lo, rng_hi = (lo, hi - travel) if slide > 0 else (lo + travel, hi)
        s0 = spaced_positions(rng, k, rng_lo, rng_hi, MIN_SPACING_MM)
        m, sg = _logu(rng, 20, 300, k), sign(k)
        tracks = [_Track(s=s0[j] + slide * f, u=float(rng.uniform(0.5, 1.0)),
                         fn=sg[j] * m[j] * rng.uniform(0.9, 1.1, n)) for j in range(k)]
    elif scenario == "appearing":
        s, sg = spaced_positions(rng, 2, lo, hi, MIN_SPACING_MM), sign(2)
        weak = int(rng.integers(2))
        absent = max(1, min(int(rng.integers(3, 6)), n - 2))
        fw = np.zeros(n)
        fw[absent:] = np.linspace(10.0, rng.uniform(40.0, 60.0), n - absent)
        fs = _logu(rng, 50, 300) * ones
        tracks = [still(s[j], sg[j] * (fw if j == weak else fs)) for j in range(2)]
    elif scenario == "tip_liftoff":
        s_tip, m = rng.uniform(0.0, 3.0), _logu(rng, 30, 150)
        fall = max(1, min(int(rng.integers(6, 9)), n - 2))
        tracks = [still(s_tip, sign(1)[0] * m * np.clip(1.0 - f / fall, 0.0, None))]
        if rng.uniform() < 0.5:
            tracks.append(still(rng.uniform(s_tip + 20.0, hi), sign(1)[0] * _logu(rng, 20, 300)
                                * ones))
    elif scenario == "weak_third":
        s, sg = spaced_positions(rng, 3, lo, hi, MIN_SPACING_MM), sign(3)
        m = _logu(rng, 60, 400, 3)
        m[int(rng.integers(3))] = rng.uniform(15.0, 30.0)
        tracks = [still(s[j], sg[j] * m[j] * rng.uniform(0.95, 1.05, n)) for j in range(3)]
    elif scenario == "close_pair":
        s1 = rng.uniform(lo, hi - CLOSE_PAIR_GAP_MM)
        sg, m = sign(1)[0], _logu(rng, 40, 200, 2)
        tracks = [still(s1 + d, sg * m[j] * ones)
                  for j, d in enumerate((0.0, CLOSE_PAIR_GAP_MM))]
    elif scenario == "3d":
        s, m = spaced_positions(rng, 2, lo, hi, MIN_SPACING_MM), _logu(rng, 20, 300, 2)
        b1 = rng.uniform(0.0, 2 * np.pi)
        b2 = b1 + rng.choice([-1.0, 1.0]) * rng.uniform(np.pi / 6, 5 * np.pi / 6)
        for j, b in enumerate((b1, b2)):  # |sin(b2 - b1)| >= sin 30° = 0.5
            tr = still(s[j], m[j] * (1.0 + 0.5 * ramp))
            tr.direction = (0.0, float(np.cos(b)), float(np.sin(b)))
            tracks.append(tr)
    else:
        raise ValueError(f"scenario must be one of {SCENARIOS}, got {scenario!r}")
    tracks.sort(key=lambda tr: float(tr.s[0]))
    return tracks, mu, slide


def _frame_loads(tracks: list[_Track], i: int, mu: float, slide: int
                 ) -> tuple[list[PointLoad], np.ndarray]:
    """The loads present in frame ``i`` sorted by s, and their track ids (K,)."""
    ids = sorted((j for j, tr in enumerate(tracks) if tr.fn[i] != 0.0),
                 key=lambda j: float(tracks[j].s[i]))
    loads = [PointLoad(float(tracks[j].s[i]), "contact", normal_mN=float(tracks[j].fn[i]),
                       tangential_mN=float(slide * mu * tracks[j].u * abs(tracks[j].fn[i])),
                       normal_direction=tracks[j].direction) for j in ids]
    return loads, np.array(ids, dtype=int)


def _plausible(loads: list[PointLoad], dim: int, ei_of) -> bool:
    """Positions in range and apart; the small-deflection bend not hopeless (cheap)."""
    if not loads:
        return True
    s = np.array([ld.s_mm for ld in loads])
    if np.any(s < S_RANGE_MM[0]) or np.any(s > S_RANGE_MM[1]):
        return False
    if np.any(np.diff(s) < MIN_SPACING_MM - 1e-9):
        return False
    fn = np.array([ld.normal_mN for ld in loads])
    lateral = (fn[:, None] if dim == 2
               else fn[:, None] * np.array([ld.normal_direction for ld in loads])[:, 1:])
    return linear_bend_rad(s, lateral, ei_of, LENGTH_MM) <= np.radians(1.6 * MAX_BEND_DEG)


def make_sequence(
    scenario: str,
    rng: np.random.Generator,
    *,
    n_frames: int = 12,
    fps: float = 15.0,
    max_tries: int = 200,
) -> Sequence:
    """Draw one valid sequence of ``scenario`` from ``rng`` (whole-sequence rejection).

    Parameters
    ----------
    scenario : str
        One of :data:`SCENARIOS`.
    rng : numpy.random.Generator
    n_frames : int
        Frames (>= 2).
    fps : float
        Frame rate (1/s); frame i is at ``t_s = i / fps``.
    max_tries : int
        Give up (RuntimeError) after this many rejected sequences.

    Returns
    -------
    Sequence
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {SCENARIOS}, got {scenario!r}")
    if n_frames < 2:
        raise ValueError(f"n_frames must be >= 2, got {n_frames}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    dim = 3 if scenario == "3d" else 2
    ei_table = [(0.0, EI_NMM2), (LENGTH_MM, EI_NMM2)]
    if scenario == "soft_tip":
        soft = EI_NMM2 / 5.0
        ei_table = [(0.0, soft), (SOFT_TIP_LENGTH_MM, soft),
                    (SOFT_TIP_LENGTH_MM + 1.0, EI_NMM2), (LENGTH_MM, EI_NMM2)]
    ei_s, ei_v = np.array(ei_table).T
    rod = Rod(length_mm=LENGTH_MM, bending_stiffness_Nmm2=ei_table, dim=dim,
              base_position_mm=(0.0,) * dim, base_tangent=(1.0,) + (0.0,) * (dim - 1))

    for _ in range(max_tries):
        tracks, mu, slide = _draw(scenario, rng, n_frames, dim)
        per_frame = [_frame_loads(tracks, i, mu, slide) for i in range(n_frames)]
        if not all(_plausible(ld, dim, lambda s: np.interp(s, ei_s, ei_v))
                   for ld, _ in per_frame):
            continue
        frames: list[SequenceFrame] = []
        for i, (loads, ids) in enumerate(per_frame):
            sim = simulate(rod, loads, N_NODES)
            if (not sim.converged or bend_angle_deg(sim.tangents) > MAX_BEND_DEG
                    or self_contact(sim.points_mm, sim.s_mm)):
                break
            frames.append(SequenceFrame(
                index=i, t_s=i / fps, sim=sim, true_s_mm=sim.load_s_mm.copy(),
                true_forces_mN=sim.forces_mN.reshape(-1, dim).copy(),
                true_normal_mN=sim.normal_mN.copy(), true_tangential_mN=sim.tangential_mN.copy(),
                true_track=ids))
        else:
            return Sequence(scenario=scenario, dim=dim, fps=float(fps), rod=rod,
                            ei_table=[(float(a), float(b)) for a, b in ei_table], mu=mu,
                            sliding="inserting" if slide > 0 else "retracting", frames=frames)
    raise RuntimeError(f"no valid {scenario!r} sequence in {max_tries} draws")


def make_sequences(seed: int, count: int, scenario: str, **kw: Any) -> list[Sequence]:
    """``count`` sequences drawn in turn from ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    return [make_sequence(scenario, rng, **kw) for _ in range(count)]
