"""Short regression runs of the optimiser, its constraint handling and its stopping rule."""

import numpy as np
import pytest

from dea_fenicsx import config, levelset
from dea_fenicsx.optim import (
    HISTORY_CSV,
    HISTORY_FIELDS,
    Optimizer,
    area_ok,
    history_csv,
    initial_design,
    step,
)
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.stopping import Ladder, StopRule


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
def case1_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    problem = Problem.build(_cfg())
    return Optimizer(problem).run(max_iter=12, out=out), out


def test_short_run_improves_objective_and_holds_area(case1_run):
    run, _ = case1_run
    h = run.history
    assert len(h) == 12 and set(HISTORY_FIELDS) <= set(h[0])
    assert [r["iteration"] for r in h] == list(range(12))
    J = np.array([r["objective_mm"] for r in h])
    # the symmetric holes pattern starts at J = 0 (to the warm solves' residual tolerance,
    # warm_atol = 1e-7 N: ~1e-9 mm); the optimiser pushes O towards +x
    assert abs(J[0]) < 1e-7
    assert J[-1] > 4.0 and np.all(np.diff(J[:6]) > 0)
    f = np.array([r["area_fraction"] for r in h])
    # every accepted iterate after the first (the initial holes) has its sharp area within
    # 0.5 % of f: the projection holds it (to 1e-3 of area_tol), not a penalty, and a
    # reinitialisation that moved it further is shifted back
    assert np.all(np.abs(f[1:] - 0.45) <= 0.005 * 0.45)
    assert run.intuitive["objective_mm"] == pytest.approx(6.2, abs=0.3)
    assert all(r["move_mm"] <= 0.5 + 1e-12 for r in h)


def test_snapshot_rows_follow_the_runs_snapshot_interval(case1_run, tmp_path):
    run, _ = case1_run
    assert run.snapshot_rows() == [0, 5, 10] and len(run.snapshots) == 3
    opt = Optimizer(Problem.build(_cfg()))
    other = opt.run(max_iter=5, snapshot_every=2, out=tmp_path)
    assert other.snapshot_rows() == [0, 2, 4] and len(other.snapshots) == 3
    # resumed with another interval: the checkpoint keeps the earlier snapshots' rows
    resumed = opt.run(max_iter=9, snapshot_every=3, out=tmp_path, resume=True)
    assert resumed.snapshot_rows() == [0, 2, 4, 6] and len(resumed.snapshots) == 4
    np.testing.assert_array_equal(resumed.snapshots[2], other.snapshots[2])


def test_history_csv_grows_with_the_run(case1_run):
    run, out = case1_run
    assert (out / HISTORY_CSV).read_text() == history_csv(run.history)


def test_small_run_converges_with_area_band():
    """The regression guard of the oscillation: converged, area in its band, J settled."""
    runs = {}
    for mode in ("equal", "at-most"):
        cfg = _cfg(area_constraint=mode, max_iter=400)
        runs[mode] = run = Optimizer(Problem.build(cfg)).run()
        assert run.converged, (mode, run.reason, run.iterations)
        assert run.iterations <= 400
        f = np.array([r["area_fraction"] for r in run.history])
        J = np.array([r["objective_mm"] for r in run.history])
        assert area_ok(f[-1], cfg), (mode, f[-1])
        # settled: the last 10 iterations within 1 % in area and 0.2 % in J (this coarse
        # problem stops on a stalled step after ~30 iterations, before a 50-iteration window)
        tail = slice(-10, None)
        assert np.all(np.abs(f[tail] - f[-1]) <= 0.01 * f[-1]), mode
        assert np.all(np.abs(J[tail] - J[-1]) <= 0.002 * abs(J[-1])), mode
        assert J[-1] > 0.9 * run.intuitive["objective_mm"], mode
    # "at-most" continues from the "equal" run's settled design: the same history up to
    # there, then a design at least as good with an area at most f
    equal, at_most = runs["equal"].history, runs["at-most"].history
    assert len(at_most) > len(equal)
    assert at_most[: len(equal) - 1] == [
        {**r, "step_s": a["step_s"]} for r, a in zip(equal[:-1], at_most, strict=False)
    ]
    assert runs["at-most"].best_objective_mm >= runs["equal"].best_objective_mm
    # with the continuation, the last phase (the narrower smoothing) holds the area the
    # "at-most" run settled at, below f
    cfg = _cfg(area_constraint="at-most", max_iter=500, smoothing_continuation=0.5)
    sharper = Optimizer(Problem.build(cfg)).run()
    assert sharper.converged
    h = sharper.history
    assert [r["objective_mm"] for r in h[: len(at_most)]] == [r["objective_mm"] for r in at_most]
    assert np.all(np.array([r["smoothing_mm"] for r in h[len(at_most) :]]) == 0.75)
    f = np.array([r["area_fraction"] for r in h[len(at_most) :]])
    assert f[0] < 0.44 and np.all(np.abs(f - f[0]) <= 1e-3 * f[0])


