"""Sharp-electrode comparison of a run, the same-area intuitive design and multi-start."""

import dataclasses
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx import config, levelset
from dea_fenicsx.app import interrupt, starts
from dea_fenicsx.app.cli import _config, _parser
from dea_fenicsx.app.run import optimize_case
from dea_fenicsx.cases import intuitive_same_area
from dea_fenicsx.optim import verify
from dea_fenicsx.optim.analysis import design_grid


def _cfg(case="case1", **opt):
    cfg = config.load(case)
    return config.replace(
        cfg, mesh_n=12, grid_n=41, smoothing=1.5e-3, optimization={**cfg.optimization, **opt}
    )


def _pct(new, ref):
    return 100 * (new - ref) / abs(ref)


@pytest.mark.parametrize(
    ("case", "f"),
    [("case1", None), ("case2", None), ("case3", None), ("case1", 0.3), ("case3", 0.6)],
)
def test_intuitive_same_area_has_area_f(case, f):
    cfg = config.load(case)
    if f is not None:
        cfg = config.replace(cfg, area_fraction=f)
    grid = design_grid(cfg)
    phi = intuitive_same_area(cfg, grid)
    assert levelset.exact_area(phi, grid) / cfg.side**2 == pytest.approx(
        cfg.area_fraction, abs=1e-5
    )
    # the same family: a half-plane stays linear, a disk keeps its centre
    if cfg.intuitive.kind == "half-plane":
        nx, ny = cfg.intuitive.normal
        assert np.allclose(np.gradient(phi, grid.x, axis=1), -nx, atol=1e-9)
        assert np.allclose(np.gradient(phi, grid.y, axis=0), -ny, atol=1e-9)


def test_intuitive_same_area_refuses_full():
    cfg = config.load("case1")
    cfg = config.replace(cfg, intuitive=dataclasses.replace(cfg.intuitive, kind="full"))
    with pytest.raises(ValueError, match="design.intuitive"):
        intuitive_same_area(cfg, design_grid(cfg))


@pytest.fixture(scope="module")
def sharp_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharp")
    return optimize_case(_cfg(), out, max_iter=5, quiet=True, pictures=False), out


def test_sharp_record(sharp_run):
    rec, out = sharp_run
    assert (out / "result.json").exists()
    assert rec["improvement_basis"] == "sharp" and rec["area_constraint"] == "equal"
    same, intuitive = rec["intuitive_same_area"], rec["intuitive"]
    s_opt, s_int, s_same = (
        rec["objective_sharp_mm"],
        intuitive["objective_sharp_mm"],
        same["objective_sharp_mm"],
    )
    assert s_opt == rec["conforming"]["objective_mm"]
    assert rec["improvement_percent"] == pytest.approx(_pct(s_opt, s_int), rel=1e-12)
    assert rec["improvement_same_area_percent"] == pytest.approx(_pct(s_opt, s_same), rel=1e-12)
    smoothed = _pct(rec["objective_mm"], intuitive["objective_mm"])
    assert rec["improvement_smoothed_percent"] == pytest.approx(smoothed, rel=1e-12)
    # the same-area intuitive design: smoothed record at area f, sharp electrode at f
    assert same["design"] == "intuitive (same area)"
    assert same["area_fraction"] == pytest.approx(0.45, abs=1e-5)
    assert same["conforming"]["electrode_area_fraction"] == pytest.approx(0.45, rel=0.02)
    # the sharp objectives of the clean intuitive designs are close to the smoothed ones,
    # not equal (the 5-iteration design still has holes the size of the 1.5 mm smoothing)
    assert s_opt > 0
    for r in (intuitive, same):
        assert r["objective_sharp_mm"] == pytest.approx(r["objective_mm"], rel=0.15)
    assert "starts" not in rec and "improvement_error" not in rec


def test_no_verify_is_smoothed(tmp_path):
    rec = optimize_case(_cfg(), tmp_path, max_iter=2, quiet=True, pictures=False, verify=False)
    assert rec["improvement_basis"] == "smoothed" and "conforming" not in rec
    assert rec["improvement_percent"] == rec["improvement_smoothed_percent"]
    assert "objective_sharp_mm" not in rec["intuitive"]
    assert rec["intuitive_same_area"]["area_fraction"] == pytest.approx(0.45, abs=1e-5)


def test_failed_conforming_solve_is_a_note(tmp_path, monkeypatch):
    def refused(comm, params):  # gmsh refuses every mesh of the run's sharp checks
        return [RuntimeError("gmsh refused") for _ in params]

    monkeypatch.setattr(verify, "conforming_meshes", refused)
    rec = optimize_case(_cfg(), tmp_path, max_iter=2, quiet=True, pictures=False)
    assert rec["improvement_basis"] == "sharp" and rec["improvement_percent"] is None
    assert rec["objective_sharp_mm"] is None and "gmsh refused" in rec["conforming"]["error"]
    assert rec["intuitive"]["objective_sharp_mm"] is None
    assert rec["objective_levelset_sharp_mm"] is None and "mask_check" not in rec
    assert "improvement_error" in rec and rec["improvement_smoothed_percent"] is not None


