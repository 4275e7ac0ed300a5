"""Run folders (issue 20): the lock, design-grid coverage, permissions, ``--petsc``, failed
writes, interruption and the memory estimate.

The optimisation runs that are signalled or raced are real subprocesses of the command line
with the report step stubbed out (``tests/test_reliability.py`` explains why).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dea_fenicsx import config, levelset
from dea_fenicsx.app import runlock
from dea_fenicsx.app.cli import main
from dea_fenicsx.app.report import CONFIG_FILE, config_to_dict, read_design
from dea_fenicsx.base import checkpoint

ROOT = Path(__file__).resolve().parents[1]
ENV = {
    **os.environ,
    "OMPI_ALLOW_RUN_AS_ROOT": "1",
    "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
    "OMPI_MCA_rmaps_base_oversubscribe": "1",
}
CLI = """
import sys
import dea_fenicsx.app.report as r
r.produce = lambda *a, **k: None
from dea_fenicsx.app.cli import main
sys.exit(main(sys.argv[1:]))
"""
# the command line with every iteration stretched to half a second at least
SLOW_CLI = CLI.replace(
    "from dea_fenicsx.app.cli import main",
    """import time
from dea_fenicsx.optim.optimizer import Optimizer
step = Optimizer._iteration
def slow(self, *a, **k):
    t0 = time.perf_counter()
    go_on = step(self, *a, **k)
    time.sleep(max(0.0, 0.5 - (time.perf_counter() - t0)))
    return go_on
Optimizer._iteration = slow
from dea_fenicsx.app.cli import main""",
)
SMALL_CASE1 = Path(__file__).parent / "data" / "small_case1.toml"
# a process that takes the lock of a folder, says so and waits (killed by the test)
HOLDER = """
import sys, time
from dea_fenicsx.app import runlock
with runlock.hold(sys.argv[1]):
    print("locked", flush=True)
    time.sleep(600)
"""


def _popen(args, cli: str = CLI, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", cli, *map(str, args)],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _holder(folder: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(folder)],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def _run_folder(path: Path, cfg: config.Config) -> Path:
    """A run folder with a design and the configuration, as ``optimize`` leaves it."""
    grid = levelset.Grid.square(cfg.half, cfg.grid_n)
    levelset.save_npz(path / "levelset.npz", grid, -grid.X)
    checkpoint.write_json(path / CONFIG_FILE, config_to_dict(cfg))
    return path


# ---------------------------------------------------------------------------------------
# The lock of a run folder
# ---------------------------------------------------------------------------------------


def test_two_runs_race_for_one_folder(tmp_path):
    """Two real optimisations into one folder: one runs, the other exits 2 naming it.

    Started together, the two reach the lock within their start-ups' difference; the
    winner's six iterations are stretched to half a second each (``SLOW_CLI``), so that it
    still holds the lock then on a loaded machine (unstretched, the small case's four
    iterations took less than a loaded start-up, and both ran one after the other)."""
    out = tmp_path / "run"
    args = ["optimize", SMALL_CASE1, "--quiet", "--max-iter", "6", "--no-verify", "--out", out]
    a = _popen([*args, "--area-fraction", "0.4"], cli=SLOW_CLI)
    b = _popen([*args, "--area-fraction", "0.5"], cli=SLOW_CLI)
    (_, ea), (_, eb) = a.communicate(timeout=300), b.communicate(timeout=300)
    codes = sorted([a.returncode, b.returncode])
    assert codes == [0, 2], f"{a.returncode}: {ea}\n{b.returncode}: {eb}"
    winner, loser_err = (a, eb) if a.returncode == 0 else (b, ea)
    assert f"is in use by process {winner.pid} " in loser_err, loser_err
    assert "optimize" in loser_err and "Traceback" not in loser_err
    # the folder holds one run's files only: the winner's area fraction everywhere
    f = 0.4 if winner is a else 0.5
    result = json.loads((out / "result.json").read_text())
    assert result["area_fraction_target"] == f
    assert len(checkpoint.read_npz(out / "checkpoint.npz")["history"]) == result["iterations"]
    assert not (out / runlock.LOCK_FILE).exists()  # released at the end


# a holder that takes the flock and writes its record only later (as the tool does, with the
# time between the two stretched), over the record of a dead holder
SLOW_HOLDER = """
import fcntl, json, os, socket, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
print("locked", flush=True)
time.sleep(float(sys.argv[2]))
os.ftruncate(fd, 0)
record = {"pid": os.getpid(), "host": socket.gethostname(), "command": "slow", "started": "now"}
os.pwrite(fd, json.dumps(record).encode(), 0)
time.sleep(600)
"""

# ROUNDS races of two forked processes for one folder (MPI left uninitialised, so that
# forking is safe); prints the loser's message of every round whose winner it does not name
RACES = """
import mpi4py
mpi4py.rc.initialize = False
import os, sys
from pathlib import Path
from dea_fenicsx.app import runlock