def test_projection_holds_the_area_and_at_most_keeps_lambda_nonnegative():
    cfg = _cfg()
    problem = Problem.build(cfg)
    optimizer = Optimizer(problem)
    opt = optimizer.projection
    grid = problem.grid
    phi = levelset.reinitialize(initial_design(cfg, grid) - 1e-3 * grid.X / 0.02, grid)
    _, J, g = optimizer.objective.voltages.solve(phi)
    gJ = g / 6e-3
    density = opt.density(phi, gJ)
    moved, lam, motion = opt.project(phi, density, 4e-4, 0.0)
    assert opt.area_fraction(moved) == pytest.approx(0.45, rel=1e-5)
    assert 0 < motion <= 4e-4
    # the step's first-order change of J on the area-preserving motion is a decrease
    assert np.sum(gJ * (moved - phi)) < 0
    at_most = step.ProjectedStep(cfg, grid)  # the step of an "at-most" phase
    at_most.at_most = True
    shrunk = levelset.reinitialize(phi - 2e-3, grid)  # well below f: no multiplier needed
    moved, lam, _ = at_most.project(shrunk, opt.density(shrunk, gJ), 4e-4, 0.3)
    assert lam == 0.0 and at_most.area_fraction(moved) < 0.45
    grown = levelset.reinitialize(phi + 3e-4, grid)
    assert at_most.area_fraction(grown) > 0.47
    moved, lam, _ = at_most.project(grown, opt.density(grown, gJ), 1e-3, 0.0)
    assert lam > 0.0 and at_most.area_fraction(moved) == pytest.approx(0.45, rel=1e-5)


def test_multiplier_search_takes_about_three_advections_from_the_area_model():
    """The first trial multiplier is the root of the first-order area model (no advection),
    the second that model shifted by the first trial's error: on the default grid spacing a
    step reaches the area to its tolerance with about 3 advections (the bracket grown from
    the previous multiplier took 5-9 on these steps, 39 in all; with the tolerance at 1e-4
    of ``area_tol * f`` 3-4 each, 23 in all)."""
    cfg = config.replace(_cfg(), grid_n=81, smoothing=0.5e-3)
    problem = Problem.build(cfg)
    optimizer = Optimizer(problem)
    opt = optimizer.projection
    grid = problem.grid
    advections = []
    move = opt.move

    def counted(*args):
        advections[-1] += 1
        return move(*args)

    opt.move = counted
    tol = step.SEARCH_RTOL * cfg.optimization["area_tol"] * 0.45
    phi = levelset.reinitialize(initial_design(cfg, grid) - 1e-3 * grid.X / 0.02, grid)
    lam, dt = 0.0, 4e-4
    for _ in range(6):
        _, J, g = optimizer.objective.voltages.solve(phi)
        frac, gJ = opt.area_fraction(phi), g / 6e-3
        density = opt.density(phi, gJ)
        model = opt.area_model(phi, density, dt)
        guess = opt._model_root(model, 0.45 - frac, lam, opt.saturation(density))
        advections.append(0)
        moved, lam, _ = opt.project(phi, density, dt, lam)
        assert abs(opt.area_fraction(moved) - 0.45) <= tol
        assert abs(guess - lam) < 0.02, (guess, lam)  # the model alone: within 0.02
        phi = levelset.reinitialize(moved, grid)
    assert max(advections) <= 5 and sum(advections) <= 26, advections  # 3-4 when written
    # a step too short to restore the area (0.5 % too large, 1 um of motion): the closest
    # area, at a multiplier where every speed is saturated, found without a bracket search
    # (which took 21 advections out to lam = 5e5)
    grown = levelset.reinitialize(phi + 1e-4, grid)
    before = opt.area_fraction(grown)
    assert before > 0.45 * 1.005
    advections.append(0)
    moved, lam, motion = opt.project(grown, opt.density(grown, gJ), 1e-6, lam)
    assert advections[-1] <= 2 and 0 < lam <= opt.saturation(opt.density(grown, gJ))
    # it shrinks everywhere at nearly the full speed: by the motion times the perimeter
    perimeter = levelset.smoothed_area_gradient(grown, grid, cfg.smoothing).sum()
    shrunk = (before - opt.area_fraction(moved)) * cfg.side**2
    assert motion == pytest.approx(1e-6, rel=2e-3)
    assert shrunk == pytest.approx(motion * perimeter, rel=0.05)


