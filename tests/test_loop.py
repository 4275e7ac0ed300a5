"""The optimisation loop: one loop for one electrode or several, composed of parts, its
state one object that is the checkpoint."""

import ast
import inspect
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx import config
from dea_fenicsx.optim import CHECKPOINT, LoopState, OptimizationResult, Optimizer, optimizer
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.history import read_checkpoint
from dea_fenicsx.optim.loopstate import fingerprint_json

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "data" / "small_positioner.toml"
OPTIM = ROOT / "dea_fenicsx" / "optim"


def _small(case, **opt):
    cfg = config.load(case)
    changes = {"optimization": {**cfg.optimization, **opt}}
    if not cfg.electrodes:
        changes.update(mesh_n=12, grid_n=41, smoothing=1.5e-3)
    return config.replace(cfg, **changes)


@pytest.mark.parametrize("case", ["case1", str(SMALL)], ids=["one", "several"])
def test_the_checkpoint_is_the_loop_state_written_and_read_whole(tmp_path, case):
    """Whatever the loop carries is in the checkpoint: reading it back into a
    ``LoopState`` and writing that again gives the same arrays, key for key."""
    cfg = _small(case, area_constraint="at-most") if case == "case1" else _small(case)
    opt = Optimizer(Problem.build(cfg))
    run = opt.run(out=tmp_path, max_iter=4)
    data = read_checkpoint(tmp_path / CHECKPOINT, cfg, np.shape(run.phi))
    loop = LoopState.restore(data, OptimizationResult(None, opt.grid), opt.designs.inside)
    assert loop.iteration == 4 and loop.prev is not None and len(loop.recent) == 4
    assert len(loop.phi) == len(loop.lam) == len(loop.targets) == (2 if cfg.electrodes else 1)
    again = loop.arrays(fingerprint_json(cfg), opt.designs.outside)
    assert sorted(again) == sorted(data)
    for key, value in data.items():
        np.testing.assert_array_equal(again[key], value, err_msg=key)
    # the history's own columns of several electrodes come back with it
    assert loop.result.history == run.history
    # a checkpoint of before the rejoining retries resumes with none pending
    older = {k: v for k, v in data.items() if k not in ("dropped", "rejoin")}
    again = LoopState.restore(older, OptimizationResult(None, opt.grid), opt.designs.inside)
    assert (again.dropped, again.rejoin) == (0.0, False)


def test_smoothing_continuation_works_with_several_electrodes(tmp_path):
    """With ``[[electrodes]]`` the settled design goes on with the narrower Heaviside,
    every electrode holding its own area of that design, as with one electrode (the loop
    of several electrodes once had no phases and ignored the setting)."""
    cfg = _small(str(SMALL), smoothing_continuation=0.5, stop_window=5, min_iter=5)
    problem = Problem.build(cfg)
    opt = Optimizer(problem)
    assert [eps for _, eps in opt.phases.phases] == [1.5e-3, 0.75e-3]
    run = opt.run(max_iter=100)
    h = run.history
    sharper = [k for k, r in enumerate(h) if r["smoothing_mm"] == 0.75]
    assert sharper, "the refinement phase never began"
    start = sharper[0]
    assert sharper == list(range(start, len(h))) and len(h) - start >= 5
    assert h[start]["move_mm"] == 0.0  # the same design, at the narrower smoothing
    for name in ("A", "B"):
        areas = np.array([r[f"area_{name}"] for r in h[start - 1 :]])
        # held to a fifth of ``area_tol`` (the reinitialisation moves it by less than that)
        assert np.all(np.abs(areas - areas[0]) <= 1e-3 * areas[0]), name
    assert run.converged and run.best_iteration >= start
    assert float(problem.state.eps.value) == cfg.smoothing


def _functions(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield node.name, node.end_lineno - node.lineno + 1


def test_the_loop_is_a_handful_of_short_steps_composed_of_parts():
    """No function in ``optim/`` over 80 lines, no step of the loop over 60, and the
    optimiser inherits nothing: it holds its parts."""
    long = [
        f"{p.name}:{name} ({n} lines)"
        for p in sorted(OPTIM.glob("*.py"))
        for name, n in _functions(p)
        if n > 80
    ]
    assert not long, long
    steps = dict(_functions(Path(inspect.getfile(optimizer))))
    assert max(steps.values()) <= 60, steps
    assert Optimizer.__bases__ == (object,)
    opt = Optimizer(Problem.build(_small("case1")))
    for part in ("objective", "projection", "trials", "acceptance", "stop", "phases"):
        assert getattr(opt, part).__class__.__bases__ == (object,), part