folder, rounds = Path(sys.argv[1]), int(sys.argv[2])
bad = 0
for _ in range(rounds):
    go_r, go_w = os.pipe()
    out_r, out_w = os.pipe()
    done_r, done_w = os.pipe()
    kids = []
    for _ in range(2):
        pid = os.fork()
        if pid == 0:
            os.read(go_r, 1)
            try:
                runlock._acquire(folder)
                os.write(out_w, f"won {os.getpid()}\\n".encode())
                os.read(done_r, 1)
                runlock._release(folder)
            except runlock.RunFolderBusy as err:
                os.write(out_w, f"lost {err}\\n".encode())
            os._exit(0)
        kids.append(pid)
    os.write(go_w, b"xx")
    lines = []
    with os.fdopen(out_r) as f:
        os.close(out_w)
        while len(lines) < 2:
            lines.append(f.readline().strip())
            if lines[-1].startswith("lost"):
                os.write(done_w, b"x")
    for pid in kids:
        os.waitpid(pid, 0)
    won = [s.split()[1] for s in lines if s.startswith("won")]
    lost = [s for s in lines if s.startswith("lost")]
    if len(won) != 1 or len(lost) != 1 or f"by process {won[0]} " not in lost[0]:
        bad += 1
        print(lines, flush=True)
    for fd in (go_r, go_w, done_r, done_w):
        os.close(fd)