def test_a_rejected_trial_costs_no_adjoint():
    """The acceptance test needs J alone: the adjoint is solved for accepted designs only."""
    opt = Optimizer(Problem.build(_cfg()))
    accept, adjoint = opt.acceptance.accept, opt.adjoint.design_gradient
    calls = {"accept": 0, "adjoint": 0}

    def rejecting(*args):
        calls["accept"] += 1
        return accept(*args) and calls["accept"] not in (3, 4, 7)

    def counted(*args, **kwargs):
        calls["adjoint"] += 1
        return adjoint(*args, **kwargs)

    opt.acceptance.accept, opt.adjoint.design_gradient = rejecting, counted
    run = opt.run(max_iter=8)
    assert run.iterations == 8 and run.rejected >= 3
    assert calls["adjoint"] == run.iterations


def test_augmented_lagrangian_stays_available():
    cfg = _cfg(method="augmented-lagrangian")
    run = Optimizer(Problem.build(cfg)).run(max_iter=8)
    assert run.iterations == 8 and run.reason == "maximum iterations"
    assert run.history[-1]["objective_mm"] > 2.0
    assert run.history[-1]["penalty"] > run.history[0]["penalty"]  # eq. 18: xi grows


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


def test_intuitive_initial_design_is_the_same_area_intuitive():
    from dea_fenicsx.cases import intuitive_same_area

    cfg = _cfg(initial="intuitive")
    grid = levelset.Grid.square(cfg.half, cfg.grid_n)
    phi = initial_design(cfg, grid)
    np.testing.assert_array_equal(phi, intuitive_same_area(cfg, grid))
    assert levelset.exact_area(phi, grid) == pytest.approx(0.45 * cfg.side**2, rel=1e-5)


def test_stopping_rule():
    cfg = _cfg(min_iter=10, rel_tol=1e-3, stop_window=10)
    opt = StopRule(cfg, levelset.Grid.square(cfg.half, cfg.grid_n))

    def rows(J, f=0.4501):
        return [{"objective_mm": j, "area_fraction": f} for j in J]

    flat = rows(5.0 + 1e-5 * np.arange(12))
    assert opt.converged(flat)
    assert not opt.converged(rows(5.0 + 1e-5 * np.arange(12), f=0.4531))  # 0.7 % off f
    assert not opt.converged(flat[:8])  # before min_iter
    # ten changes of 2e-4 each stay below rel_tol one by one, but not together
    assert not opt.converged(rows(5.0 * (1 + 2e-4 * np.arange(12))))
    cfg = _cfg(min_iter=10, stop_window=10, area_constraint="at-most")
    at_most = StopRule(cfg, levelset.Grid.square(cfg.half, cfg.grid_n))
    assert at_most.converged(rows(5.0 + 1e-5 * np.arange(12), f=0.30))
    assert not at_most.converged(rows(5.0 + 1e-5 * np.arange(12), f=0.4531))
    # J settled, the area below f but still shrinking by more than 1 % over the window
    shrinking = rows(5.0 + 1e-5 * np.arange(12), f=0.40)
    for i, r in enumerate(shrinking):
        r["area_fraction"] -= 0.001 * i
    assert not at_most.converged(shrinking)
    # the window counts from the start of the current phase of an "at-most" run
    at_most.phase_start = 5
    assert not at_most.converged(rows(5.0 + 1e-5 * np.arange(12), f=0.30))
    assert at_most.converged(rows(5.0 + 1e-5 * np.arange(15), f=0.30))


