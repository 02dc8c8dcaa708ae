"""The Cosserat rod model linearized around a shape (seed paper eqs. 1–2).

For a force ``F_k`` acting at arclength ``s̃_k`` (position ``p̃_k`` on the shape), the
internal moment at node ``i`` proximal to it is ``m_i = (p_i − p̃_k) × F_k``, and an
isotropic rod bends as ``p''_i = (m_i × t_i) / EI_i = t_i × ((p̃_k − p_i) × F_k) / EI_i``.
Evaluated on a fixed shape this is linear in ``F``: ``p''_i = B_ik F_k`` with
``B_ik = λ_ik (b tᵀ − (t·b) I) / EI_i`` and ``b = p̃_k − p_i``. Two trapezoidal
integrations from the anchor node (the paper's ``J²``) give positions:
``p_i = p_a + t_a (s_i − s_a) + [J² (B F + c)]_i`` where ``c`` is the rest-curvature
term of a pre-shaped instrument (constant in ``F``).

Units: s and p in mm, F in mN, EI in N·mm² (hence the factor 1000 mN/N).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace

import numpy as np

from rodforce.errors import InputError
from rodforce.solver import jit
from rodforce.solver.model.noise_model import FLOOR_MM, NoiseModel, Whitening
from rodforce.solver.model.preprocess import Centerline, arclength, smooth, unit_tangents
from rodforce.solver.model.rod_jit import design_nkd, position_jacobian_ndk
from rodforce.solver.problem import Anchor, Smoothing

MN_PER_N = 1000.0


def stiffness_at(table: np.ndarray, s_mm: np.ndarray) -> np.ndarray:
    """EI (N·mm²) at arclengths ``s_mm``, piecewise linear in the ``[s, EI]`` table,
    constant beyond its ends. ``table`` has shape (m, 2); m = 1 is a constant."""
    table = np.atleast_2d(np.asarray(table, dtype=float))
    if len(table) == 1:
        return np.full(np.shape(s_mm), table[0, 1])
    return np.interp(s_mm, table[:, 0], table[:, 1])


def cumtrapz0(f: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Cumulative trapezoidal integral along axis 0, starting at 0; same shape as f."""
    ds = np.diff(s).reshape((-1,) + (1,) * (f.ndim - 1))
    out = np.empty_like(f)
    out[0] = 0.0
    np.cumsum(0.5 * ds * (f[1:] + f[:-1]), axis=0, out=out[1:])
    return out


def double_integral(f: np.ndarray, s: np.ndarray, a: int) -> np.ndarray:
    """``[J² f]_i = ∫_{s_a}^{s_i} ∫_{s_a}^{u} f dv du`` by the trapezoidal rule.

    Parameters
    ----------
    f : ndarray, shape (n, ...)
        Second derivatives at the nodes (1/mm per unit of the trailing axes).
    s : ndarray, shape (n,)
        Node arclengths (mm), increasing.
    a : int
        Anchor node index, where the integral and its derivative vanish.
    """
    c1 = cumtrapz0(f, s)
    c2 = cumtrapz0(c1, s)
    shape = (-1,) + (1,) * (f.ndim - 1)
    return c2 - c2[a] - c1[a] * (s - s[a]).reshape(shape)


def single_integral(f: np.ndarray, s: np.ndarray, a: int) -> np.ndarray:
    """``∫_{s_a}^{s_i} f du`` by the trapezoidal rule; shape of f."""
    c1 = cumtrapz0(f, s)
    return c1 - c1[a]


