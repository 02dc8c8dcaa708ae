"""One calibration frame as a linear map from the compliance profile to its positions.

On a shape with nodes ``p_i`` and unit tangents ``t_i`` the known loads give each node the
bending vector (the rod model of :mod:`rodforce.solver.model.rod` with EI = 1 N·mm²)

    b_i = Σ_k λ_ik t_i × ((p̃_k − p_i) × F_k) / 1000        [1/mm per (N·mm²)⁻¹]

(``λ_ik = 1`` when load ``k`` is distal to node ``i``), and the rod bends as
``p''_i = c(s_i) b_i`` with the compliance ``c = 1/EI``. For a compliance that is linear in
its parameters, ``c(s) = Σ_j θ_j φ_j(s)``, two trapezoidal integrations from the anchor
node (``J²``) give the positions

    p_i = p_a + t_a (s_i − s_a) + Σ_j θ_j [J² (φ_j b)]_i,

linear in ``θ``: column ``j`` of the frame's design is ``J²(φ_j b)``. The anchor terms (and
the small arclength stretch of a smoothed noisy curve) are the model's nuisance, projected
out as in the force fit; ``b`` is rebuilt on the model-reconstructed shape until the
profile stops moving (re-linearization).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rodforce.errors import InputError
from rodforce.solver.calibrate.inputs import CalibrationFrame, check_on_wire
from rodforce.solver.model.preprocess import (
    Centerline,
    arclength,
    auto_window_mm,
    prepare,
)
from rodforce.solver.model.rod import Linearization, RodModel, double_integral
from rodforce.solver.problem import Anchor, Smoothing

UNIT_EI = np.array([[0.0, 1.0]])
"""The model is built with EI = 1 N·mm²: its curvature operator is then ``b``."""


class FrameSystem:
    """A prepared calibration frame: rod model (EI = 1 N·mm²), loads, data.

    Parameters
    ----------
    centerline : Centerline
        Tip first, preprocessed (:func:`rodforce.solver.model.preprocess.prepare`).
    s_loads : ndarray, shape (K,)
        Load arclengths (mm from the tip).
    forces : ndarray, shape (K, d)
        Load vectors (mN, the points' frame).
    anchor : Anchor
    tip_factor : float
        Standard deviation of where the smoothed curve puts the tip along the wire, per mm
        of point noise (:func:`tip_factor`): the loads' positions are uncertain by it.
    """

    def __init__(self, centerline: Centerline, s_loads: np.ndarray, forces: np.ndarray,
                 anchor: Anchor, tip_factor: float = 0.0):
        self.cl = centerline
        self.tip_factor = float(tip_factor)
        self.model = RodModel(centerline, UNIT_EI, anchor)
        self.s_loads = np.asarray(s_loads, dtype=float).reshape(-1)
        self.forces = np.asarray(forces, dtype=float).reshape(len(self.s_loads), -1)
        self.n, self.dim = centerline.raw_mm.shape
        self.rows = self.n * self.dim
        self.n_nuisance = self.model.n_anchor_params

    @property
    def s(self) -> np.ndarray:
        """Node arclengths (n,) mm."""
        return self.model.s

    def bending(self, lin: Linearization) -> np.ndarray:
        """``b`` (n, d) on ``lin``: ``p'' = c b`` for a compliance ``c`` in (N·mm²)⁻¹."""
        if len(self.s_loads) == 0:
            return np.zeros((self.n, self.dim))
        B = self.model.curvature_operator(lin, self.s_loads)  # (n, K, d, d)
        return np.einsum("ikab,kb->ia", B, self.forces)

    def columns(self, lin: Linearization, phi: np.ndarray,
                bend: np.ndarray | None = None) -> np.ndarray:
        """The design ``[J²(φ_j b)]_j`` (n*d, P), rows node-major, not projected.

        ``phi`` (n, P) is the basis at the nodes; ``bend`` a precomputed :meth:`bending`.
        """
        b = self.bending(lin) if bend is None else bend
        f = phi[:, :, None] * b[:, None, :]  # (n, P, d)
        P = double_integral(f, self.s, self.model.a)
        return P.transpose(0, 2, 1).reshape(self.rows, phi.shape[1])

    def data(self, lin: Linearization) -> tuple[np.ndarray, np.ndarray]:
        """``(y_r, offset)``: the measured points minus the known offset, projected
        (n*d,), and the offset (n*d,) (a known anchor's pose)."""
        off = self.model.offset(lin)
        return self.model.project(self.model.y - off), off

    def predict(self, X: np.ndarray, theta: np.ndarray, off: np.ndarray) -> np.ndarray:
        """Model positions (n, d) for the design ``X`` (not projected) and ``θ``, with the
        nuisance fitted to the data."""
        return self.model.predict(X, theta, off)

    def curvature_shape(self, lin: Linearization, c_nodes: np.ndarray,
                        bend: np.ndarray | None = None) -> np.ndarray:
        """``J²(c b)`` (n*d,) on ``lin`` for the compliance ``c_nodes`` (n,) at the nodes:
        the shape the loads give (anchor terms aside)."""
        b = self.bending(lin) if bend is None else bend
        return double_integral(c_nodes[:, None] * b, self.s, self.model.a).reshape(-1)

    def with_arclength(self, points_mm: np.ndarray) -> FrameSystem:
        """The same frame with its arclengths rescaled to the length of ``points_mm``
        (n, d), the model's reconstructed shape.

        The smoothed curve's residual wiggle stretches its arclength (≈ +0.05–0.1 % at
        0.1 mm noise), and the compliance found on stretched nodes is low by the square
        of the stretch (the curvature is a second derivative in s): 0.17 % too stiff on
        simulated frames. The model's shape has no wiggle; its length sets the scale (one
        factor: node by node, the parametrization along the curve is neutral in the fit
        and would only drift). A shape of no length (a fit gone wrong) keeps the old one.
        """
        total = float(arclength(points_mm)[-1])
        if not (np.isfinite(total) and total > 0):
            return self
        # The smoothed curve's tangents stay (the anchor's stretch and slide columns):
        # taken from the shape being fitted, they made the iteration oscillate.
        cl = replace(self.cl, s_mm=self.s * (total / float(self.s[-1])))
        return FrameSystem(cl, self.s_loads, self.forces, self.model.anchor, self.tip_factor)

    def slide_column(self, lin: Linearization, c_nodes: np.ndarray,
                     bend: np.ndarray | None = None) -> np.ndarray:
        """``∂p/∂δ`` (n*d,): the shape's change when every load slides by δ (mm) along the
        wire, ``J²(c ∂b/∂δ)`` with ``∂b_i/∂s̃_k = λ_ik t_i × (t̃_k × F_k) / 1000``."""
        if len(self.s_loads) == 0:
            return np.zeros(self.rows)
        m = self.model
        t = lin.tangents
        tk = m.tangents_at(lin, self.s_loads)
        lam = (self.s[:, None] > self.s_loads[None, :]).astype(float)
        tF = np.einsum("id,kd->ik", t, self.forces)
        tt = np.einsum("id,kd->ik", t, tk)
        db = (tk[None] * tF[..., None] - self.forces[None] * tt[..., None]) * lam[..., None]
        db = db.sum(1) * (c_nodes / 1000.0)[:, None]
        return double_integral(db, self.s, m.a).reshape(-1)


def prepare_frames(frames: tuple[CalibrationFrame, ...], anchor: Anchor,
                   smoothing: Smoothing) -> list[FrameSystem]:
    """A :class:`FrameSystem` per frame (points tip first as ``order`` says; ``auto`` is
    decided later by the data), each load checked against the prepared wire's length."""
    out = []
    for i, fr in enumerate(frames):
        pts = np.asarray(fr.points_mm, dtype=float)
        if fr.order == "base_to_tip":
            pts = pts[::-1]
        out.append(frame_system(pts, fr, anchor, smoothing, f"frames[{i}]"))
    return out


def frame_system(points_tip_first: np.ndarray, frame: CalibrationFrame, anchor: Anchor,
                 smoothing: Smoothing, prefix: str) -> FrameSystem:
    """The :class:`FrameSystem` of one frame's points, tip first (mm)."""
    try:
        cl = prepare(np.ascontiguousarray(points_tip_first), smoothing)
    except InputError as exc:
        raise InputError(f"{prefix}.{exc.field}", exc.problem) from None
    bad = np.flatnonzero(~np.all(np.isfinite(cl.tangents), axis=1))
    if len(bad):
        raise InputError(f"{prefix}.centerline.points", f"the centerline folds back on itself "
                         f"near point {bad[0]}; a rod cannot turn by 180°")
    for k, ld in enumerate(frame.loads):
        check_on_wire(float(ld.s_mm), cl.length_mm, f"{prefix}.loads[{k}].s_mm")
    s = np.array([float(ld.s_mm) for ld in frame.loads])
    f = np.array([np.asarray(ld.force_mN, dtype=float) for ld in frame.loads]).reshape(
        len(s), cl.dim)
    return FrameSystem(cl, s, f, anchor, tip_factor(cl, smoothing))


def tip_factor(cl: Centerline, smoothing: Smoothing) -> float:
    """How far (mm per mm of point noise, one standard deviation) the smoothed curve's
    first point may sit from the true tip along the wire: the Savitzky–Golay end fit's
    value at its first sample, ``√(e₀ᵀ (VᵀV)⁻¹ e₀)`` for its window of ``win`` samples
    (the window :func:`rodforce.solver.model.preprocess.smooth` takes). Arclength is
    counted from that point, so every load's position is uncertain by it (0.07–0.09 mm
    at 0.1 mm noise): at 100 mm from a load, 0.1 % of EI."""
    if smoothing.method == "none":
        return 1.0
    window = smoothing.window_mm
    if window is None:
        window = auto_window_mm(cl.raw_mm, cl.noise_sigma_mm)
    spacing = float(np.median(np.linalg.norm(np.diff(cl.raw_mm, axis=0), axis=1)))
    win = max(int(round(window / max(spacing, 1e-12))), smoothing.polyorder + 2)
    win = min(win + 1 - win % 2, len(cl.raw_mm))
    if win <= smoothing.polyorder:
        return 1.0
    V = np.vander(np.arange(win, dtype=float), smoothing.polyorder + 1, increasing=True)
    return float(np.sqrt(V[0] @ np.linalg.solve(V.T @ V, V[0])))
