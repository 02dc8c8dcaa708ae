"""Independent nonlinear forward simulator of a clamped–free Cosserat rod.

Model (the project's conventions): inextensible, unshearable rod of length L, arclength ``s``
measured from the distal tip (s = 0) to the clamped base (s = L), tangent ``t = dp/ds``
pointing tip → base, isotropic bending stiffness EI(s). The internal moment carried at
``s`` by the part distal to it is

    m(s) = Σ_{k: s̃_k < s} (p(s) − p̃_k) × F_k        [mN·mm]

and the rod bends as ``1000·EI(s)·(ω − ω0) = m_⊥`` with ``t' = ω × t`` (EI in N·mm²).
In 2D ω is the scalar ``κ = dθ/ds`` and ``t' = κ n`` with ``n = (−t_y, t_x)``.

Rest curvature (pre-shaped rods): in 2D ``κ0(s)``; in 3D ``ω0 = k1 d1 + k2 d2`` where
(d1, d2, t), ``d1 × d2 = t``, is the rod's rotation-minimizing (Bishop) frame,
parallel-transported from the base. *Assumption:* the rest curvature rides on that
twist-free frame, i.e. the rod never twists: a torsionally rigid rod (GJ → ∞) with a
twist-free rest shape. A real pre-shaped wire under loads with torque about its axis
twists and carries its rest curvature along; that is not modelled. It is exact in 2D,
for planar 3D cases and for straight rods (isotropic: twist does not bend). At the
base ``d1`` is ``Rod.base_normal`` projected ⊥ t, by default ``e_z`` projected (or
``e_y`` when t ∥ e_z), so a rod lying in the z = 0 plane has ``k1 ≡`` the 2D ``κ0`` and
``k2 > 0`` bends it toward +z.

Loads: *dead* loads are fixed global vectors; *contact* loads follow the deformed rod
(normal part along n in 2D, along the projected hint in 3D; tangential part along t).

This module shares no code with the linearized model. Numerical method (spectral
multi-domain collocation, Newton, load continuation): :mod:`rodforce.solver.simulate.core`; the
equations: :mod:`rodforce.solver.simulate.system`; input checks:
:mod:`rodforce.solver.simulate.spec`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rodforce.errors import InputError
from rodforce.solver.simulate import core
from rodforce.solver.simulate import system as system_mod
from rodforce.solver.simulate.spec import finite, parse_spec, prefixed, table, vector

__all__ = ["PointLoad", "Rod", "Simulation", "simulate", "simulate_from_dict"]


@dataclass(frozen=True)
class PointLoad:
    """A point load on the rod.

    Parameters
    ----------
    s_mm : float
        Arclength from the tip where it acts, ``0 <= s_mm < L``.
    kind : {"dead", "contact"}
        Dead: fixed global vector ``force_mN``. Contact: follows the deformed rod.
    force_mN : tuple of float, len dim, or None
        Dead-load vector (mN), global frame.
    normal_mN : float
        Contact normal part (mN): 2D signed along ``n = (−t_y, t_x)``; 3D along
        ``normal_direction`` projected ⊥ t (negative: opposite to it).
    tangential_mN : float
        Contact tangential part (mN) along the deformed tangent t (tip → base).
    normal_direction : tuple of 3 float or None
        3D contact only: global hint for the normal, ``normalize(dir − (dir·t) t)``.
    """

    s_mm: float
    kind: Literal["dead", "contact"] = "contact"
    force_mN: tuple[float, ...] | None = None
    normal_mN: float = 0.0
    tangential_mN: float = 0.0
    normal_direction: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "s_mm", finite(self.s_mm, "s_mm"))
        if self.kind not in ("dead", "contact"):
            raise InputError("kind", f"must be 'dead' or 'contact', got {self.kind!r}")
        if self.kind == "dead":
            if self.force_mN is None:
                raise InputError("force_mN", "is required for a dead load")
            object.__setattr__(self, "force_mN", vector(self.force_mN, "force_mN"))
        elif self.force_mN is not None:
            raise InputError("force_mN", "is only for dead loads; contact loads use normal_mN")
        object.__setattr__(self, "normal_mN", finite(self.normal_mN, "normal_mN"))
        object.__setattr__(self, "tangential_mN", finite(self.tangential_mN, "tangential_mN"))
        if self.normal_direction is not None:
            d = vector(self.normal_direction, "normal_direction", 3)
            if np.linalg.norm(d) == 0:
                raise InputError("normal_direction", "must be non-zero")
            object.__setattr__(self, "normal_direction", d)


@dataclass(frozen=True)
class Rod:
    """Rod geometry, stiffness and clamp.

    Parameters
    ----------
    length_mm : float
        L (mm).
    bending_stiffness_Nmm2 : float or sequence of (s_mm, EI)
        EI in N·mm²: a constant, or a table piecewise linear in s (sorted; a repeated s
        is a jump; constant beyond its ends).
    dim : {2, 3}
    base_position_mm : tuple or None
        Clamp position p(L) (mm); None: the origin.
    base_tangent : tuple or None
        t(L), tip → base; None: +x. Normalized. Unloaded straight tip at base − L·t.
    rest_curvature_per_mm : callable, table or None
        2D ``s -> κ0`` (n,) or rows ``(s, κ0)``; 3D ``s -> (n, 2)`` Bishop components
        ``(k1, k2)`` or rows ``(s, k1, k2)`` (piecewise linear, a repeated s is a jump),
        in 1/mm.
    breakpoints_mm : tuple of float
        Where a *callable* rest curvature has kinks or jumps (accuracy needs them).
    base_normal : tuple of 3 float or None
        3D: the Bishop director d1 at the base (projected ⊥ t); see module docstring.
    """

    length_mm: float = 200.0
    bending_stiffness_Nmm2: float | Sequence[tuple[float, float]] = 600.0
    dim: int = 2
    base_position_mm: tuple[float, ...] | None = None
    base_tangent: tuple[float, ...] | None = None
    rest_curvature_per_mm: Callable[[np.ndarray], np.ndarray] | Sequence | None = None
    breakpoints_mm: tuple[float, ...] = ()
    base_normal: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        length = finite(self.length_mm, "length_mm")
        if length <= 0:
            raise InputError("length_mm", f"must be positive, got {length}")
        object.__setattr__(self, "length_mm", length)
        if self.dim not in (2, 3):
            raise InputError("dim", f"must be 2 or 3, got {self.dim!r}")
        ei = self.bending_stiffness_Nmm2
        if np.isscalar(ei):
            v = finite(ei, "bending_stiffness_Nmm2")
            if v <= 0:
                raise InputError("bending_stiffness_Nmm2", f"must be positive, got {v}")
            object.__setattr__(self, "bending_stiffness_Nmm2", v)
        else:
            object.__setattr__(
                self, "bending_stiffness_Nmm2", table(ei, "bending_stiffness_Nmm2", 2, True)
            )
        pos = self.base_position_mm if self.base_position_mm is not None else (0.0,) * self.dim
        object.__setattr__(self, "base_position_mm", vector(pos, "base_position_mm", self.dim))
        tan = self.base_tangent
        if tan is None:
            tan = (1.0,) + (0.0,) * (self.dim - 1)
        tan = np.asarray(vector(tan, "base_tangent", self.dim))
        if np.linalg.norm(tan) == 0:
            raise InputError("base_tangent", "must be non-zero")
        object.__setattr__(self, "base_tangent", tuple(tan / np.linalg.norm(tan)))
        rc = self.rest_curvature_per_mm
        if rc is not None and not callable(rc):
            object.__setattr__(
                self, "rest_curvature_per_mm", table(rc, "rest_curvature_per_mm", self.dim)
            )
        object.__setattr__(
            self, "breakpoints_mm",
            tuple(finite(b, f"breakpoints_mm[{i}]") for i, b in enumerate(self.breakpoints_mm)),
        )
        if self.base_normal is not None:
            if self.dim != 3:
                raise InputError("base_normal", "is only used in 3D")
            object.__setattr__(self, "base_normal", vector(self.base_normal, "base_normal", 3))

    def stiffness_field(self) -> core.Field:
        ei = self.bending_stiffness_Nmm2
        rows = [(0.0, ei)] if np.isscalar(ei) else ei
        return core.Field(table=np.asarray(rows, dtype=float), ncomp=1)

    def rest_field(self) -> core.Field | None:
        rc, nc = self.rest_curvature_per_mm, self.dim - 1
        if rc is None:
            return None
        if callable(rc):
            return core.Field(func=rc, ncomp=nc, extra_breaks=self.breakpoints_mm)
        return core.Field(table=np.asarray(rc, dtype=float), ncomp=nc)

    def base_frame_d1(self) -> np.ndarray:
        t = np.asarray(self.base_tangent)
        cands = [self.base_normal] if self.base_normal is not None else []
        for c in [*cands, (0.0, 0.0, 1.0), (0.0, 1.0, 0.0)]:
            u = np.asarray(c, dtype=float) - np.dot(c, t) * t
            if np.linalg.norm(u) > 1e-8:
                return u / np.linalg.norm(u)
        raise InputError("base_normal", "must not be parallel to base_tangent")


@dataclass
class Simulation:
    """Equilibrium shape and loads, sampled at uniform arclength, tip → base.

    Attributes
    ----------
    s_mm : ndarray (n,)
        Arclength from the tip (mm), uniform, ``s[0] = 0``, ``s[-1] = L``.
    points_mm : ndarray (n, dim)
        Centerline (mm).
    tangents : ndarray (n, dim)
        Unit tangents dp/ds (tip → base).
    curvature_per_mm : ndarray (n,) in 2D, (n, 3) in 3D
        2D signed κ = dθ/ds (1/mm); 3D the bending Darboux vector ω ⊥ t, ``t' = ω × t``.
        At a jump of EI or κ0 a node takes the proximal (base-side) value.
    moment_mNmm : ndarray (n,) in 2D (z component), (n, 3) in 3D
        Internal moment Σ_{s̃_k < s} (p − p̃_k) × F_k (mN·mm).
    load_s_mm : ndarray (K,)
        Load arclengths (mm), input order.
    load_points_mm, forces_mN : ndarray (K, dim)
        Where each load acts on the deformed rod (mm) and its realized global vector (mN).
    normal_mN, tangential_mN : ndarray (K,)
        ``F·t`` at the load, and the rest: 2D signed along n, 3D magnitude.
    converged : bool
    continuation_steps : int
        Accepted load steps from λ = 0 to 1.
    residual : float
        Max |collocation residual| (rad / unit-vector components) of the last solve.
    message : str
    load_factor : float
        λ reached; < 1 only when not converged (the fields then describe that λ).
    """

    s_mm: np.ndarray
    points_mm: np.ndarray
    tangents: np.ndarray
    curvature_per_mm: np.ndarray
    moment_mNmm: np.ndarray
    load_s_mm: np.ndarray
    load_points_mm: np.ndarray
    forces_mN: np.ndarray
    normal_mN: np.ndarray
    tangential_mN: np.ndarray
    converged: bool
    continuation_steps: int
    residual: float
    message: str
    load_factor: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (lists of floats)."""
        forces = [
            {
                "s_mm": float(s),
                "position_mm": p.tolist(),
                "force_mN": f.tolist(),
                "normal_mN": float(fn),
                "tangential_mN": float(ft),
            }
            for s, p, f, fn, ft in zip(
                self.load_s_mm, self.load_points_mm, self.forces_mN, self.normal_mN,
                self.tangential_mN, strict=True,
            )
        ]
        return {
            "s_mm": self.s_mm.tolist(),
            "points_mm": self.points_mm.tolist(),
            "tangents": self.tangents.tolist(),
            "curvature_per_mm": self.curvature_per_mm.tolist(),
            "forces": forces,
            "converged": bool(self.converged),
            "continuation_steps": int(self.continuation_steps),
            "residual": float(self.residual),
            "load_factor": float(self.load_factor),
            "message": self.message,
        }