def test_a_stall_ends_a_phase_once_settled_or_the_step_cap_is_spent():
    cfg = _cfg(stop_window=10, stall_restarts=3, step_mm=0.5, step_tol=0.01)
    opt = StopRule(cfg, levelset.Grid.square(cfg.half, cfg.grid_n))  # 1 mm spacing

    def rows(J, f=0.4501):
        return [{"objective_mm": j, "area_fraction": f} for j in J]

    flat = rows(5.0 + 1e-4 * np.arange(12))
    rising = rows(5.0 * (1 + 3e-3 * np.arange(12)))  # J still rising 3 % over the window
    assert opt.step_cap(3) == pytest.approx(0.5e-3)
    assert opt.step_cap(5) == pytest.approx(0.125e-3)
    # settled: the first stall ends the phase, with restarts left
    assert opt.stall_ends_phase(0, flat)
    assert opt.stall_ends_phase(3, flat)
    assert not opt.stall_ends_phase(0, rising)  # restarts left
    assert not opt.stall_ends_phase(3, rising)
    assert not opt.stall_ends_phase(3, flat[:9])  # fewer iterations than the window
    assert not opt.stall_ends_phase(3, rows(5.0 + 1e-4 * np.arange(12), f=0.46))  # off f
    # 0.5 mm / 2^6 < 0.01 mm: the cap is spent, the run ends even if still moving
    assert not opt.stall_ends_phase(8, rising)
    assert opt.stall_ends_phase(9, rising)


def test_a_carried_start_has_no_min_iter_and_is_confirmed_by_its_first_stall():
    """A run from a coarser level's design (``carried``): no ``min_iter``, and in its first
    phase a stall ends it once the rows so far have settled; uncarried or in a later
    phase, the configured rule."""
    cfg = _cfg(min_iter=30, stop_window=10, rel_tol=1e-3, stall_restarts=3, step_tol=0.01)
    stop = StopRule(cfg, levelset.Grid.square(cfg.half, cfg.grid_n))

    def rows(J, f=0.4501):
        return [{"objective_mm": j, "area_fraction": f} for j in J]

    flat = rows(5.0 + 1e-4 * np.arange(12))  # 0.02 % over 12 rows
    rising = rows(5.0 * (1 + 3e-3 * np.arange(12)))  # 3 %
    assert not stop.converged(flat)  # before min_iter
    assert not stop.stall_ends_phase(0, flat[:3])  # fewer rows than the window: restarts
    stop.carried = True
    assert stop.converged(flat)  # the window, no min_iter
    assert not stop.converged(flat[:9])
    assert not stop.converged(rising)
    # a stall after three rows or one: settled so far, the carried design is confirmed
    assert stop.stall_ends_phase(0, flat[:3])
    assert stop.stall_ends_phase(0, flat[:1])
    assert not stop.stall_ends_phase(0, rising[:3])  # 0.6 % > 2 rel_tol: restarts
    assert not stop.stall_ends_phase(0, rows(5.0 + 1e-4 * np.arange(3), f=0.46))  # off f
    assert not stop.stall_ends_phase(0, [])
    # the settled test of a refinement's stop rule keeps its window
    assert not stop.settled(flat[:3])
    stop.enter(2, refinement=True)
    assert not stop.converged(flat[:5])
    assert not stop.stall_ends_phase(0, flat[:5])  # a later phase: the whole window
    assert stop.stall_ends_phase(0, flat)  # 10 rows since iteration 2


