"""Stiffness calibration: a wire's bending stiffness profile ``EI(s)`` from frames with known
loads (``POST /v1/calibrate``, ``rodforce calibrate``, :func:`rodforce.calibrate`).

On a frame's shape (nodes ``p_i``, tangents ``t_i``, arclength ``s`` from the tip) the known
loads ``F_k`` at ``s̃_k`` give the internal moment ``m_i = Σ_k λ_ik (p̃_k − p_i) × F_k`` (only
loads distal to node ``i``), and the rod bends as ``p''_i = c(s_i) (m_i × t_i)/1000`` with the
compliance ``c = 1/EI`` in (N·mm²)⁻¹. The curvature is linear in ``c``: with
``c(s) = Σ_j θ_j φ_j(s)`` and two integrations from the anchor,

    p_i = p_a + t_a (s_i − s_a) + Σ_j θ_j [J² (φ_j b)]_i,   b_i = (m_i × t_i)/1000,

and the anchor's ``p_a, t_a`` are extra linear unknowns per frame (``free``; a known clamp:
given). The fit is a small positive least-squares problem over all frames, re-linearized on
the model-reconstructed shapes to a fixed point, like the force fit.

- :mod:`.inputs` — the plain inputs and their checks; :mod:`.frames` — one frame's design;
- :mod:`.profiles` — constant, soft tip (length by profile likelihood), table (smoothness
  penalty, GCV); :mod:`.fit` — the fixed point and the orientation;
- :mod:`.intervals` — the covariance at the fixed point; :mod:`.run` — :func:`calibrate`;
- :mod:`.result` — what it returns.
"""

from rodforce.solver.calibrate.inputs import (
    CalibrationFrame,
    CalibrationProblem,
    Load,
    ProfileSpec,
)
from rodforce.solver.calibrate.result import Calibration, CalibrationFit, FrameFit, ProfileResult
from rodforce.solver.calibrate.run import calibrate

__all__ = ["Calibration", "CalibrationFit", "CalibrationFrame", "CalibrationProblem",
           "FrameFit", "Load", "ProfileResult", "ProfileSpec", "calibrate"]
