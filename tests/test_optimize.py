"""Short regression runs of the optimiser and its stopping rule."""

import numpy as np
import pytest

from dea_fenicsx import config, levelset
from dea_fenicsx.analysis import Problem
from dea_fenicsx.optimize import HISTORY_FIELDS, Optimizer, initial_design


def _cfg(case="case1", **opt):
    cfg = config.load(case)
    return config.replace(
        cfg,
        mesh_n=12,
        grid_n=41,
        smoothing=1.5e-3,
        optimization={**cfg.optimization, **opt},
    )


@pytest.fixture(scope="module")
def case1_run():
    problem = Problem.build(_cfg())
    return Optimizer(problem).run(max_iter=12)


def test_short_run_improves_objective_and_keeps_area(case1_run):
    h = case1_run.history
    assert len(h) == 12 and set(HISTORY_FIELDS) <= set(h[0])
    assert [r["iteration"] for r in h] == list(range(12))
    J = np.array([r["objective_mm"] for r in h])
    # the symmetric holes pattern starts at J = 0 (to the warm solves' residual tolerance,
    # warm_atol = 1e-7 N: ~1e-9 mm); the optimiser pushes O towards +x
    assert abs(J[0]) < 1e-7
    assert J[-1] > 2.0 and np.all(np.diff(J[:6]) > 0)
    f = np.array([r["area_fraction"] for r in h])
    assert np.all(np.abs(f - 0.45) < 0.02)
    assert case1_run.intuitive["objective_mm"] == pytest.approx(6.2, abs=0.3)
    assert case1_run.reason == "maximum iterations" and not case1_run.converged


def test_initial_design_matches_area_fraction():
    for case in ["case1", "case2", "case3"]:
        cfg = config.load(case)
        grid = levelset.Grid.square(cfg.half, cfg.grid_n)
        for initial in ["holes", "circles"]:
            c = config.replace(cfg, optimization={**cfg.optimization, "initial": initial})
            frac = levelset.exact_area(initial_design(c, grid), grid) / cfg.side**2
            covered = cfg.area_fraction if initial == "circles" else 1 - cfg.area_fraction
            if covered > np.pi * 0.45**2:
                # disks (holes) of a 6 x 6 array cannot cover more without touching: the
                # radius is capped and the area fraction misses f on the safe side
                assert abs(frac - cfg.area_fraction) < 0.05
            else:
                assert frac == pytest.approx(cfg.area_fraction, abs=0.01), (case, initial)


def test_velocity_is_a_descent_direction_and_grows_with_multiplier():
    problem = Problem.build(_cfg())
    opt = Optimizer(problem)
    phi = initial_design(problem.cfg, problem.grid) - 1e-3 * problem.grid.X / 0.02
    problem.solve(phi)
    J, frac, c, gJ, gA = opt._evaluate(phi, 6e-3)
    vn = opt.velocity(phi, gJ, 0.0, 0.0, c)
    assert np.abs(vn).max() <= 1.0
    # first-order change of J along the motion dphi = |grad phi| V_n is negative
    assert np.sum(gJ * vn) < 0
    # a large positive multiplier shrinks the electrode everywhere on the interface
    band = gA > 0.25 * gA.max()
    assert np.all(opt.velocity(phi, gJ, 50.0, 0.0, c)[band] < 0)


def test_stopping_rule():
    opt = Optimizer.__new__(Optimizer)
    opt.cfg = _cfg(min_iter=10, rel_tol=1e-3)
    flat = [{"objective_mm": 5.0 + 1e-5 * k} for k in range(12)]
    assert opt._converged(flat, 0.451)
    assert not opt._converged(flat, 0.47)  # area off by more than 1 % of f
    assert not opt._converged(flat[:8], 0.451)  # before min_iter
    rising = [{"objective_mm": 5.0 + 0.1 * k} for k in range(12)]
    assert not opt._converged(rising, 0.451)