def _load_specs(rod: Rod, loads: Sequence[PointLoad]) -> list[system_mod.LoadSpec]:
    specs = []
    for i, ld in enumerate(loads):
        name = f"loads[{i}]"
        if not isinstance(ld, PointLoad):
            raise InputError(f"{name}", f"must be a PointLoad, got {type(ld).__name__}")
        if not 0.0 <= ld.s_mm < rod.length_mm:
            raise InputError(f"{name}.s_mm", f"must be in [0, length_mm={rod.length_mm:g}), "
                             f"got {ld.s_mm:g}")
        if ld.kind == "dead":
            vec = np.asarray(vector(ld.force_mN, f"{name}.force_mN", rod.dim))
            specs.append(system_mod.LoadSpec(s=ld.s_mm, dead=True, vec=vec))
            continue
        if rod.dim == 2:
            if ld.normal_direction is not None:
                raise InputError(f"{name}.normal_direction", "is only used in 3D")
            hint = np.zeros(2)
        else:
            if ld.normal_direction is None:
                if ld.normal_mN != 0.0:
                    raise InputError(f"{name}.normal_direction", "is required for a 3D contact "
                                     "load with a normal part")
                hint = np.asarray(rod.base_frame_d1())  # unused: fn = 0
            else:
                hint = np.asarray(ld.normal_direction)
        specs.append(system_mod.LoadSpec(s=ld.s_mm, dead=False, vec=hint, fn=ld.normal_mN,
                                   ft=ld.tangential_mN))
    return specs