def test_a_settled_cycle_of_designs_is_recognised_and_halves_the_step_cap():
    cfg = _cfg(stop_window=50, stall_restarts=3, step_mm=0.5, rel_tol=1e-3)
    stop = StopRule(cfg, levelset.Grid.square(cfg.half, cfg.grid_n))

    def rows(J):
        return [{"objective_mm": j, "area_fraction": 0.45} for j in J]

    i = np.arange(60)
    # Case I "equal"'s 2-cycle: 6.55 / 6.63 mm, its best state creeping 0.1 % in 60
    two = 6.59 + 0.04 * (-1.0) ** i + 1e-4 * i
    assert stop.cycling(rows(two))
    assert not stop.cycling(rows(two[:49]))  # shorter than the stop window
    assert not stop.cycling(rows(two), since=20)  # 40 since the last halving
    # a 5-cycle (two falls in five) as Case I "at-most"'s, settled
    five = np.resize([6.853, 6.891, 6.877, 6.879, 6.887], 60)
    assert stop.cycling(rows(five))
    # the same 2-cycle while its best still gains 1 % over the window: left alone
    assert not stop.cycling(rows(two + 2e-4 * 6.6 * i))
    # falls within rel_tol are noise, not a cycle; steady progress is none either
    assert not stop.cycling(rows(6.6 + 5e-4 * 6.6 * (-1.0) ** i))
    assert not stop.cycling(rows(6.0 + 0.01 * i))
    # the window counts from the start of the phase
    stop.phase_start = 30
    assert not stop.cycling(rows(two))
    # each settled cycle halves the cap, on top of the stalls beyond the restarts
    assert stop.step_cap(0, cycles=1) == pytest.approx(0.25e-3)
    assert stop.step_cap(5, cycles=2) == pytest.approx(0.5e-3 / 16)
    ladder = Ladder(stalls=2, cycles=1, cycle_start=67)
    assert Ladder.restore(ladder.counts()) == ladder
    ladder.accepted()
    assert ladder == Ladder(stalls=2, cycles=1, cycle_start=67)


def test_a_stall_after_rejections_restarts_then_tries_unregularised_then_ends():
    cfg = _cfg(stop_window=10, stall_restarts=3, step_mm=0.5, step_tol=0.01)
    stop = StopRule(cfg, levelset.Grid.square(cfg.half, cfg.grid_n))
    rising = [{"objective_mm": 5.0 * (1 + 3e-3 * i), "area_fraction": 0.4501} for i in range(12)]
    flat = [{"objective_mm": 5.0, "area_fraction": 0.4501} for _ in range(12)]
    assert stop.after_stall(Ladder(), rising, regularized=True) == "restart"
    assert stop.after_stall(Ladder(restarted=True), rising, regularized=True) == "unregularised"
    assert stop.after_stall(Ladder(restarted=True), rising, regularized=False) == "end"
    done = Ladder(restarted=True, unregularised=True)
    assert stop.after_stall(done, rising, regularized=True) == "end"
    assert stop.after_stall(Ladder(), flat, regularized=True) == "end"  # settled
    ladder = Ladder(rejections=4, stalls=2, restarted=True, unregularised=True)
    assert Ladder.restore(ladder.counts()) == ladder
    ladder.accepted()
    assert ladder == Ladder(stalls=2)


def test_a_design_without_an_acceptable_step_ends_after_one_restart():
    """Every trial rejected from the 6th design on: the step halves to a stall, restarts
    once from the full step, then once more along the unregularised shape gradient, and
    the third stall ends the run (a further restart would repeat the same trials), not
    after ``stall_restarts`` and the spent cap's halvings."""
    cfg = _cfg(max_iter=60, stall_restarts=3, max_rejections=100)
    opt = Optimizer(Problem.build(cfg))
    rows, accept, density = [], opt.acceptance.accept, opt.projection.density
    unregularised = []

    def counted(phi, gJ, own_scale=False, regularize=True):
        unregularised.append(not regularize)
        return density(phi, gJ, own_scale, regularize)

    opt.acceptance.accept = lambda *args: len(rows) < 6 and accept(*args)
    opt.projection.density = counted
    run = opt.run(callback=lambda row, phi: rows.append(row))
    assert len(run.history) == 6 and run.reason == "step below tolerance"
    assert sum(unregularised) == 1
    # each ladder halves 0.5 mm to below 0.01 grid spacings (0.01 mm) in at most 7 steps
    # (the first ladder starts at the grown step, at most 0.5 mm): three ladders
    assert run.rejected <= 3 * 7