print(f"bad {bad} of {rounds}")
"""


def test_a_refused_writer_waits_for_the_holders_record(tmp_path):
    """Between the holder's flock and its record the file is empty or names a dead holder:
    the refused writer names the holder that has the lock, never '?' or the dead one."""
    folder = tmp_path / "run"
    folder.mkdir()
    lock = folder / runlock.LOCK_FILE
    lock.write_text(json.dumps({"pid": 2**22 + 7, "host": os.uname().nodename}))
    slow = subprocess.Popen(
        [sys.executable, "-c", SLOW_HOLDER, str(lock), "0.5"], stdout=subprocess.PIPE, text=True
    )
    try:
        assert slow.stdout.readline().strip() == "locked"
        with pytest.raises(runlock.RunFolderBusy, match=f"by process {slow.pid} "):
            with runlock.hold(folder):
                pass
    finally:
        slow.kill()
        slow.wait()


def test_two_writers_racing_always_name_the_winner(tmp_path):
    """100 races of two processes for one folder: one wins, the other names it, every time."""
    folder = tmp_path / "run"
    folder.mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", RACES, str(folder), "100"],
        cwd=ROOT,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "bad 0 of 100", proc.stdout


def test_held_folder_refuses_writers_not_readers(tmp_path, capsys):
    cfg = config.replace(config.load(SMALL_CASE1), mesh_n=4)
    run = _run_folder(tmp_path / "run", cfg)
    holder = _holder(run)
    try:
        busy = f"is in use by process {holder.pid} "
        assert main(["report", str(run), "--only", "mask"]) == 2
        assert busy in capsys.readouterr().err
        assert main(["sweep", "voltage", str(run), "--to", "1", "--steps", "1", "-q"]) == 2
        assert busy in capsys.readouterr().err
        assert main(["solve", "case1", "--mesh", "4", "--out", str(run)]) == 2
        assert busy in capsys.readouterr().err
        # readers: the design of the folder, a sweep that writes elsewhere
        t0 = time.perf_counter()
        design = ["--design", str(run / "levelset.npz")]
        assert main(["solve", str(SMALL_CASE1), "--mesh", "4", *design]) == 0
        other = tmp_path / "other"
        sweep = ["sweep", "voltage", str(run), "--to", "1", "--steps", "1", "-q"]
        assert main([*sweep, "--out", str(other)]) == 0
        assert time.perf_counter() - t0 < 60
        assert (other / "sweep_voltage.csv").is_file()
    finally:
        holder.kill()
        holder.wait()


def test_stale_lock_after_kill_9_is_taken_over(tmp_path, capsys):
    run = tmp_path / "run"
    holder = _holder(run)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert (run / runlock.LOCK_FILE).exists()  # left behind by the killed process
    assert main(["solve", "case1", "--mesh", "4", "--out", str(run)]) == 0
    err = capsys.readouterr().err
    assert f"taking over the stale lock of process {holder.pid} " in err
    assert not (run / runlock.LOCK_FILE).exists()


# ---------------------------------------------------------------------------------------
# Design files must cover the membrane
# ---------------------------------------------------------------------------------------


def test_design_grid_must_cover_the_membrane(tmp_path, capsys):
    small = levelset.Grid.square(0.002, 21)  # [-2, 2] mm
    path = tmp_path / "small.npz"
    levelset.save_npz(path, small, -small.X)
    assert main(["solve", "case1", "--mesh", "4", "--design", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "covers x [-2, 2] mm, y [-2, 2] mm" in err
    assert "needs x [-20, 20] mm, y [-20, 20] mm" in err and err.count("\n") == 1
    # nodes at the cell centres of an 80 x 80 partition: covered to half a spacing
    h = 0.04 / 80
    centres = levelset.Grid.over(-0.02 + h / 2, 0.02 - h / 2, -0.02 + h / 2, 0.02 - h / 2, 80, 80)
    need = (-0.02, 0.02, -0.02, 0.02)
    levelset.save_npz(path, centres, -centres.X)
    assert levelset.load_npz(path, cover=need)[0] == centres
    short = levelset.Grid.over(-0.02 + 0.6 * h, 0.02, -0.02, 0.02, 80, 80)  # beyond half
    levelset.save_npz(path, short, -short.X)
    with pytest.raises(levelset.LevelSetFileError, match="covers x"):
        levelset.load_npz(path, cover=need)
    # run folders too (report, sweep voltage)
    cfg = config.load("case1")
    run = tmp_path / "run"
    levelset.save_npz(run / "levelset.npz", small, -small.X)
    with pytest.raises(levelset.LevelSetFileError, match="the membrane needs"):
        read_design(run, cfg)


# ---------------------------------------------------------------------------------------
# --petsc on every command that solves
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["solve", "optimize", "report", "voltage", "area", "bench"])
def test_petsc_option_on_every_solving_command(tmp_path, capsys, command):
    """A value PETSc refuses is reported at once; a name PETSc does not use once the
    solvers are set up, with a did-you-mean among the names PETSc lists (issue 17)."""
    cfg = config.replace(config.load(SMALL_CASE1), mesh_n=4)
    run = _run_folder(tmp_path / "run", cfg)
    args = {
        "solve": ["solve", "case1", "--mesh", "4"],
        "optimize": ["optimize", "case1", "--mesh", "4", "--out", str(tmp_path / "o")],
        "report": ["report", str(run)],
        "voltage": ["sweep", "voltage", str(run), "--steps", "1"],
        "area": ["sweep", "area", "case1", "--fractions", "0.4", "--out", str(tmp_path / "a")],
        "bench": ["bench", "--mesh", "4", "--iterations", "1", "--warmup", "0"],
    }[command]
    assert main([*args, "--petsc", "snes_max_it=many"]) == 2
    err = capsys.readouterr().err
    assert "'--petsc snes_max_it' = 'many': PETSc refused it: Input string many" in err
    assert main([*args, "--petsc", "snes_max_itt=3"]) == 2
    err = capsys.readouterr().err
    assert "PETSc did not use config key 'solver.petsc.snes_max_itt' = '3'" in err
    assert "(or --petsc snes_max_itt): did you mean 'snes_max_it'?" in err
    if command == "solve":
        # a valid option reaches the solver: one Newton step cannot reach the prestretch
        assert main([*args, "--petsc", "snes_max_it=1"]) == 2
        assert "DIVERGED_MAX_IT" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------
# Permissions: every output file as the umask says
# ---------------------------------------------------------------------------------------


def test_every_output_file_follows_the_umask(tmp_path):
    umask = os.umask(0o027)
    try:
        run, solved = tmp_path / "run", tmp_path / "solved"
        opt = ["optimize", str(SMALL_CASE1), "--mesh", "4", "--grid", "21", "--max-iter", "2"]
        assert main([*opt, "--no-verify", "--quiet", "--out", str(run)]) == 0
        assert main(["sweep", "voltage", str(run), "--to", "1", "--steps", "1", "-q"]) == 0
        assert main(["solve", "case1", "--mesh", "4", "--out", str(solved)]) == 0
    finally:
        os.umask(umask)
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    names = {p.name for p in files}
    for expected in (
        "levelset.npz",
        "checkpoint.npz",
        "history.csv",
        "result.json",
        "snapshots.npz",
        "config.json",
        "run.log",
        "mask.svg",
        "fields.h5",
        "evolution.gif",
        "sweep_voltage.csv",
        "state.xdmf",
        "deformed.png",
    ):
        assert expected in names
    modes = {str(p.relative_to(tmp_path)): p.stat().st_mode & 0o777 for p in files}
    assert all(m == 0o640 for m in modes.values()), modes
    for d in (run, solved):
        assert d.stat().st_mode & 0o777 == 0o750


# ---------------------------------------------------------------------------------------
# SIGINT and SIGTERM: the run saved, how to resume, the same result after --resume
# ---------------------------------------------------------------------------------------

# warm solves to 1e-10 N instead of 1e-7 N: a resumed run starts its first solve cold, and
# this keeps the difference to the uninterrupted run's warm start at round-off
TIGHT = ["--solver", "warm_atol=1e-10"]
# 40: the run stops by itself after ~28 iterations, well after the signals at 6 and 12
# (with 20 a run could end before the poller saw its 12th iteration on a loaded machine)
OPTIMIZE = ["optimize", SMALL_CASE1, "--quiet", "--no-verify", "--max-iter", "40", *TIGHT]


def _signal_at(proc: subprocess.Popen, out: Path, iterations: int, signum: int) -> None:
    """Send ``signum`` once the checkpoint in ``out`` holds ``iterations`` iterations."""
    ckpt, seen = out / "checkpoint.npz", None
    while proc.poll() is None:
        try:
            stamp = ckpt.stat().st_mtime_ns
        except FileNotFoundError:
            stamp = None
        if stamp is not None and stamp != seen:
            seen = stamp
            if len(checkpoint.read_npz(ckpt)["history"]) >= iterations:
                proc.send_signal(signum)
                return
        time.sleep(0.002)
    pytest.fail(f"the run ended before {iterations} iterations: {proc.communicate()}")


def test_sigint_and_sigterm_save_the_run_and_resume_reaches_the_same_objective(tmp_path):
    ref, a, b = tmp_path / "ref", tmp_path / "int", tmp_path / "term"
    reference = _popen([*OPTIMIZE, "--out", ref])
    runs = {signal.SIGINT: (a, _popen([*OPTIMIZE, "--out", a]), 6)}
    runs[signal.SIGTERM] = (b, _popen([*OPTIMIZE, "--out", b]), 12)
    for signum, (out, proc, k) in runs.items():
        _signal_at(proc, out, k, signum)
    for signum, (out, proc, k) in runs.items():
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 128 + signum, err
        assert f"interrupted by {signal.Signals(signum).name}" in err and "Traceback" not in err
        assert f"continue with: dea-fenicsx optimize {SMALL_CASE1}" in err
        assert err.rstrip().endswith(f"--out {out} --resume")
        result = json.loads((out / "result.json").read_text())
        assert result["reason"] == "interrupted" and result["iterations"] >= k
        n = len(checkpoint.read_npz(out / "checkpoint.npz")["history"])
        assert n == result["iterations"]
        rows = (out / "history.csv").read_text().splitlines()
        assert len(rows) == 1 + n
        grid, phi = levelset.load_npz(out / "levelset.npz")
        best = result["best_iteration"]
        assert best >= 0 and phi.shape == grid.shape
        assert float(rows[1 + best].split(",")[1]) == result["objective_mm"]
    assert reference.wait(timeout=300) == 0
    for out, _, _ in runs.values():
        resumed = _popen([*OPTIMIZE, "--out", out, "--resume"])
        assert resumed.wait(timeout=300) == 0, resumed.communicate()
    expected = json.loads((ref / "result.json").read_text())
    for out, _, _ in runs.values():
        got = json.loads((out / "result.json").read_text())
        rel = abs(got["objective_mm"] - expected["objective_mm"]) / abs(expected["objective_mm"])
        assert (got["iterations"], got["reason"]) == (expected["iterations"], expected["reason"])
        assert rel < 1e-8, f"{out.name}: relative difference {rel:.3g}"


def test_second_sigint_stops_at_once_with_the_checkpoint_intact(tmp_path):
    out = tmp_path / "run"
    # a finer mesh: an iteration lasts long enough for the second signal to come within it
    proc = _popen([*OPTIMIZE, "--mesh", "40", "--out", out])
    _signal_at(proc, out, 2, signal.SIGINT)
    assert "SIGINT: finishing the current iteration" in proc.stderr.readline()
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGINT and time.perf_counter() - t0 < 2
    assert len(checkpoint.read_npz(out / "checkpoint.npz")["history"]) >= 2
    assert not (out / "result.json").exists()


def test_ctrl_c_to_mpirun_saves_the_run_and_says_what_the_shell_sees(tmp_path):
    """docs/mpi.md: mpirun, signalled itself, sends the ranks SIGTERM odls_base_sigkill_timeout
    seconds later (SIGKILL as long again after it), they save the run, and mpirun exits with
    1 (Open MPI 4.1); the message and result.json say interrupted. 8 s, and iterations
    stretched to 0.5 s at least, so that the run is still going when mpirun passes the
    signal on (on a quiet machine it would end by itself first) and the ranks have the
    time to finish their iteration and save when the machine's cores are busy."""
    out = tmp_path / "run"
    env = {**ENV, "OMPI_MCA_odls_base_sigkill_timeout": "8"}
    proc = subprocess.Popen(
        ["mpirun", "-n", "2", sys.executable, "-c", SLOW_CLI, *map(str, OPTIMIZE), "--out", out],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _signal_at(proc, out, 3, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err
    assert "interrupted by SIGTERM" in err and "Traceback" not in err
    assert f"--out {out} --resume" in err and "continue with: mpirun -n 2 dea-fenicsx" in err
    assert "under mpirun the shell sees mpirun's exit status: 1 when mpirun itself" in err
    result = json.loads((out / "result.json").read_text())
    assert result["reason"] == "interrupted" and result["iterations"] >= 3


# ---------------------------------------------------------------------------------------
# Memory: estimated before the mesh is built, refused at once when it does not fit
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "mesh", [{}, {"diagonal": "right"}, {"cell_type": "quadrilateral"}, {"degree": 2}]
)
def test_memory_estimate_counts_cells_and_dofs(mesh):
    from dea_fenicsx.app import memory
    from dea_fenicsx.optim import analysis

    cfg = config.replace(config.load("case1"), mesh_n=6, **{"cell_type": "triangle", **mesh})
    problem = analysis.Problem.build(cfg)
    assert memory.counts(cfg) == (problem.state.ncells(), problem.state.ndofs())


def test_memory_estimate_matches_a_measured_run():
    """Peak RSS of a real ``solve`` at 80 x 80 against the calibrated estimate."""
    from dea_fenicsx.app import memory

    probe = (
        "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, "
        "capture_output=True); print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    cmd = [sys.executable, "-m", "dea_fenicsx", "solve", "case1", "--mesh", "80"]
    res = subprocess.run(
        [sys.executable, "-c", probe, *cmd], capture_output=True, text=True, env=ENV, cwd=ROOT
    )
    peak = float(res.stdout.split()[-1]) * 1024
    cfg = config.replace(config.load("case1"), mesh_n=80)
    assert memory.estimate(cfg, "solve", 1).rank0_bytes == pytest.approx(peak, rel=0.25)


def _timed_solve(*args: str) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "dea_fenicsx", "solve", "case1", *args],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=ROOT,
        timeout=120,
    )
    return time.perf_counter() - t0, res


