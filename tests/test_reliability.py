"""Reliability: bad input, solver failure, interruption and resume, reproducibility (issue 7).

The optimisation runs are real subprocesses of the command line (``main()`` of
``dea_fenicsx.app.cli``); the report step at the end of ``optimize`` (pictures, animation,
masks) is stubbed out there because it is not what is tested and takes most of the time.
"""

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx import config, levelset
from dea_fenicsx.app.cli import main
from dea_fenicsx.app.run import FAILURE_JSON, LAST_CONVERGED, finite, optimize_case
from dea_fenicsx.base import checkpoint
from dea_fenicsx.optim import CHECKPOINT, HISTORY_FIELDS, Optimizer, analysis
from dea_fenicsx.state import SolverDivergedError
from dea_fenicsx.state.functionals import StateFunctionals

ROOT = Path(__file__).resolve().parents[1]
ENV = {
    **os.environ,
    "OMPI_ALLOW_RUN_AS_ROOT": "1",
    "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
    "OMPI_MCA_rmaps_base_oversubscribe": "1",
}
# the command line with the report step stubbed (see the module docstring); with
# NO_VERIFY=1 also without the conforming-mesh verification (the mpirun run: only its
# history is compared)
CLI = """
import functools, os, sys
try:
    import dea_fenicsx.app.report as r
    r.produce = lambda *a, **k: None
except ImportError:
    pass
if os.environ.get("NO_VERIFY") == "1":
    import dea_fenicsx.app.run as run
    run.optimize_case = functools.partial(run.optimize_case, verify=False)
from dea_fenicsx.app.cli import main
sys.exit(main(sys.argv[1:]))
"""
# a small Case I whose smoothing the mesh resolves (at mesh 8 with the default 0.5 mm the
# symmetric initial holes are a numerical saddle: the motion is round-off)
SMALL_CASE1 = Path(__file__).parent / "data" / "small_case1.toml"
# the warm solves converged to 1e-10 N (default 1e-7): a resumed run's first, cold solve then
# lands on the uninterrupted run's state to round-off, not to the solver tolerance
OPT_ARGS = ["optimize", str(SMALL_CASE1), "--quiet", "--solver", "warm_atol=1e-10"]
# relative difference of the final objective and the history after kill + resume (issue 20
# asks 1e-8; measured at the default warm_atol up to 8e-7)
TIGHT_RESUME = 1e-8
# issue 16: serial and mpirun -n 2 histories equal to 1e-6 over 20 iterations (measured
# with the regularised velocity: 2e-13 on the multiplier and the motion)
PARALLEL_RTOL = 1e-6

comm = MPI.COMM_WORLD


def _cli(args, nproc=1) -> list[str]:
    cmd = [sys.executable, "-c", CLI, *map(str, args)]
    return ["mpirun", "-n", str(nproc), *cmd] if nproc > 1 else cmd


