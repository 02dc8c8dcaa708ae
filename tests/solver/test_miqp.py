"""The mixed-integer formulation (SCIP via CVXPY) against the exact support search.

Two independent routes to the same optimum on small grids: binaries with big-M rows
solved by a general branch and cut, versus enumeration with least-squares bounds and
exact face solves. Grids are small (SCIP takes seconds where the search takes
milliseconds).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rodforce.constraints import ConstraintSet
from rodforce.solver.evaluation.runs import problem_from_case
from rodforce.solver.fit.batch_qp import local_frames
from rodforce.solver.methods.estimate import build_model, estimate
from rodforce.solver.model.design import build_grid_system
from rodforce.solver.model.grid import candidate_grid
from rodforce.solver.problem import Contacts, Friction
from rodforce.solver.search.bounds import LocalGram
from rodforce.solver.search.branch_bound import enumerate_bounds, search_size
from rodforce.solver.search.miqp import SCIP_PARAMS, big_m, solve_miqp

pytestmark = pytest.mark.slow  # long: live servers, fuzzing, SCIP


def _setup(case, seed, spacing_mm, sliding="unknown", k_max=2):
    rng = np.random.default_rng(seed)
    p = problem_from_case(case, case.noisy_points(0.1, rng), method="global")
    p = dataclasses.replace(
        p, friction=Friction(case.mu, sliding),
        contacts=Contacts(max_forces=k_max, min_forces=1, search_range_mm=(0.0, 140.0),
                          grid_spacing_mm=spacing_mm))
    model = build_model(p)
    cs = ConstraintSet.from_problem(p, model.cl.length_mm)
    return p, cs, build_grid_system(model, candidate_grid(cs.search_range, spacing_mm))


@pytest.mark.parametrize("seed, sliding, K, spacing", [
    (0, "unknown", 1, 7.0), (0, "unknown", 2, 7.0), (1, "inserting", 2, 10.0),
    (2, "unknown", 2, 7.0),
])
def test_scip_and_exact_search_reach_the_same_optimum(cases, seed, sliding, K, spacing):
    case = cases(111, 3, "planar")[seed]
    _, cs, gs = _setup(case, seed, spacing, sliding, K)
    local = LocalGram.build(gs.H, gs.g, gs.tangents)
    exact = search_size(gs, K, cs, enumerate_bounds(gs, cs, (K,), local)[K])
    mi = solve_miqp(gs, cs, K, time_limit_s=120.0, scip_params=SCIP_PARAMS)
    assert mi.status == "optimal"
    assert np.array_equal(mi.support, exact.support)
    assert mi.rss == pytest.approx(exact.rss, rel=1e-6)
    # SCIP's dual bound certifies the exact search's optimum (up to SCIP's tolerances).
    assert mi.lower_bound <= exact.rss + 1e-5 * exact.rss
    assert mi.lower_bound >= exact.rss - 1e-4 * exact.rss


def test_big_m_is_a_valid_bound(cases) -> None:
    """The exact optimum's normal parts sit inside the big-M box."""
    for seed, case in enumerate(cases(112, 3, "planar")):
        _, cs, gs = _setup(case, seed, 5.0)
        Mb = big_m(gs, cs, [1, 2])
        local = LocalGram.build(gs.H, gs.g, gs.tangents)
        bounds = enumerate_bounds(gs, cs, (1, 2), local)
        for K in (1, 2):
            out = search_size(gs, K, cs, bounds[K])
            F = out.x.reshape(K, 2)
            normal = np.einsum("kd,kd->k", F, local_frames(gs.tangents[out.support])[:, :, 1])
            assert np.all(np.abs(normal) < Mb[out.support])


def test_estimate_with_scip_matches_exact(cases) -> None:
    case = cases(111, 3, "planar")[0]
    p, _, _ = _setup(case, 0, 10.0)
    exact = estimate(p)
    # a margin that holds on a loaded machine (unloaded: about 5 s)
    scip = estimate(dataclasses.replace(p, solver="scip", time_limit_ms=300_000.0))
    assert scip.backend == "scip" and scip.status == "optimal"
    assert [round(f.s_mm, 6) for f in scip.forces] == [round(f.s_mm, 6) for f in exact.forces]
    for row in scip.certificate["by_count"]:
        assert row["status"] == "optimal" and row["nodes"] >= 1


def test_scip_path_is_2d_only(cases) -> None:
    case = cases(113, 1, "3d")[0]
    p = problem_from_case(case, case.sim.points_mm, method="global", max_forces=1)
    with pytest.raises(ValueError, match="^centerline.points"):
        estimate(dataclasses.replace(p, solver="scip"))
