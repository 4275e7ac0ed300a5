"""Coarse to fine (``optimization.levels``, issue 32): small levels [10, 20] converge, the
history says each row's level, the design ends on the finest grid, a resume from a
checkpoint of the coarse level ends at the uninterrupted run, two ranks give the serial
history, and bad values exit 2 naming the key; the same for several electrodes (the
positioner), each carried with its own multiplier and the gap between them."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx import config, levelset
from dea_fenicsx.app import evolution
from dea_fenicsx.app.cli import main
from dea_fenicsx.config import levels as config_levels
from dea_fenicsx.optim import (
    HISTORY_CSV,
    HISTORY_FIELDS,
    OptimizationResult,
    Optimizer,
    Problem,
    levels,
    optimize,
)

SMALL = """
name = "levels_case1"
[[targets]]
point_mm = [0.0, 0.0]
direction = [1.0, 0.0]
[design]
intuitive = "half-plane"
point_mm = [0.0, 0.0]
normal = [1.0, 0.0]
[optimization]
area_fraction = 0.45
holes_x = 4
holes_y = 4
levels = [10, 20]
rel_tol = 0.005
stop_window = 10
min_iter = 0
max_iter = 60
[levelset]
smoothing_mm = 1.0
[solver]
# a resumed level's first solve is cold: warm solves this tight land on the same state
warm_atol = 1e-10
"""
# what a resume or another rank count reproduces: all but the wall time and the Newton
# iterations (a resumed level's first solve is cold, the uninterrupted one's warm)
COMPARED = [k for k in (*HISTORY_FIELDS, "level") if k not in ("step_s", "snes_iterations")]


def _cfg(**opt) -> config.Config:
    raw = tomllib.loads(SMALL)
    raw["optimization"].update(opt)
    return config.from_dict(raw)


def _run(cfg: config.Config, comm: MPI.Comm = MPI.COMM_WORLD, built: list | None = None, **kwargs):
    """``levels.run`` on ``comm``; ``built`` collects the optimisers, the finest last."""
    built = [] if built is None else built

    def build(c: config.Config) -> Optimizer:
        built.append(Optimizer(Problem.build(c, comm)))
        return built[-1]

    final = Optimizer(Problem.build(cfg, comm))
    result = levels.run(final, build, **kwargs)
    built.append(final)
    return result


def _table(history: list[dict]) -> np.ndarray:
    return np.array([[row[k] for k in COMPARED] for row in history], dtype=float)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("levels")
    return optimize(_cfg(), out=out), out  # the package's optimize runs the levels


def test_levels_set_the_finest_mesh_and_loosen_the_coarse_stop_rule():
    cfg = _cfg()
    assert (cfg.mesh_n, cfg.grid_n) == (20, 41)
    coarse = config_levels.level_config(cfg, 0)
    assert (coarse.mesh_n, coarse.grid_n, coarse.optimization["levels"]) == (10, 21, [])
    assert coarse.optimization["rel_tol"] == pytest.approx(0.01)
    # 10 // 2 = 5 is below the shortest window: 10, the configured one
    assert coarse.optimization["stop_window"] == 10
    assert config_levels.level_config(cfg, 1) is cfg
    # three levels: rel_tol x 4 and x 2, the window / 4 and / 2 (at least 10)
    three = config.load("case1", overrides={"optimization.levels": [40, 80, 160]})
    assert (three.mesh_n, three.grid_n, three.smoothing) == (160, 321, 0.5e-3)
    first, second = (config_levels.level_config(three, i).optimization for i in (0, 1))
    assert (first["rel_tol"], first["stop_window"], first["min_iter"]) == (0.004, 12, 30)
    assert (second["rel_tol"], second["stop_window"], second["min_iter"]) == (0.002, 25, 0)


def test_small_levels_converge_and_record_each_rows_level(uninterrupted):
    result, out = uninterrupted
    assert result.converged, result.reason
    h = result.history
    assert [r["iteration"] for r in h] == list(range(len(h)))
    lv = [r["level"] for r in h]
    n10 = lv.count(10)
    assert lv == [10] * n10 + [20] * (len(h) - n10) and 0 < n10 < len(h)
    assert [(s["n"], s["grid"]) for s in result.levels] == [(10, 21), (20, 41)]
    assert [s["iterations"] for s in result.levels] == [n10, len(h) - n10]
    # the final design on the finest grid, its area the constraint's, better than the
    # first level's end
    assert result.phi.shape == (41, 41) and result.grid.shape == (41, 41)
    assert result.levels[1]["reason"] in ("converged", "step below tolerance")
    assert abs(h[-1]["area_fraction"] - 0.45) <= 0.005 * 0.45
    assert result.best_objective_mm > h[n10 - 1]["objective_mm"] > 5.0
    best = h[result.best_iteration]
    assert best["level"] == 20 and best["objective_mm"] == result.best_objective_mm
    # the finest level starts from the coarse design (resampled, reinitialised) and its
    # multiplier: the first fine row is near the last coarse one, not the holes pattern
    assert h[n10]["objective_mm"] > 0.9 * h[n10 - 1]["objective_mm"]
    assert h[n10]["lagrange_multiplier"] == h[n10 - 1]["lagrange_multiplier"]
    assert all(s.shape == (41, 41) for s in result.snapshots)
    # the coarse level's checkpoint and live history in levels/10, the finest in the run
    assert (out / "levels" / "10" / "checkpoint.npz").is_file()
    assert (out / "checkpoint.npz").is_file()


def test_the_finer_level_takes_the_objective_scale_without_the_intuitive_solve(monkeypatch):
    """The finest level is scaled by the coarse level's intuitive objective (0.1-1 % apart)
    and solves no intuitive design of its own."""
    from dea_fenicsx.optim import objective

    solved = []
    reference = objective.VoltageObjective.reference

    def counted(self):
        solved.append(self.problem.cfg.mesh_n)
        return reference(self)

    monkeypatch.setattr(objective.VoltageObjective, "reference", counted)
    built = []
    result = _run(_cfg(max_iter=3), built=built)
    coarse, fine = built
    assert solved == [10]
    assert fine.loop.jref == coarse.loop.jref > 0
    # the finer level confirms the carried design by the shorter stop rule
    assert fine.stop.carried and not coarse.stop.carried
    assert result.intuitive is None and len(result.history) == 6


def test_a_carried_design_is_a_signed_distance_on_the_finer_grid():
    coarse, fine = levelset.Grid.square(0.02, 21), levelset.Grid.square(0.02, 41)
    # a disk of radius 8 mm, not a signed distance (squared): reinitialised on the fine grid
    phi = (0.008**2 - coarse.X**2 - coarse.Y**2) * 100
    carried = levels.carried(OptimizationResult(phi=phi, grid=coarse), fine)
    exact = 0.008 - np.hypot(fine.X, fine.Y)
    near = np.abs(exact) < 0.004
    # the distance to the circle (a signed distance, not the squared form) to a fifth of
    # the fine spacing: the bilinear resampling of the coarse quadratic moves the contour
    # by ~0.1 mm at the coarse spacing of 2 mm
    assert np.max(np.abs(carried[near] - exact[near])) < 0.2 * fine.dx


def test_a_resume_from_the_coarse_level_ends_at_the_uninterrupted_run(uninterrupted, tmp_path):
    result, _ = uninterrupted
    n10 = result.levels[0]["iterations"]
    calls = []

    def stop() -> bool:  # after 6 iterations of the coarse level
        calls.append(1)
        return len(calls) > 6

    cfg = _cfg()
    part = _run(cfg, out=tmp_path, should_stop=stop)
    assert part.reason == "interrupted" and len(part.history) == 6 < n10
    assert part.phi.shape == (41, 41) and not (tmp_path / "checkpoint.npz").exists()
    built: list[Optimizer] = []
    resumed = _run(cfg, out=tmp_path, resume=True, built=built)
    # the finest level took the coarse level's multiplier in the units of its density scale
    assert built[1].projection.scale == built[0].projection.scale > 0
    assert built[1].stop.carried and not built[0].stop.carried
    assert resumed.levels == [
        {**s, "wall_s": r["wall_s"]} for s, r in zip(result.levels, resumed.levels, strict=True)
    ]
    np.testing.assert_allclose(
        _table(resumed.history), _table(result.history), rtol=1e-8, atol=1e-10
    )
    np.testing.assert_allclose(resumed.phi, result.phi, rtol=1e-8, atol=1e-12)
    # a resume of the finished run returns it at once, from every level's checkpoint
    again = _run(cfg, out=tmp_path, resume=True)
    np.testing.assert_array_equal(_table(again.history), _table(resumed.history))


@pytest.mark.mpi
def test_two_ranks_give_the_serial_levels_history():
    if MPI.COMM_WORLD.size == 1:
        pytest.skip("compares two ranks with one: run under mpirun -n 2")
    cfg = _cfg()
    serial = _run(cfg, MPI.COMM_SELF)
    parallel = _run(cfg, MPI.COMM_WORLD)
    assert parallel.converged and parallel.reason == serial.reason
    assert [s["iterations"] for s in parallel.levels] == [s["iterations"] for s in serial.levels]
    np.testing.assert_allclose(
        _table(parallel.history), _table(serial.history), rtol=1e-6, atol=1e-9
    )


def test_the_command_writes_the_level_column_and_the_levels(tmp_path, capsys):
    toml = tmp_path / "small.toml"
    toml.write_text(SMALL)
    out = tmp_path / "run"
    args = ["optimize", str(toml), "--out", str(out), "--max-iter", "4", "--levels", "10", "20"]
    assert main([*args, "--quiet", "--no-verify", "--no-report"]) == 0
    lines = (out / HISTORY_CSV).read_text().splitlines()
    assert lines[0].split(",")[-1] == "level" and len(lines) == 1 + 8
    assert [line.split(",")[-1] for line in lines[1:]] == ["10"] * 4 + ["20"] * 4
    record = json.loads((out / "result.json").read_text())
    assert [(s["n"], s["iterations"]) for s in record["levels"]] == [(10, 4), (20, 4)]
    assert record["iterations"] == 8
    # each level's snapshot at its first row, numbered on over the levels (0 and 4, not the
    # single run's 0 and 5), and the animation's frames so labelled
    snapshots = np.load(out / "snapshots.npz")
    assert list(snapshots["iteration"]) == [0, 4] and snapshots["phi"].shape == (2, 41, 41)
    grid, phi = levelset.load_npz(out / "levelset.npz")
    frames = evolution.read_snapshots(out, grid, phi, evolution.read_history(out))
    assert [k for k, _ in frames] == [0, 4, 7]


def test_the_default_lattice_follows_the_coarsest_levels_grid():
    """Case I's default 8 x 8 holes are narrower than a coarse first level's grid spacing
    (level 8: grid 17, 2.5 mm): the counts drop to what that level allows, as for a single
    run on its grid (that level alone starts from the lattice); a lattice set by the user
    is held to the rule."""
    cfg = config.load("case1", overrides={"optimization.levels": [8, 16]})
    single = config.load("case1", overrides={"mesh.n": 8, "levelset.grid": 17})
    lattice = [c.optimization[k] for c in (cfg, single) for k in ("holes_x", "holes_y")]
    assert lattice == [6, 6, 6, 6]
    coarse = config.replace(config_levels.level_config(cfg, 0))
    assert (coarse.grid_n, coarse.optimization["holes_x"]) == (17, 6)
    # finer levels leave the default lattice alone
    assert (
        config.load("case1", overrides={"optimization.levels": [40, 80]}).optimization["holes_x"]
        == 8
    )
    held = {"optimization.levels": [8, 16], "optimization.holes_x": 8, "optimization.holes_y": 8}
    with pytest.raises(config.ConfigError, match=r"level 8 \(grid 17\).*holes_x"):
        config.load("case1", overrides=held)
    # a file's lattice too narrow for the coarsest level is named at that level, not at
    # the finest's grid (pure-shear's 24 x 24: 'levelset.grid' = 49 was named)
    with pytest.raises(config.ConfigError, match=r"levels' = \[12, 24\]: level 12 \(grid 25\)"):
        config.load("pure-shear", overrides={"optimization.levels": [12, 24]})
    # and one that the coarsest level holds is not held to the finest's
    fine = config.load("pure-shear", overrides={"optimization.levels": [48, 96]})
    assert fine.optimization["holes_x"] == 24 and fine.grid_n == 193


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--levels", "20", "10"], "strictly increasing"),
        (["--levels", "10", "10"], "strictly increasing"),
        (["--levels", "3", "10"], "[5, 2048]"),
        (["--levels", "10", "20", "--mesh", "20"], "--mesh"),
        (["--levels", "10", "20", "--grid", "41"], "levelset.grid"),
    ],
)
def test_bad_levels_exit_2_naming_the_key(argv, message, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["optimize", "case1", "--out", str(out), "--no-verify", *argv]) == 2
    err = capsys.readouterr().err
    assert "optimization.levels" in err and message in err, err
    assert not (out / "history.csv").exists()


def test_every_start_of_a_multi_start_run_goes_coarse_to_fine(tmp_path, capsys):
    """``--starts 2 --levels 10 20``: each start runs both levels from its own initial
    design (the holes lattice, the same-area intuitive design), its level checkpoints in
    its own folder; the best sharp start is the run's."""
    toml = tmp_path / "small.toml"
    toml.write_text(SMALL.replace("levels = [10, 20]\n", ""))
    out = tmp_path / "run"
    args = ["optimize", str(toml), "--out", str(out), "--max-iter", "3", "--levels", "10", "20"]
    assert main([*args, "--starts", "2", "--quiet", "--no-report"]) == 0
    record = json.loads((out / "result.json").read_text())
    starts = record["starts"]
    assert [s["initial"] for s in starts] == ["holes 4 x 4", "intuitive (same area)"]
    assert all(s["iterations"] == 6 for s in starts)
    sharp = [s["objective_sharp_mm"] for s in starts]
    assert record["best_start"] == int(np.argmax(sharp))
    assert record["objective_sharp_mm"] == max(sharp)
    assert [(s["n"], s["iterations"]) for s in record["levels"]] == [(10, 3), (20, 3)]
    for i in range(2):
        assert (out / "starts" / str(i) / "levels" / "10" / "checkpoint.npz").is_file()
        assert (out / "starts" / str(i) / "checkpoint.npz").is_file()
    # the two starts began from different designs: their first rows differ
    first = [(out / "starts" / str(i) / HISTORY_CSV).read_text().splitlines()[1] for i in range(2)]
    assert first[0] != first[1]