def signed_curvature_2d(points: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Signed curvature (1/mm) of a planar curve, positive toward n = R(+90°) t."""
    d1 = np.gradient(points, s, axis=0, edge_order=2)
    d2 = np.gradient(d1, s, axis=0, edge_order=2)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    return cross / np.linalg.norm(d1, axis=1) ** 3


def bishop_frame(tangents: np.ndarray) -> np.ndarray:
    """Rotation-minimizing first director d1 (n, 3), parallel-transported from the base."""
    n = len(tangents)
    d1 = np.empty_like(tangents)
    tb = tangents[-1]
    seed = np.eye(3)[int(np.argmin(np.abs(tb)))]
    v = seed - tb * (seed @ tb)
    d1[-1] = v / np.linalg.norm(v)
    for i in range(n - 2, -1, -1):
        v = d1[i + 1] - tangents[i] * (d1[i + 1] @ tangents[i])
        d1[i] = v / np.linalg.norm(v)
    return d1


def bishop_curvature(points: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Curvature vector components (n, 2) in the Bishop frame, and d1 (n, 3)."""
    t = unit_tangents(points, s)
    d1 = bishop_frame(t)
    d2 = np.cross(t, d1)
    dt = np.gradient(t, s, axis=0, edge_order=2)
    omega = np.cross(t, dt)  # curvature vector, t' = omega x t
    return np.stack([np.einsum("ij,ij->i", omega, d1), np.einsum("ij,ij->i", omega, d2)], 1), d1


@dataclass
class Linearization:
    """A shape on which ``B`` is evaluated: node points (n, d) mm, unit tangents (n, d)."""

    points: np.ndarray
    tangents: np.ndarray


class RestCurvature:
    """The rest-curvature term ``c_i = ω0_i × t_i`` (1/mm) of a pre-shaped instrument.

    2D: ``ω0 = κ0(s) e_z`` with κ0 the signed curvature of the rest curve (exact).
    3D: ``ω0`` is carried by the rotation-minimizing (Bishop) frame of the shape, i.e.
    the instrument is taken to hold no twist; the roll between the rest curve's frame
    and the measured one is fitted once by matching curvature vectors.
    """

    def __init__(self, rest_points: np.ndarray, s_nodes: np.ndarray, measured: np.ndarray):
        rest = np.asarray(rest_points, dtype=float)
        s_rest = arclength(rest)
        rest_smooth = smooth(rest, Smoothing(window_mm=2.0))
        self.dim = rest.shape[1]
        # The rest curve is indexed from its own tip; clip beyond its length.
        s_eval = np.clip(s_nodes, 0.0, s_rest[-1])
        if self.dim == 2:
            kappa = signed_curvature_2d(rest_smooth, s_rest)
            self.kappa = np.interp(s_eval, s_rest, kappa)
        else:
            k_rest, _ = bishop_curvature(rest_smooth, s_rest)
            k_rest = np.stack([np.interp(s_eval, s_rest, k_rest[:, j]) for j in range(2)], 1)
            k_meas, _ = bishop_curvature(measured, s_nodes)
            # Roll angle phi maximizing sum k_meas . R(phi) k_rest (closed form).
            a = np.sum(k_meas * k_rest)
            b = np.sum(k_meas[:, 1] * k_rest[:, 0] - k_meas[:, 0] * k_rest[:, 1])
            phi = np.arctan2(b, a)
            c, sn = np.cos(phi), np.sin(phi)
            self.kappa = np.stack(
                [c * k_rest[:, 0] - sn * k_rest[:, 1], sn * k_rest[:, 0] + c * k_rest[:, 1]], 1
            )

    def term(self, lin: Linearization) -> np.ndarray:
        """``c`` at the nodes, shape (n, d), 1/mm."""
        t = lin.tangents
        if self.dim == 2:
            return self.kappa[:, None] * np.stack([-t[:, 1], t[:, 0]], 1)
        d1 = bishop_frame(t)
        d2 = np.cross(t, d1)
        omega0 = self.kappa[:, :1] * d1 + self.kappa[:, 1:] * d2
        return np.cross(omega0, t)


class RodModel:
    """Linear force-to-shape map on the nodes of one preprocessed centerline.

    Parameters
    ----------
    centerline : Centerline
        Nodes ``s`` (n,), data (the measured points) and the smoothed first shape.
    stiffness_table : ndarray, shape (m, 2)
        ``[s_mm, EI_Nmm2]``.
    anchor : Anchor
        ``free``: an affine term ``p_a + t_a (s − s_a)`` is estimated with the forces
        and projected out of the least-squares problem; ``known``: it is given, up to a
        slide of the measured curve along itself. Both modes also project out a small
        stretch of the arclength (see ``__init__``).
    rest_points_mm : ndarray, shape (r, d), optional
        Unloaded rest shape, tip to base.
    """

    def __init__(
        self,
        centerline: Centerline,
        stiffness_table: np.ndarray,
        anchor: Anchor,
        rest_points_mm: np.ndarray | None = None,
    ):
        self.cl = centerline
        self.s = centerline.s_mm
        self.n, self.dim = centerline.raw_mm.shape
        self.ei = stiffness_at(stiffness_table, self.s)
        self.inv_ei = 1.0 / (MN_PER_N * self.ei)  # 1/(mN mm^2)
        self.anchor = anchor
        self.a = self.n - 1 if anchor.at == "base" else 0
        self.y = centerline.raw_mm.reshape(-1)
        self.rest = (
            RestCurvature(rest_points_mm, self.s, centerline.smooth_mm)
            if rest_points_mm is not None
            else None
        )
        d = self.dim
        eye = np.eye(d)
        # Affine anchor columns G (n*d, 2d): position, then tangent times (s - s_a).
        G = np.concatenate(
            [np.tile(eye, (self.n, 1)), np.kron((self.s - self.s[self.a])[:, None], eye)], 1
        )
        self.G = G
        if anchor.mode == "free":
            self.theta_known = None
            self.N = G
        else:
            if anchor.position_mm is None or anchor.tangent is None:
                raise InputError("anchor", "'known' needs position_mm and tangent")
            t = np.asarray(anchor.tangent, dtype=float)
            t = t / np.linalg.norm(t)
            self.theta_known = np.concatenate([np.asarray(anchor.position_mm, dtype=float), t])
            # Where along the wire the measured curve starts is uncertain by the smoothing
            # error at its ends (~0.05 mm at 0.1 mm noise), which shifts every s against
            # the clamp: a slide of the curve along itself absorbs it.
            self.N = centerline.tangents.reshape(-1, 1)
        # Arclength measured on a smoothed noisy curve is off in scale too (about +0.05 %
        # at 0.1 mm noise): s -> s (1 + eps) moves each node by eps (s - s_a) t. With a
        # known anchor this nuisance cut the mean error of three-force frames from 6.6 %
        # to 2.8 % (forces >= 50 mN, 0.1 mm noise).
        stretch = ((self.s - self.s[self.a])[:, None] * centerline.tangents).reshape(-1, 1)
        self.N = np.concatenate([self.N, stretch], 1)
        self.noise: NoiseModel | None = None
        self.whitening: Whitening | None = None
        self.Q, _ = np.linalg.qr(self.N)

    def with_noise(self, noise: NoiseModel, whitening: Whitening | None) -> RodModel:
        """This model fitted under the error model ``noise``: every row-space quantity
        (data, design, nuisance) is whitened by ``whitening``
        (:mod:`rodforce.solver.model.noise_model`), so least squares are generalized
        least squares, and the noise the methods see is the white part σ_w. A copy;
        ``self`` is unchanged."""
        out = copy.copy(self)
        out.noise = noise
        out.whitening = whitening
        if whitening is not None:
            out.cl = replace(self.cl, noise_sigma_mm=max(float(noise.white_mm), FLOOR_MM))
            out.Q, _ = np.linalg.qr(whitening.apply(self.N))
        return out

    def whiten(self, M: np.ndarray) -> np.ndarray:
        """``W M`` for node-major rows (n*d, ...): the error model's whitening (identity
        for white noise; a new array otherwise)."""
        return M if self.whitening is None else self.whitening.apply(M)

    @property
    def n_anchor_params(self) -> int:
        """Nuisance parameters projected out: the anchor (2d free, a slide along the curve
        when known) and an arclength stretch."""
        return int(self.N.shape[1])

    def first_linearization(self) -> Linearization:
        return Linearization(self.cl.smooth_mm.copy(), self.cl.tangents.copy())

    def points_at(self, lin: Linearization, s_forces: np.ndarray) -> np.ndarray:
        """Positions (K, d) on the linearization shape at arclengths ``s_forces``."""
        return np.stack(
            [np.interp(s_forces, self.s, lin.points[:, j]) for j in range(self.dim)], 1
        )

    def tangents_at(self, lin: Linearization, s_forces: np.ndarray) -> np.ndarray:
        """Unit tangents (K, d) on the linearization shape at ``s_forces``."""
        t = np.stack([np.interp(s_forces, self.s, lin.tangents[:, j]) for j in range(self.dim)], 1)
        return t / np.linalg.norm(t, axis=1, keepdims=True)

    def curvature_operator(self, lin: Linearization, s_forces: np.ndarray) -> np.ndarray:
        """``B`` of eq. (1): shape (n, K, d, d), with ``p''_i = Σ_k B[i, k] @ F_k`` (1/mm)."""
        t = lin.tangents  # (n, d)
        b = self.points_at(lin, s_forces)[None, :, :] - lin.points[:, None, :]  # (n, K, d)
        lam = (self.s[:, None] > np.asarray(s_forces)[None, :]).astype(float)  # (n, K)
        tb = np.einsum("id,ikd->ik", t, b)
        B = b[..., :, None] * t[:, None, None, :]
        idx = np.arange(self.dim)
        B[..., idx, idx] -= tb[..., None]
        return B * (lam * self.inv_ei[:, None])[..., None, None]

    def position_jacobian_s(
        self, lin: Linearization, s_forces: np.ndarray, forces: np.ndarray
    ) -> np.ndarray:
        """∂p/∂s̃_k (n*d, K): moving force k along the shape moves p̃ by t̃ ds̃.

        The step λ adds nothing because the moment vanishes at the force itself.
        """
        t = lin.tangents
        tk = self.tangents_at(lin, s_forces)  # (K, d)
        if jit.CACHED:  # the compiled pass, the same numbers (rod_jit)
            return position_jacobian_ndk(
                self.s, self.a, t, self.inv_ei, tk, np.asarray(s_forces, dtype=float),
                np.ascontiguousarray(forces, dtype=float)).reshape(self.n * self.dim, -1)
        lam = (self.s[:, None] > np.asarray(s_forces)[None, :]).astype(float)
        # d p''_i / d s̃_k = t_i x (t̃_k x F_k) / EI_i = (t̃ (t.F) - F (t.t̃)) / EI
        tF = np.einsum("id,kd->ik", t, forces)
        tt = np.einsum("id,kd->ik", t, tk)
        dpp = tk[None] * tF[..., None] - forces[None] * tt[..., None]
        dpp *= (lam * self.inv_ei[:, None])[..., None]
        J = double_integral(dpp, self.s, self.a)  # (n, K, d)
        return J.transpose(0, 2, 1).reshape(self.n * self.dim, -1)

    def design(self, lin: Linearization, s_forces: np.ndarray) -> np.ndarray:
        """``A`` of eq. (2): shape (n*d, K*d), positions (mm) per force component (mN)."""
        s_forces = np.asarray(s_forces, dtype=float)
        if jit.CACHED:  # the compiled pass, the same numbers (rod_jit)
            return design_nkd(self.s, self.a, lin.tangents, lin.points, self.inv_ei,
                              self.points_at(lin, s_forces), s_forces
                              ).reshape(self.n * self.dim, -1)
        B = self.curvature_operator(lin, s_forces)
        P = double_integral(B, self.s, self.a)  # (n, K, d, d)
        K = P.shape[1]
        return P.transpose(0, 2, 1, 3).reshape(self.n * self.dim, K * self.dim)

    def offset(self, lin: Linearization) -> np.ndarray:
        """The part of the positions that does not depend on F, (n*d,) mm:
        the rest-curvature term and, with a known anchor, the anchor's affine term."""
        off = np.zeros(self.n * self.dim)
        if self.rest is not None:
            off += double_integral(self.rest.term(lin), self.s, self.a).reshape(-1)
        if self.theta_known is not None:
            off += self.G @ self.theta_known
        return off

    def project(self, M: np.ndarray) -> np.ndarray:
        """Whiten rows of ``M`` (n*d, ...) and remove the nuisance (anchor) directions."""
        M = self.whiten(M)
        return M - self.Q @ (self.Q.T @ M)

    def nuisance(self, A: np.ndarray, x: np.ndarray, off: np.ndarray) -> np.ndarray:
        """Nuisance parameters (free: ``[p_a, t_a]``; known: the shift) fitting x
        (generalized least squares under the error model)."""
        theta, *_ = np.linalg.lstsq(self.whiten(self.N), self.whiten(self.y - off - A @ x),
                                    rcond=None)
        return theta

    def predict(self, A: np.ndarray, x: np.ndarray, off: np.ndarray) -> np.ndarray:
        """Model positions (n, d) mm for stacked forces ``x`` (K*d,) mN."""
        return (A @ x + off + self.N @ self.nuisance(A, x, off)).reshape(self.n, self.dim)

    def relinearize(self, points: np.ndarray) -> Linearization:
        """A new linearization on model-reconstructed node positions (n, d)."""
        return Linearization(points, unit_tangents(points, self.s))