def test_too_large_a_mesh_is_refused_at_once():
    """Refused before anything is built: in about the time a bad value takes to be refused
    (the same start-up; a fixed 5 s bound failed once under a loaded parallel suite, 5.1 s).
    Building the 67 million cells would take minutes."""
    invalid, bad = _timed_solve("--mesh", "0")
    assert bad.returncode == 2 and "--mesh 0" in bad.stderr, bad.stderr
    wall, res = _timed_solve("--mesh", "4096")
    assert res.returncode == 2 and wall < invalid + 3.0, (wall, invalid, res.stderr)
    err = res.stderr
    assert "67108864 cells, 134234114 dofs" in err and "needs an estimated 322" in err
    assert "GB are available" in err and "--force" in err and err.count("\n") == 1


def test_force_runs_what_the_estimate_refuses(monkeypatch, capsys):
    from dea_fenicsx.app import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 50e6)
    assert main(["solve", "case1", "--mesh", "4"]) == 2
    assert "needs an estimated 0.20 GB" in capsys.readouterr().err
    assert main(["solve", "case1", "--mesh", "4", "--force"]) == 0
    assert "trying anyway (--force)" in capsys.readouterr().err


@pytest.mark.mpi
def test_memory_refusal_on_every_rank(monkeypatch):
    from mpi4py import MPI

    from dea_fenicsx.app import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 50e6)
    cfg = config.replace(config.load("case1"), mesh_n=4)
    ranks = f" on {MPI.COMM_WORLD.size} ranks" if MPI.COMM_WORLD.size > 1 else ""
    with pytest.raises(memory.TooLargeError, match=f"146 dofs{ranks}\\) needs an estimated"):
        memory.check(cfg, "solve")
    est = memory.check(cfg, "solve", force=True)
    assert est.cells == 64