def simulate(
    rod: Rod, loads: Sequence[PointLoad], n_nodes: int = 532, *, tol: float = 1e-10
) -> Simulation:
    """Nonlinear equilibrium of ``rod`` under ``loads``, sampled at ``n_nodes`` points.

    Parameters
    ----------
    rod : Rod
    loads : sequence of PointLoad
        At arbitrary arclengths (exact: each is a collocation domain end).
    n_nodes : int
        Output samples, uniform in s including both ends (>= 2).
    tol : float
        Newton tolerance on the max collocation residual (rad in 2D).

    Returns
    -------
    Simulation
        ``converged`` is False (with ``message``) if the continuation failed.

    Raises
    ------
    ValueError
        On bad input; the message names the field.
    """
    if not isinstance(rod, Rod):
        raise InputError("rod", f"must be a Rod, got {type(rod).__name__}")
    if isinstance(n_nodes, bool) or int(n_nodes) != n_nodes or n_nodes < 2:
        raise InputError("n_nodes", f"must be an integer >= 2, got {n_nodes!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise InputError("tol", f"must be a positive number, got {tol!r}")
    specs = _load_specs(rod, loads)
    ei_f, rest_f = rod.stiffness_field(), rod.rest_field()
    breaks = [ld.s for ld in specs] + ei_f.breakpoints + (rest_f.breakpoints if rest_f else [])
    grid = core.build_grid(rod.length_mm, breaks)
    ei = ei_f(grid, grid.s, grid.dom)[:, 0]
    k0 = rest_f(grid, grid.s, grid.dom) if rest_f is not None else None
    system = system_mod.RodSystem(
        grid, rod.dim, ei, k0, np.asarray(rod.base_position_mm), np.asarray(rod.base_tangent),
        rod.base_frame_d1() if rod.dim == 3 else None, specs,
    )
    x, info = core.continuation(system, tol)
    if not info.converged and rod.dim == 3:
        info.message += _degenerate_contacts(system, x, loads)
    return _assemble(rod, grid, system, x, info, int(n_nodes), ei_f, rest_f)


def _degenerate_contacts(system: system_mod.RodSystem, x: np.ndarray, loads) -> str:
    """Say which 3D contact loads lost their normal (tangent ∥ normal_direction)."""
    t = system.tangents(x)
    bad = []
    for k, (ld, spec) in enumerate(zip(loads, system.loads, strict=True)):
        if spec.dead or ld.normal_direction is None:
            continue
        tl = t[system.node[k]] / np.linalg.norm(t[system.node[k]])
        h = spec.vec / np.linalg.norm(spec.vec)
        if abs(float(np.dot(tl, h))) > np.cos(np.radians(5.0)):
            bad.append(f"loads[{k}]")
    if not bad:
        return ""
    return (f"; tangent within 5° of normal_direction at {', '.join(bad)}: the contact normal "
            "is undefined there (choose a direction closer to ⊥ the rod)")


def _assemble(rod, grid, system, x, info, n_nodes, ei_f, rest_f) -> Simulation:
    """Sample the collocation solution at the uniform output nodes."""
    s_out = np.linspace(0.0, rod.length_mm, n_nodes)
    e, dom = core.interpolation_matrix(grid, s_out)
    lam = info.load_factor
    p_nodes = system.positions(x)
    t_nodes = system.tangents(x)
    points = e @ p_nodes
    tang = e @ t_nodes
    if rod.dim == 2:
        th = e @ x
        tang = np.stack([np.cos(th), np.sin(th)], axis=1)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    load_s = np.array([ld.s for ld in system.loads])
    load_pts = np.array([p_nodes[n] for n in system.node]).reshape(-1, rod.dim)
    forces = system.forces(x, lam).reshape(-1, rod.dim)
    t_load = np.array([t_nodes[n] / np.linalg.norm(t_nodes[n]) for n in system.node])
    t_load = t_load.reshape(-1, rod.dim)
    tangential = np.sum(forces * t_load, axis=1)
    perp = forces - tangential[:, None] * t_load
    if rod.dim == 2:
        normal = perp[:, 1] * t_load[:, 0] - perp[:, 0] * t_load[:, 1]  # F·n
    else:
        normal = np.linalg.norm(perp, axis=1)
    # moments from the equilibrium formula at the output samples; at s = s̃_k the arm is 0
    m = np.zeros((n_nodes, 3))
    for k in range(len(load_s)):
        arm = (points - load_pts[k]) * (s_out > load_s[k])[:, None]
        f = forces[k]
        if rod.dim == 2:
            m[:, 2] += arm[:, 0] * f[1] - arm[:, 1] * f[0]
        else:
            m += np.cross(arm, f)
    inv_ei = 1.0 / (core.MN_PER_N * ei_f(grid, s_out, dom)[:, 0])
    k0 = rest_f(grid, s_out, dom) if rest_f is not None else None
    if rod.dim == 2:
        moment = m[:, 2]
        curv = moment * inv_ei + (k0[:, 0] if k0 is not None else 0.0)
    else:
        moment = m
        b = m * inv_ei[:, None]
        curv = b - np.sum(b * tang, axis=1, keepdims=True) * tang
        if system.rest:
            d1 = e @ x[3 * grid.n :].reshape(-1, 3)
            d1 -= np.sum(d1 * tang, axis=1, keepdims=True) * tang
            d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
            curv = curv + k0[:, 0:1] * d1 + k0[:, 1:2] * np.cross(tang, d1)
    return Simulation(
        s_mm=s_out, points_mm=points, tangents=tang, curvature_per_mm=curv,
        moment_mNmm=moment, load_s_mm=load_s, load_points_mm=load_pts, forces_mN=forces,
        normal_mN=normal, tangential_mN=tangential, converged=info.converged,
        continuation_steps=info.steps, residual=info.residual, message=info.message,
        load_factor=lam,
    )


def simulate_from_dict(spec: dict) -> Simulation:
    """Run :func:`simulate` from a JSON-style spec.

    ``{"rod": {"length_mm", "bending_stiffness_Nmm2": number or [[s, EI], ...], "dim",
    "base_position_mm", "base_tangent", "rest_curvature_per_mm": [[s, k], ...] (2D) or
    [[s, k1, k2], ...] (3D), "base_normal"}, "loads": [{"s_mm", "kind", "force_mN",
    "normal_mN", "tangential_mN", "normal_direction"}], "n_nodes": 532, "tol": 1e-10}``.
    Unknown keys are errors (a typo must not silently fall back to a default).

    Raises
    ------
    ValueError
        Naming the offending field, e.g. ``"loads[1].s_mm must be in [0, ...)"``.
    """
    rod_kw, loads_kw, n_nodes, tol = parse_spec(spec)
    rod = prefixed("rod", lambda: Rod(**rod_kw))
    loads = [prefixed(f"loads[{i}]", lambda kw=kw: PointLoad(**kw))
             for i, kw in enumerate(loads_kw)]
    return simulate(rod, loads, n_nodes, tol=tol)