def test_two_starts_keep_the_best_sharp(tmp_path):
    cfg = _cfg(starts=2)
    rec = optimize_case(cfg, tmp_path, max_iter=4, quiet=True, pictures=False)
    starts = rec["starts"]
    assert [s["start"] for s in starts] == [0, 1]
    assert starts[0]["initial"] == "holes 8 x 8" and starts[1]["initial"].startswith("intuitive")
    keys = {"iterations", "converged", "reason", "objective_mm", "objective_sharp_mm"}
    assert all(keys | {"area_fraction"} <= set(s) for s in starts)
    sharp = [s["objective_sharp_mm"] for s in starts]
    best = int(np.argmax(sharp))
    assert rec["best_start"] == best and rec["objective_sharp_mm"] == pytest.approx(sharp[best])
    assert rec["objective_mm"] == pytest.approx(starts[best]["objective_mm"], rel=1e-9)
    for i in range(2):  # each start's mask scored in its folder, as the run's
        assert (tmp_path / "starts" / str(i) / "checkpoint.npz").exists()
        assert (tmp_path / "starts" / str(i) / "mask.dxf").exists()
    _, phi = levelset.load_npz(tmp_path / "levelset.npz")
    _, phi_best = levelset.load_npz(tmp_path / "starts" / str(best) / "levelset.npz")
    assert np.array_equal(phi, phi_best)
    assert (tmp_path / "history.csv").read_text() == (
        tmp_path / "starts" / str(best) / "history.csv"
    ).read_text()
    # resume works per start: finished starts give the same designs
    again = optimize_case(cfg, tmp_path, resume=True, max_iter=4, quiet=True, pictures=False)
    assert [s["objective_sharp_mm"] for s in again["starts"]] == pytest.approx(sharp, rel=1e-9)


@pytest.mark.mpi
def test_a_multi_start_run_interrupted_keeps_the_best_finished_start(tmp_path):
    """Interrupted in start 1, the run's design is start 0's, which finished: it was start
    1's unfinished one (stopped at once: its initial design, 'the best design so far')."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    out = Path(comm.bcast(str(tmp_path), root=0)) / "run"
    rows = []

    def signal_in_start_1(row, state, phi):
        rows.append(row["iteration"])
        if len(rows) == 4 and comm.rank == 0:  # start 0 ran 3 rows: start 1's first
            os.kill(os.getpid(), signal.SIGINT)

    cfg = _cfg(starts=2)
    with pytest.raises(interrupt.Interrupted) as info:
        optimize_case(cfg, out, max_iter=3, quiet=True, verify=False, callback=signal_in_start_1)
    assert "in start 1 after" in str(info.value) and "(start 0's)" in str(info.value)
    comm.barrier()
    _, phi = levelset.load_npz(out / "levelset.npz")
    _, phi_0 = levelset.load_npz(out / "starts" / "0" / "levelset.npz")
    assert np.array_equal(phi, phi_0)
    result = json.loads((out / "result.json").read_text())
    assert result["reason"] == "interrupted" and (result["start"], result["best_start"]) == (1, 0)
    history = (out / "starts" / "0" / "history.csv").read_text()
    assert (out / "history.csv").read_text() == history
    best_row = history.splitlines()[1 + result["best_iteration"]]  # the saved design's
    assert result["objective_mm"] == pytest.approx(float(best_row.split(",")[1]))


def test_start_designs_pass_the_checks():
    cfg = _cfg()
    from dea_fenicsx.optim.analysis import Problem

    problem = Problem.build(cfg)
    # no minimum feature (set off): no coarse-first start
    free = config.replace(cfg, min_feature=0.0)
    designs = starts.start_designs(free, problem, 6)
    labels = [d[0] for d in designs]
    assert labels == [
        "holes 8 x 8",
        "intuitive (same area)",
        "holes 4 x 4",
        "holes 6 x 6",
        "holes 10 x 10",
        "holes 12 x 12",
    ]
    assert [d[2] for d in designs] == [1.0] * 6
    for _, phi, _ in designs[1:]:
        frac = levelset.exact_area(phi, problem.grid) / cfg.side**2
        assert frac == pytest.approx(0.45, abs=0.05)  # holes of ~1 grid spacing: coarse
    # with one (the default 1 mm), start 2 is the holes lattice with the coarse first phase
    assert cfg.min_feature == pytest.approx(1e-3)
    coarse = starts.start_designs(cfg, problem, 4)
    assert [d[0] for d in coarse] == [*labels[:2], "holes 8 x 8, coarse first (x 8)", labels[2]]
    assert [d[2] for d in coarse] == [1.0, 1.0, starts.COARSE_START, 1.0]
    assert coarse[2][1] is None  # the configured lattice


def test_cli_options():
    args = _parser().parse_args(
        ["optimize", "case1", "--starts", "3", "--area-constraint", "at-most"]
    )
    cfg = _config(args)
    assert cfg.optimization["starts"] == 3 and cfg.optimization["area_constraint"] == "at-most"
    cfg = _config(_parser().parse_args(["optimize", "case1"]))
    assert cfg.optimization["starts"] == 1 and cfg.optimization["area_constraint"] == "equal"
    with pytest.raises(config.ConfigError, match="--starts"):
        _config(_parser().parse_args(["optimize", "case1", "--starts", "0"]))