def test_levels_in_a_file_with_another_mesh_n_exit_2(tmp_path, capsys):
    toml = tmp_path / "mixed.toml"
    toml.write_text(SMALL + "[mesh]\nn = 30\n")
    assert main(["optimize", str(toml), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "optimization.levels" in err and "leave mesh.n unset" in err, err
    # the finest level's own mesh and grid may be written beside the levels
    same = tmp_path / "same.toml"
    same.write_text(SMALL.replace("[levelset]\n", "[levelset]\ngrid = 41\n") + "[mesh]\nn = 20\n")
    cfg = config.load(same)
    assert (cfg.mesh_n, cfg.grid_n) == (20, 41)


def test_levels_on_the_command_line_set_a_files_mesh_and_grid():
    """The pure-shear strip's file sets mesh.n and levelset.grid: the command line's levels
    replace them, as an overridden mesh.n replaces the file's."""
    cfg = config.load("pure-shear", overrides={"optimization.levels": [30, 60]})
    assert (cfg.mesh_n, cfg.grid_n) == (60, 121)
    with pytest.raises(config.ConfigError, match=r"optimization\.levels.*levelset\.grid"):
        config.load("pure-shear", overrides={"optimization.levels": [30, 60], "mesh.n": 60})


# the positioner's two electrodes, small: coarse to fine with a gap of 1 mm between them
ELECTRODES = {
    "optimization.levels": [10, 20],
    "optimization.max_iter": 150,
    "optimization.rel_tol": 0.005,
    "optimization.stop_window": 10,
    "optimization.min_iter": 0,
    "levelset.smoothing_mm": 1.0,
    "solver.warm_atol": 1e-10,
}
ELECTRODE_COLUMNS = [*COMPARED, "area_A", "area_B", "objective_x_mm", "objective_y_mm"]


def _electrodes_table(history: list[dict]) -> np.ndarray:
    return np.array([[row[k] for k in ELECTRODE_COLUMNS] for row in history], dtype=float)


@pytest.fixture(scope="module")
def two_electrodes(tmp_path_factory):
    out = tmp_path_factory.mktemp("levels_electrodes")
    built: list[Optimizer] = []
    cfg = config.load("positioner", overrides=ELECTRODES)
    return _run(cfg, built=built, out=out), built, out


def test_several_electrodes_converge_level_by_level(two_electrodes):
    result, (coarse, fine), out = two_electrodes
    assert result.converged, result.reason
    h = result.history
    n10 = result.levels[0]["iterations"]
    assert [r["level"] for r in h] == [10] * n10 + [20] * (len(h) - n10) and 0 < n10 < len(h)
    assert result.phi.shape == (2, 41, 41)
    assert all(s.shape == (2, 41, 41) for s in result.snapshots)
    # the finest level starts from the coarse designs (each electrode's area held) with
    # the coarse level's multipliers, one per electrode, in its density scale
    first, last = h[n10], h[n10 - 1]
    for name in ("A", "B"):
        assert abs(first[f"area_{name}"] - 0.3) <= 2 * 0.005 * 0.3
    assert first["objective_mm"] > 0.95 * last["objective_mm"]
    assert first["lagrange_multiplier"] == last["lagrange_multiplier"]
    assert fine.projection.scale == coarse.projection.scale > 0
    assert fine.stop.carried and not coarse.stop.carried
    # the finer level improves on the coarse design, in both load cases
    assert result.best_objective_mm > last["objective_mm"]
    best = h[result.best_iteration]
    assert best["level"] == 20
    assert (out / "levels" / "10" / "checkpoint.npz").is_file()


def test_several_carried_electrodes_keep_the_finer_gap():
    """Two disks 1 mm apart on the coarse grid (exactly the gap there) carried to the fine
    grid: each a signed distance of its disk, and the fine level's gap between them."""
    coarse, fine = levelset.Grid.square(0.02, 21), levelset.Grid.square(0.02, 41)
    gap = 1e-3
    left = 0.004 - np.hypot(coarse.X + 0.0045, coarse.Y)
    right = 0.004 - np.hypot(coarse.X - 0.0045, coarse.Y)
    stacked = np.stack([left, right])
    carried = levels.carried(OptimizationResult(phi=stacked, grid=coarse), fine, gap)
    assert carried.shape == (2, 41, 41)
    assert levelset.min_gap(list(carried)) >= gap - 1e-12
    for phi, cx in zip(carried, (-0.0045, 0.0045), strict=True):
        exact = 0.004 - np.hypot(fine.X - cx, fine.Y)
        near = np.abs(exact) < 0.002
        assert np.max(np.abs(phi[near] - exact[near])) < 0.2 * fine.dx
    # one electrode: the array itself, not a stack
    one = levels.carried(OptimizationResult(phi=left, grid=coarse), fine, gap)
    assert one.shape == (41, 41)


def test_several_electrodes_resume_from_the_coarse_level(two_electrodes, tmp_path):
    result, _, _ = two_electrodes
    calls = []

    def stop() -> bool:  # after 6 iterations of the coarse level
        calls.append(1)
        return len(calls) > 6

    cfg = config.load("positioner", overrides=ELECTRODES)
    part = _run(cfg, out=tmp_path, should_stop=stop)
    assert part.reason == "interrupted" and part.phi.shape == (2, 41, 41)
    resumed = _run(cfg, out=tmp_path, resume=True)
    np.testing.assert_allclose(
        _electrodes_table(resumed.history), _electrodes_table(result.history), rtol=1e-8, atol=1e-10
    )
    np.testing.assert_allclose(resumed.phi, result.phi, rtol=1e-8, atol=1e-12)


@pytest.mark.mpi
def test_two_ranks_give_the_serial_levels_history_of_several_electrodes():
    if MPI.COMM_WORLD.size == 1:
        pytest.skip("compares two ranks with one: run under mpirun -n 2")
    cfg = config.load("positioner", overrides={**ELECTRODES, "optimization.max_iter": 8})
    serial = _run(cfg, MPI.COMM_SELF)
    parallel = _run(cfg, MPI.COMM_WORLD)
    assert [s["iterations"] for s in parallel.levels] == [s["iterations"] for s in serial.levels]
    np.testing.assert_allclose(
        _electrodes_table(parallel.history), _electrodes_table(serial.history), rtol=1e-6, atol=1e-9
    )
    np.testing.assert_allclose(parallel.phi, serial.phi, rtol=1e-6, atol=1e-9)