def test_final_phase_sharpens_the_smoothing_holds_the_area_and_resumes(tmp_path):
    """``smoothing_continuation``: once settled, a last phase at the narrower Heaviside from
    the same design (no move) that holds its area; the state's smoothing is the configured
    one again after the run, and a run stopped inside the phase resumes to the same history."""
    cfg = _cfg(max_iter=400, smoothing_continuation=0.5)
    problem = Problem.build(cfg)
    opt = Optimizer(problem)
    assert [p[1] for p in opt.phases.phases] == [1.5e-3, 0.75e-3]
    run = opt.run()
    assert run.converged and float(problem.state.eps.value) == cfg.smoothing
    h = run.history
    start = next(k for k, r in enumerate(h) if k and r["move_mm"] == 0.0)
    assert len(h) - start >= 5
    # the same design, its objective at the narrower smoothing (a sharper electrode: more)
    assert h[start]["area_fraction"] == h[start - 1]["area_fraction"]
    assert h[start]["objective_mm"] > h[start - 1]["objective_mm"]
    f = np.array([r["area_fraction"] for r in h[start:]])
    assert np.all(np.abs(f - f[0]) <= 2e-4 * f[0])
    # the best design is the best of the last phase
    assert run.best_iteration >= start
    # without the phase: the first phase alone
    off = Optimizer(Problem.build(_cfg(max_iter=400))).run()
    assert len(off.history) == start
    assert [r["objective_mm"] for r in off.history] == [r["objective_mm"] for r in h[:start]]
    # stopped two iterations into the phase, then resumed
    part = Optimizer(Problem.build(cfg)).run(out=tmp_path, max_iter=start + 2)
    assert len(part.history) == start + 2
    again = Optimizer(Problem.build(cfg)).run(out=tmp_path, resume=True)
    assert len(again.history) == len(h)
    # the resumed state is solved cold (to the SNES's 1e-9 N), the uninterrupted one warm
    # (to warm_atol, 1e-7 N, often in chord steps alone): the same history to that
    # tolerance: J to ~2e-8 mm, the multiplier (a ratio of densities, through 0) to ~5e-9,
    # 2.5e-7 of its scale; each quantity to 1e-6 of its largest value
    for key in ("objective_mm", "area_fraction", "lagrange_multiplier", "move_mm"):
        a, b = (np.array([r[key] for r in rows]) for rows in (again.history, h))
        assert np.abs(a - b).max() <= 1e-6 * np.abs(b).max(), key


def test_every_rejected_trial_is_logged_with_its_reason():
    """run.log (the package's debug log) says why a trial was rejected and at which step:
    a run that stopped at "step below tolerance" after 18 rejections said nothing of them,
    and a trial with no decrease was a SolverDivergedError reading 'non-finite objective or
    gradient'. Case I at 16 x 16 rejects one trial in 30 iterations."""
    import logging

    from conftest import Told

    cfg = config.replace(config.load("case1"), mesh_n=16, grid_n=33, smoothing=1.25e-3)
    told = Told(logging.DEBUG)
    logger = logging.getLogger("dea_fenicsx.optim.optimizer")
    level = logger.level
    logger.addHandler(told)
    logger.setLevel(logging.DEBUG)
    try:
        result = Optimizer(Problem.build(cfg)).run(max_iter=30)
    finally:
        logger.removeHandler(told)
        logger.setLevel(level)
    lines = [m for m in told.messages if "rejected:" in m]
    assert result.rejected >= 1 and len(lines) == result.rejected
    assert all(
        "trial at a step of" in m and "no decrease of the Lagrangian (objective" in m for m in lines
    )
