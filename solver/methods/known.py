"""Method ``known``: the contact positions are given; constrained least squares.

The forces at the given arclengths that best fit the measured points under the friction
cone and the sliding rule, re-linearized on the model shape to a fixed point
(:func:`rodforce.solver.fit.support_fit.fit_support`).
"""

from __future__ import annotations

import time

import numpy as np

from rodforce.errors import InputError
from rodforce.solver.fit.support_fit import fit_support
from rodforce.solver.methods.common import (
    check_positions,
    friction_objects,
    register,
    result_from_fit,
)
from rodforce.solver.model.rod import RodModel
from rodforce.solver.problem import Problem, Result


@register("known")
def estimate_known(problem: Problem, model: RodModel, intervals: bool = True) -> Result:
    """The forces at the given positions; ``intervals=False`` leaves their intervals out
    (NaN), for a caller that only compares residuals."""
    t0 = time.perf_counter()
    pos = np.asarray(problem.contacts.known_positions_mm or (), dtype=float)
    if len(pos) == 0:
        raise InputError("contacts.known_positions_mm",
                         "method 'known' needs at least one position")
    check_positions(pos, model.cl.length_mm, "contacts.known_positions_mm")
    order = np.argsort(pos)
    if np.any(np.diff(pos[order]) <= 0):
        raise InputError("contacts.known_positions_mm", "positions must be distinct")
    friction, sliding = friction_objects(problem)
    fit = fit_support(model, pos[order], friction, sliding, problem.relinearize_iterations,
                      intervals=intervals)
    return result_from_fit(fit, model, "known", t0)