# ---------------------------------------------------------------------------------------
# A disk that fills up, a folder that turns read-only: exit 2, the file named, the
# previous checkpoint readable
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("nproc", [1, 2])
def test_file_size_limit_during_a_run_keeps_the_previous_checkpoint(tmp_path, nproc):
    """A real kernel refusal in a real run: RLIMIT_FSIZE (which binds root too), set once MPI
    has started, makes the growing checkpoint fail part-way, as a full disk would. Under
    MPI only rank 0 writes and fails: the run must end, not wait for it."""
    out = tmp_path / "run"
    limited = CLI.replace(
        "sys.exit(",
        "import resource\nresource.setrlimit(resource.RLIMIT_FSIZE, (130_000, 130_000))\nsys.exit(",
    )
    cmd = [sys.executable, "-c", limited, *map(str, OPTIMIZE), "--out", str(out)]
    proc = subprocess.Popen(
        ["mpirun", "-n", "2", *cmd] if nproc > 1 else cmd,
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail("the run hangs after the failed write")
    assert proc.returncode == 2, err
    assert f"cannot write {out / 'checkpoint.npz'} (File too large)" in err
    assert "the previous checkpoint.npz is unchanged" in err and "Traceback" not in err
    data = checkpoint.read_npz(out / "checkpoint.npz")
    assert 0 < len(data["history"]) < 20
    assert not list(out.glob(".*.tmp"))


def test_read_only_folder_during_a_run(tmp_path, monkeypatch, capsys):
    """The folder becomes read-only after the third checkpoint (simulated: root may write
    to any folder whatever its permission bits)."""
    import errno
    import tempfile

    mkstemp, calls = tempfile.mkstemp, {"n": 0}

    def read_only_later(*args, **kwargs):
        if kwargs.get("prefix", "").startswith(".checkpoint.npz"):
            calls["n"] += 1
            if calls["n"] > 3:
                raise OSError(errno.EROFS, "Read-only file system")
        return mkstemp(*args, **kwargs)

    monkeypatch.setattr(checkpoint.tempfile, "mkstemp", read_only_later)
    import dea_fenicsx.app.report as report

    monkeypatch.setattr(report, "produce", lambda *a, **k: None)
    out = tmp_path / "run"
    args = ["optimize", str(SMALL_CASE1), "--quiet", "--no-verify", "--max-iter", "10"]
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"cannot write {out / 'checkpoint.npz'} (Read-only file system)" in err
    assert len(checkpoint.read_npz(out / "checkpoint.npz")["history"]) == 3


def test_sigterm_during_an_area_sweep_then_resume(tmp_path):
    out = tmp_path / "area"
    sweep = ["sweep", "area", SMALL_CASE1, "--fractions", "0.4", "--max-iter", "8", "-q"]
    proc = _popen([*sweep, "--out", out])
    _signal_at(proc, out / "f0.40", 3, signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err
    assert "interrupted by SIGTERM at f = 0.40 (0 fractions done" in err
    assert err.rstrip().endswith(f"--out {out} --resume")
    assert json.loads((out / "f0.40" / "result.json").read_text())["reason"] == "interrupted"
    resumed = _popen([*sweep, "--out", out, "--resume"])
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    rows = (out / "area_fraction.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("0.4,")
    assert json.loads((out / "f0.40" / "result.json").read_text())["iterations"] == 8


def test_sigint_during_a_voltage_sweep(tmp_path, monkeypatch, capsys):
    """A real SIGINT (sent by the process to itself after the second solve)."""
    from dea_fenicsx.optim import analysis

    cfg = config.replace(config.load(SMALL_CASE1), mesh_n=4)
    run = _run_folder(tmp_path / "run", cfg)
    solve, calls = analysis.Problem.solve, {"n": 0}

    def solve_then_signal(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return solve(self, *args, **kwargs)

    monkeypatch.setattr(analysis.Problem, "solve", solve_then_signal)
    before = signal.getsignal(signal.SIGINT)  # gmsh, imported by now, set the default
    assert main(["sweep", "voltage", str(run), "--to", "4", "--steps", "4", "-q"]) == 130
    err = capsys.readouterr().err
    assert "interrupted by SIGINT; the voltages done are in" in err
    summary = json.loads((run / "sweep_voltage.json").read_text())
    assert summary["reason"] == "interrupted"
    assert "interrupted before" in summary["designs"]["optimized"]["stopped"]
    assert signal.getsignal(signal.SIGINT) is before  # put back


@pytest.mark.mpi
def test_a_signal_on_one_rank_stops_every_rank_at_the_same_iteration(tmp_path, monkeypatch):
    """Rank 0 alone is signalled (in-process): the ranks agree on where to stop."""
    from mpi4py import MPI

    import dea_fenicsx.app.report as report
    from dea_fenicsx.app import interrupt
    from dea_fenicsx.app.run import optimize_case
    from dea_fenicsx.optim import analysis

    comm = MPI.COMM_WORLD
    out = Path(comm.bcast(str(tmp_path), root=0)) / "run"
    monkeypatch.setattr(report, "produce", lambda *a, **k: None)
    solve, calls = analysis.Problem.solve, {"n": 0}

    def solve_then_signal(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4 and comm.rank == 0:
            os.kill(os.getpid(), signal.SIGINT)
        return solve(self, *args, **kwargs)

    monkeypatch.setattr(analysis.Problem, "solve", solve_then_signal)
    cfg = config.replace(config.load(SMALL_CASE1), mesh_n=8)
    with pytest.raises(interrupt.Interrupted) as info:
        optimize_case(cfg, out, max_iter=20, quiet=True, verify=False)
    assert info.value.status == 130
    comm.barrier()
    result = json.loads((out / "result.json").read_text())
    assert result["reason"] == "interrupted" and 0 < result["iterations"] < 20
    assert comm.allgather(calls["n"]) == [calls["n"]] * comm.size