def _popen(args, nproc=1, verify=True) -> subprocess.Popen:
    return subprocess.Popen(
        _cli(args, nproc),
        cwd=ROOT,
        env={**ENV, "NO_VERIFY": "0" if verify else "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(proc: subprocess.Popen, what: str, timeout: float = 300) -> None:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, f"{what} failed ({proc.returncode}):\n{out}\n{err}"


def _history(path: Path) -> dict[str, np.ndarray]:
    with open(path / "history.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in HISTORY_FIELDS}


def _no_nan_inf(folder: Path) -> None:
    """No result file of the folder holds NaN or Inf (JSON strictly, every CSV cell, npz)."""

    def walk(value, where):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(v, f"{where}.{k}")
        elif isinstance(value, list):
            for i, v in enumerate(value):
                walk(v, f"{where}[{i}]")
        elif isinstance(value, float):
            assert np.isfinite(value), where

    def refuse(constant):
        raise AssertionError(f"{constant} in a JSON file")

    for path in sorted(folder.iterdir()):
        if path.suffix == ".json":
            walk(json.loads(path.read_text(), parse_constant=refuse), path.name)
        elif path.suffix == ".csv":
            for row in csv.reader(path.read_text().splitlines()):
                for cell in row:
                    try:
                        number = float(cell)
                    except ValueError:
                        continue
                    assert np.isfinite(number), f"{path.name}: {cell}"
        elif path.suffix == ".npz":
            for key, value in checkpoint.read_npz(path).items():
                if value.dtype.kind == "f":
                    assert np.all(np.isfinite(value)), f"{path.name}:{key} not finite"


@pytest.fixture(autouse=True)
def petsc_options_untouched():
    """Every state puts PETSc's global options database back as it found it, so that a
    test's ``[solver.petsc]`` cannot leak into later states of the same process."""
    from petsc4py import PETSc

    before = PETSc.Options().getAll()
    yield
    assert PETSc.Options().getAll() == before


@pytest.fixture
def shared_tmp(tmp_path) -> Path:
    """A temporary folder that all MPI ranks share (rank 0's)."""
    return Path(comm.bcast(str(tmp_path), root=0))


@pytest.fixture
def no_report(monkeypatch):
    """Skip the pictures/animation step at the end of optimize_case (if there is one)."""
    try:
        import dea_fenicsx.app.report as report
    except ImportError:
        return
    monkeypatch.setattr(report, "produce", lambda *a, **k: None)


def _toml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


TARGET = "[[targets]]\npoint_mm = [0.0, 0.0]\ndirection = [1.0, 0.0]\n"


# ---------------------------------------------------------------------------------------
# Bad input: exit status 2, one message, no traceback (unless --debug)
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "content, expected",
    [
        ('name = "x"\n[membrane\nside_mm = 40\n', "malformed TOML"),
        ('name = "x"\n' + TARGET + "[loading]\nvoltage_kV = -2\n", "'loading.voltage_kV' = -2"),
        ('name = "x"\n' + TARGET + "[materal]\nmodel = 'gent'\n", "did you mean 'material'"),
        (
            'name = "x"\n' + TARGET + "[solver.petsc]\nsnes_max_it = 'many'\n",
            "'solver.petsc.snes_max_it' = 'many': PETSc refused it: Input string many",
        ),
    ],
)
def test_bad_config_exits_2_with_one_message(tmp_path, capsys, content, expected):
    path = _toml(tmp_path / "c.toml", content)
    assert main(["solve", str(path)]) == 2
    err = capsys.readouterr().err
    assert expected in err and str(path) in err
    assert "Traceback" not in err and err.count("\n") == 1


def _bad_npz(path: Path, kind: str) -> Path:
    grid = levelset.Grid.square(0.02, 21)
    if kind == "garbage":
        path.write_bytes(b"PK\x03\x04 this is not a zip archive")
    elif kind == "missing-key":
        np.savez(path, x=grid.x, y=grid.y)
    elif kind == "nan":
        phi = -grid.X.copy()
        phi[3, 4] = np.nan
        np.savez(path, x=grid.x, y=grid.y, phi=phi)
    elif kind == "shape":
        np.savez(path, x=grid.x, y=grid.y, phi=np.zeros((5, 7)))
    return path


@pytest.mark.parametrize("kind", ["garbage", "missing-key", "nan", "shape", "absent"])
def test_bad_levelset_file_exits_2(tmp_path, capsys, kind):
    path = tmp_path / "levelset.npz"
    if kind != "absent":
        _bad_npz(path, kind)
    assert main(["solve", "case1", "--mesh", "4", "--design", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "Traceback" not in err and err.count("\n") == 1


def test_missing_config_file_and_debug_traceback(tmp_path, capsys):
    """A real process: status 2 and one line, no traceback; with --debug the traceback."""
    missing = tmp_path / "nope.toml"
    res = subprocess.run(
        [sys.executable, "-m", "dea_fenicsx", "solve", str(missing)],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=ROOT,
        timeout=120,
    )
    assert res.returncode == 2
    assert "not found" in res.stderr and "Traceback" not in res.stderr
    assert res.stderr.strip().count("\n") == 0
    # --debug re-raises: the interpreter prints the traceback
    with pytest.raises(config.ConfigError, match="not found"):
        main(["--debug", "solve", str(missing)])
    bad = _bad_npz(tmp_path / "bad.npz", "garbage")
    with pytest.raises(levelset.LevelSetFileError):
        main(["--debug", "solve", "case1", "--mesh", "4", "--design", str(bad)])


def test_bad_checkpoint_on_resume_exits_2(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / CHECKPOINT).write_bytes(b"\x00garbage")
    args = ["optimize", "case1", "--mesh", "4", "--max-iter", "1", "--out", str(run)]
    assert main([*args, "--quiet", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "checkpoint.npz: cannot be read" in err and "Traceback" not in err
    # a checkpoint of another grid
    checkpoint.write_npz(
        run / CHECKPOINT,
        phi=np.zeros((11, 11)),
        lam=np.zeros(1),
        targets=np.full(1, 0.45),
        **{k: np.float64(v) for k, v in dict(xi=1, step=1e-3, jref=1, motion=0).items()},
        **{k: np.int64(0) for k in ("rejections", "stalls", "restarted", "unregularised")},
        **{k: np.int64(0) for k in ("phase", "phase_start", "feasible")},
        history=np.zeros((0, len(HISTORY_FIELDS))),
        snapshots=np.zeros((0, 11, 11)),
        reason=np.array(""),
    )
    assert main([*args, "--quiet", "--resume"]) == 2
    assert "does not match the grid" in capsys.readouterr().err


def test_resume_with_another_configuration_exits_2(tmp_path, capsys, no_report):
    run = tmp_path / "run"
    cfg = config.replace(config.load("case1"), mesh_n=4)
    optimize_case(cfg, run, max_iter=2, quiet=True, verify=False)
    args = ["optimize", "case1", "--mesh", "4", "--out", str(run), "--quiet", "--resume"]
    assert main([*args, "--area-fraction", "0.3"]) == 2
    err = capsys.readouterr().err
    assert "written with another configuration (differences in area_fraction)" in err
    assert main([*args[:3], "6", *args[4:]]) == 2
    assert "differences in mesh_n" in capsys.readouterr().err
    # the stopping settings may change: more iterations carry on from the checkpoint
    record = optimize_case(cfg, run, resume=True, max_iter=4, quiet=True, verify=False)
    assert record["iterations"] == 4
    np.testing.assert_array_equal(_history(run)["iteration"], np.arange(4))


# ---------------------------------------------------------------------------------------
# Solver failure: a clear error, the last converged state in the run folder
# ---------------------------------------------------------------------------------------


def test_snes_failure_is_a_clear_error(tmp_path, capsys):
    """snes_max_it = 1 through [solver.petsc]: the voltage cannot be reached."""
    path = _toml(
        tmp_path / "c.toml",
        'name = "maxit"\n' + TARGET + "[loading]\nmax_halvings = 2\n"
        "[solver.petsc]\nsnes_max_it = 1\n",
    )
    assert main(["solve", str(path), "--mesh", "4"]) == 2
    err = capsys.readouterr().err
    assert "SNES diverged at" in err and "kV" in err and "DIVERGED_MAX_IT" in err
    assert "Newton iterations" in err and "last converged voltage" in err
    assert "Traceback" not in err


def test_petsc_error_is_one_message(tmp_path, capsys):
    """An accepted but unsuitable preconditioner: PETSc's error, not a traceback."""
    path = _toml(
        tmp_path / "c.toml", 'name = "bddc"\n' + TARGET + '[solver.petsc]\npc_type = "bddc"\n'
    )
    assert main(["solve", str(path), "--mesh", "4"]) == 2
    err = capsys.readouterr().err
    assert "PETSc failed with error code" in err and "[solver.petsc]" in err
    assert "Traceback" not in err and err.count("\n") == 1


@pytest.mark.mpi
def test_divergence_writes_last_converged_state(shared_tmp, no_report):
    """Far beyond pull-in: the run stops with the state of the last converged voltage."""
    cfg = config.from_dict(
        {
            "name": "huge",
            "targets": [{"point_mm": [0.0, 0.0], "direction": [1.0, 0.0]}],
            "loading": {"voltage_kV": 40.0, "max_halvings": 2},
            "mesh": {"n": 4},
        }
    )
    out = shared_tmp / "run"
    with pytest.raises(SolverDivergedError) as info:
        optimize_case(cfg, out, max_iter=3, quiet=True, verify=False)
    err = info.value
    msg = str(err)
    assert err.voltage_reached < err.voltage_tried <= 40e3
    assert f"last converged voltage {err.voltage_reached / 1e3:.4g} kV" in msg
    assert err.reason in msg and LAST_CONVERGED in msg and FAILURE_JSON in msg
    # what would start: the ramp's end, of the voltage asked
    reached = f"{err.voltage_reached / 1e3:.4g}"
    assert f"no equilibrium beyond {reached} kV of the 40 kV asked (a lower --voltage)" in msg
    comm.barrier()
    details = json.loads((out / FAILURE_JSON).read_text())
    assert details["voltage_reached_kV"] == pytest.approx(err.voltage_reached / 1e3)
    assert details["converged_reason"] == err.reason
    assert details["objective_mm"] > 0  # the membrane did move, up to the last voltage
    assert (out / LAST_CONVERGED).exists()
    import h5py

    with h5py.File(out / LAST_CONVERGED.replace(".xdmf", ".h5"), "r") as h5:
        arrays = []
        h5.visititems(lambda n, d: arrays.append(d[()]) if isinstance(d, h5py.Dataset) else None)
    assert arrays and all(np.all(np.isfinite(a)) for a in arrays)
    _no_nan_inf(out)


# ---------------------------------------------------------------------------------------
# Optimiser: rejected steps, a clean stop, no NaN in any result file
# ---------------------------------------------------------------------------------------


def _small_case1(**opt) -> config.Config:
    cfg = config.load("case1")
    # no stop on a small step, and no Armijo rejection of a reinitialised step on this
    # coarse mesh: these tests count iterations and the rejections they force (the holes
    # pattern is nearly stationary on it: the area model's multiplier moves it by ~1e-13 m)
    opt = {**cfg.optimization, "min_iter": 0, "step_tol": 1e-14, "reinit_every": 5, **opt}
    return config.replace(cfg, mesh_n=8, optimization=opt)


def test_failed_step_is_retried_with_half_the_step(monkeypatch):
    cfg = _small_case1(max_iter=8)
    problem = analysis.Problem.build(cfg)
    opt = Optimizer(problem)
    moves, failed_before = [], []  # (base design, step) of each move; moves before a failure
    solve = problem.solve

    def failing_solve(phi, *args, **kwargs):
        failing_solve.calls += 1
        if failing_solve.calls in (5, 6):  # 1: intuitive reference, 2: iteration 0, ...
            failed_before.append(len(moves))
            raise SolverDivergedError(3e3, 6e3, "DIVERGED_LINE_SEARCH", 7)
        return solve(phi, *args, **kwargs)

    failing_solve.calls = 0
    move = opt.projection.move

    def logged_move(phi, vn, step):
        moves.append((phi, step))
        return move(phi, vn, step)

    monkeypatch.setattr(problem, "solve", failing_solve)
    monkeypatch.setattr(opt.projection, "move", logged_move)
    result = opt.run(max_iter=8)
    assert result.reason == "maximum iterations" and result.iterations == 8
    assert len(failed_before) == 2 and result.rejected >= 2
    # the design of move i-1 failed: move i starts from the same accepted design, half step
    for i in failed_before:
        (base, step), (retry_base, retry_step) = moves[i - 1], moves[i]
        assert retry_base is base and retry_step == pytest.approx(step / 2)
    # two failures in a row (solves 5 and 6): the second retry moves the same design by a
    # quarter of the step (the multiplier search moves it several times in between)
    first, second = failed_before
    assert moves[second][0] is moves[first - 1][0]
    assert moves[second][1] == pytest.approx(moves[first - 1][1] / 4)
    assert [r["iteration"] for r in result.history] == list(range(8))
    assert all(np.isfinite(r["objective_mm"]) for r in result.history)


@pytest.mark.mpi
def test_too_many_rejections_stop_cleanly_with_best_design(shared_tmp, monkeypatch, no_report):
    # only the forced failures reject steps here (no rise of L is large enough)
    cfg = _small_case1(max_iter=30, max_rejections=3, reject_tol=10.0)
    accepted = []  # (phi, objective) of converged loop solves
    solve = analysis.Problem.solve

    def failing_solve(self, phi, voltage=None, warm=True):
        if warm and len(accepted) >= 4:  # loop solves after the 4th fail; final (cold) do not
            raise SolverDivergedError(1e3, 6e3, "DIVERGED_MAX_IT", 25)
        info = solve(self, phi, voltage, warm)
        if warm:
            accepted.append((phi.copy(), -self.state.objective() * 1e3))
        return info

    monkeypatch.setattr(analysis.Problem, "solve", failing_solve)
    out = shared_tmp / "run"
    record = optimize_case(cfg, out, quiet=True, verify=False)
    comm.barrier()
    assert record["reason"] == "too many rejected steps" and not record["converged"]
    assert record["rejected_steps"] == 4  # max_rejections + 1
    hist = _history(out)
    assert len(hist["iteration"]) == record["iterations"] == 3  # solves 2-4 were accepted
    # the saved design is the best accepted one that meets the area (within 1 % of f), else
    # the last accepted one
    _, phi = levelset.load_npz(out / "levelset.npz")
    assert hist["objective_mm"][-1] == accepted[-1][1]
    f = np.asarray(hist["area_fraction"], dtype=float)
    J = np.asarray(hist["objective_mm"], dtype=float)
    feasible = np.flatnonzero(np.abs(f - cfg.area_fraction) <= 0.01 * cfg.area_fraction)
    best = feasible[np.argmax(J[feasible])] if len(feasible) else len(J) - 1
    assert record["best_iteration"] == (best if len(feasible) else -1)
    np.testing.assert_array_equal(phi, accepted[best + 1][0])  # accepted[0]: intuitive
    _no_nan_inf(out)


def test_nan_never_reaches_a_result_file(shared_tmp, monkeypatch, no_report):
    """A NaN objective at one iteration is a rejected step, not a history row."""
    cfg = _small_case1(max_iter=6)
    calls = {"n": 0}
    objective = StateFunctionals.objective

    def nan_objective(self):
        calls["n"] += 1
        return float("nan") if calls["n"] == 4 else objective(self)

    monkeypatch.setattr(StateFunctionals, "objective", nan_objective)
    out = shared_tmp / "run"
    record = optimize_case(cfg, out, quiet=True, verify=False)
    comm.barrier()
    assert record["rejected_steps"] >= 1 and record["iterations"] == 6
    assert np.all(np.isfinite(_history(out)["objective_mm"]))
    _no_nan_inf(out)
    # and the guard of result.json: non-finite values become null and are listed
    bad = []
    clean = finite({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": 2}}, bad=bad)
    assert clean == {"a": None, "b": [1.0, None], "c": {"d": 2}} and bad == ["a", "b[1]"]
    with pytest.raises(ValueError):
        checkpoint.write_json(shared_tmp / "x.json", {"a": float("nan")})


# ---------------------------------------------------------------------------------------
# Voltage sweep: loss of stability is reported as such
# ---------------------------------------------------------------------------------------


def test_voltage_sweep_reports_loss_of_stability():
    sweep = pytest.importorskip("dea_fenicsx.app.sweep")
    cfg = config.replace(config.load("case1"), mesh_n=4, max_halvings=2)
    problem = analysis.Problem.build(cfg)
    volts = np.linspace(0.0, 40e3, 6)
    res = sweep.sweep_design(problem, problem.intuitive(), "intuitive", volts)
    assert res.stopped, "a sweep far beyond pull-in must stop early"
    assert "stabil" in res.stopped or "no equilibrium" in res.stopped
    assert 0 < res.last_converged_kV < 40
    assert np.all(np.isfinite(res.objective_mm))
    assert res.voltages_kV == sorted(res.voltages_kV)


def test_voltage_sweep_command_reports_it(tmp_path, capsys):
    """``sweep voltage`` on a run folder: exits 0, says where it stopped, files finite."""
    pytest.importorskip("dea_fenicsx.app.sweep")
    report = pytest.importorskip("dea_fenicsx.app.report")
    cfg = config.replace(config.load("case1"), mesh_n=4, max_halvings=2)
    grid = analysis.design_grid(cfg)
    run = tmp_path / "run"
    run.mkdir()
    levelset.save_npz(run / "levelset.npz", grid, -grid.X)
    checkpoint.write_json(run / report.CONFIG_FILE, report.config_to_dict(cfg))
    assert main(["sweep", "voltage", str(run), "--to", "40", "--steps", "4", "--quiet"]) == 0
    summary = json.loads((run / "sweep_voltage.json").read_text())
    for design in summary["designs"].values():
        assert design["stopped"] and 0 < design["last_converged_kV"] < 40
        crit = design["critical"]  # the branch continued from there, to 0.01 kV
        assert design["last_converged_kV"] <= crit["critical_voltage_kV"]
        assert crit["first_failed_kV"] - crit["critical_voltage_kV"] <= 0.01
    with open(run / "sweep_voltage.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[0]["optimized_min_eigenvalue"]) == float(rows[0]["intuitive_min_eigenvalue"])
    assert float(rows[1]["intuitive_min_eigenvalue"]) > 0
    _no_nan_inf(run)


# ---------------------------------------------------------------------------------------
# kill -9 and resume; serial determinism; mpirun -n 2 == serial
# ---------------------------------------------------------------------------------------


def _kill_at_random_iteration(out: Path, rng: random.Random) -> int:
    """Start the 30-iteration run, SIGKILL it once the checkpoint shows k iterations."""
    for attempt in range(3):
        k = rng.randint(3, 18 - 5 * attempt)
        proc = _popen([*OPT_ARGS, "--max-iter", "30", "--out", out])
        ckpt, seen, done = out / CHECKPOINT, None, 0
        while proc.poll() is None:
            try:
                stamp = ckpt.stat().st_mtime_ns
            except FileNotFoundError:
                stamp = None
            if stamp is not None and stamp != seen:
                seen = stamp
                done = len(checkpoint.read_npz(ckpt)["history"])
                if done >= k:
                    proc.send_signal(signal.SIGKILL)
                    proc.wait()
                    break
            time.sleep(0.001)
        proc.communicate()
        if proc.returncode == -signal.SIGKILL:
            assert not (out / "result.json").exists()
            return done
        for f in out.iterdir():  # finished before it could be killed: again, earlier
            f.unlink()
    pytest.fail("the run always finished before it could be killed")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two uninterrupted serial runs, a killed-and-resumed one and an mpirun -n 2 one."""
    base = tmp_path_factory.mktemp("runs")
    a, b, k, p = (base / n for n in ("a", "b", "killed", "mpi"))
    procs = {
        "a": _popen([*OPT_ARGS, "--max-iter", "30", "--out", a]),
        "b": _popen([*OPT_ARGS, "--max-iter", "30", "--out", b]),
        "mpi": _popen([*OPT_ARGS, "--max-iter", "20", "--out", p], nproc=2, verify=False),
    }
    seed = random.SystemRandom().randrange(2**32)
    killed_at = _kill_at_random_iteration(k, random.Random(seed))
    resumed = _popen([*OPT_ARGS, "--max-iter", "30", "--out", k, "--resume"])
    for name, proc in procs.items():
        _finish(proc, name)
    _finish(resumed, "resume")
    return {"a": a, "b": b, "killed": k, "mpi": p, "killed_at": killed_at, "seed": seed}


def test_kill_9_then_resume_reaches_the_same_objective(runs):
    a, k = runs["a"], runs["killed"]
    where = f"killed after {runs['killed_at']} iterations (seed {runs['seed']})"
    ra = json.loads((a / "result.json").read_text())
    rk = json.loads((k / "result.json").read_text())
    # the run may stop on its own before the 30-iteration cap; the resumed one stops there too
    n = ra["iterations"]
    assert rk["iterations"] == n and 20 <= n <= 30 and rk["reason"] == ra["reason"], where
    rel = abs(rk["objective_mm"] - ra["objective_mm"]) / abs(ra["objective_mm"])
    assert rel < TIGHT_RESUME, f"{where}: relative difference {rel:.3g}"
    ha, hk = _history(a), _history(k)
    np.testing.assert_array_equal(hk["iteration"], np.arange(n))
    np.testing.assert_allclose(
        hk["objective_mm"], ha["objective_mm"], rtol=TIGHT_RESUME, atol=1e-10
    )
    assert not list(k.glob(".*.tmp")), "a partially written file was left behind"
    _no_nan_inf(k)


def test_two_serial_runs_give_identical_history(runs):
    """Bit-identical history.csv except the wall-clock column ``step_s``."""

    def without_time(path: Path) -> list[list[str]]:
        with open(path / "history.csv", newline="") as f:
            rows = list(csv.reader(f))
        col = rows[0].index("step_s")
        return [r[:col] + r[col + 1 :] for r in rows]

    assert without_time(runs["a"]) == without_time(runs["b"])
    _, pa = levelset.load_npz(runs["a"] / "levelset.npz")
    _, pb = levelset.load_npz(runs["b"] / "levelset.npz")
    assert np.array_equal(pa, pb)
    ra = json.loads((runs["a"] / "result.json").read_text())
    rb = json.loads((runs["b"] / "result.json").read_text())
    assert ra["objective_mm"] == rb["objective_mm"]


def test_mpirun_2_matches_serial_history(runs):
    hs, hp = _history(runs["a"]), _history(runs["mpi"])
    assert len(hp["iteration"]) == 20
    for key in ("objective_mm", "area_fraction", "lagrange_multiplier", "move_mm"):
        # absolute floor: the first objective of the symmetric holes is ~1e-9 mm, the first
        # multiplier 0
        np.testing.assert_allclose(
            hp[key], hs[key][:20], rtol=PARALLEL_RTOL, atol=1e-9, err_msg=key
        )


def test_background_checkpoint_writer_copies_orders_and_reraises(tmp_path):
    """The optimiser's background checkpoint writes: the arrays are taken at submission, the
    last submitted archive is the one on disk after ``wait``, and a failed write raises."""
    writer = checkpoint.BackgroundWriter()
    phi = np.arange(6.0)
    path = tmp_path / "ckpt.npz"
    for k in range(5):
        phi[:] = k
        writer.write_npz(path, phi=phi, k=np.int64(k))
        phi[:] = -1.0  # changed right after submission: the archive keeps the submitted copy
    writer.wait()
    data = checkpoint.read_npz(path)
    assert int(data["k"]) == 4 and np.all(data["phi"] == 4.0)
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind
    writer.write_npz(tmp_path / "missing" / "deeper" / "x.npz", a=phi)
    writer.wait()  # parent folders are created
    (tmp_path / "file").write_text("")
    writer.write_npz(tmp_path / "file" / "x.npz", a=phi)  # a file where a folder should be
    with pytest.raises(OSError):
        writer.wait()
    writer.wait()  # the error is raised once
