"""Two checkpoint generations and a resume after damage (issue 28).

A damaged ``checkpoint.npz`` (truncated, zeroed, not a zip archive, missing entries,
NaN...) on ``--resume`` falls back to ``checkpoint.prev.npz`` with a warning naming both;
with neither complete the command exits 2 and says how to start again. The end of the
module is the fault-injection test: ``optimize`` killed with SIGKILL at 10 moments of a
seeded schedule, each followed by ``--resume``, ends at the uninterrupted run's design,
while a reader in a loop never sees a partial file.
"""

import json
import logging
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx import config, levelset
from dea_fenicsx.app.cli import main
from dea_fenicsx.app.evolution import read_history
from dea_fenicsx.app.report import membrane_extent
from dea_fenicsx.base import checkpoint
from dea_fenicsx.optim import CHECKPOINT, HISTORY_FIELDS
from dea_fenicsx.optim.analysis import design_grid

ROOT = Path(__file__).resolve().parents[1]
SMALL_CASE1 = Path(__file__).parent / "data" / "small_case1.toml"
PREV = "checkpoint.prev.npz"
# a resumed run starts its first solve cold: with the warm solves converged to 1e-10 N it
# lands on the uninterrupted run's state to round-off (tests/test_reliability.py)
TIGHT_TOML = SMALL_CASE1.read_text() + "\n[solver]\nwarm_atol = 1e-10\n"
# the design and the history after a resume against the uninterrupted run (issue 28)
RTOL = 1e-8
# the sharp objectives of the design after a resume against the uninterrupted run's: each
# is a new gmsh mesh of the contours or the mask, and the mesh is not continuous in its
# input, so they agree to the meshes' alternatives, not to the design's round-off. The
# uninterrupted run's design perturbed by relative 1e-9 to 1e-6 (392 draws) gave the same
# value to 1e-7 but for a few alternative meshes: the mask's 2.5e-6 away (3 % of the
# draws), the contour's 9.6e-6 and 1.4e-5 away (4 %; a CI resume met the 1.4e-5 one)
SHARP_RTOL = 1e-4
# the history columns that a resume reproduces: all but the wall time and the Newton
# iterations (a resumed run's first solve is cold, the uninterrupted one's warm)
COMPARED = [k for k in HISTORY_FIELDS if k not in ("step_s", "snes_iterations")]
QUICK = ["--quiet", "--no-verify", "--no-report"]

comm = MPI.COMM_WORLD


@pytest.fixture(scope="module")
def tight(tmp_path_factory) -> Path:
    """``small_case1`` with warm solves to 1e-10 N, as a TOML file (every rank's own)."""
    path = tmp_path_factory.mktemp("config") / "tight_case1.toml"
    path.write_text(TIGHT_TOML)
    return path


def _optimize(case: Path, out: Path, iterations: int, *extra: str) -> int:
    args = ["optimize", str(case), "--out", str(out), "--max-iter", str(iterations)]
    return main([*args, *QUICK, *extra])


def _same_run(a: Path, b: Path) -> None:
    """``b``'s history and design are ``a``'s (``RTOL``)."""
    ha, hb = read_history(a), read_history(b)
    assert ha is not None and hb is not None
    np.testing.assert_array_equal(hb["iteration"], ha["iteration"])
    for key in COMPARED:
        np.testing.assert_allclose(hb[key], ha[key], rtol=RTOL, atol=1e-10, err_msg=key)
    _, pa = levelset.load_npz(a / "levelset.npz")
    _, pb = levelset.load_npz(b / "levelset.npz")
    np.testing.assert_allclose(pb, pa, rtol=RTOL, atol=RTOL * np.abs(pa).max())


# ---------------------------------------------------------------------------------------
# Writing: every write keeps the previous complete archive
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("links", [True, False], ids=["hard-links", "no-hard-links"])
def test_every_write_keeps_the_previous_generation(tmp_path, monkeypatch, links):
    if not links:  # a file system without hard links: the file itself is renamed

        def refuse(*args, **kwargs):
            raise PermissionError(1, "Operation not permitted")

        monkeypatch.setattr(os, "link", refuse)
    path = tmp_path / CHECKPOINT
    checkpoint.write_npz(path, keep=True, k=np.int64(0))
    assert not checkpoint.previous(path).exists()  # the first generation: nothing to keep
    for k in (1, 2, 3):
        checkpoint.write_npz(path, keep=True, k=np.int64(k))
        assert int(checkpoint.read_npz(path)["k"]) == k
        assert int(checkpoint.read_npz(tmp_path / PREV)["k"]) == k - 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT, PREV]  # no .tmp left
    writer = checkpoint.BackgroundWriter(keep=True)
    writer.write_npz(path, k=np.int64(4))
    writer.wait()
    assert [int(checkpoint.read_npz(p)["k"]) for p in (path, tmp_path / PREV)] == [4, 3]


class _Killed(BaseException):
    """Stands for SIGKILL at one file operation of a write."""


@pytest.mark.parametrize("at", range(3))
def test_an_end_at_any_step_of_a_write_leaves_a_complete_generation(tmp_path, monkeypatch, at):
    """The write's renames and links one by one (link, rename of the link, rename of the new
    file): stopped before any of them, the two files are complete, one old and one new or
    both the same generation."""
    path = tmp_path / CHECKPOINT
    for k in (1, 2):
        checkpoint.write_npz(path, keep=True, k=np.int64(k))
    calls = []
    real_link, real_replace = os.link, os.replace

    def step(real):
        def call(*args):
            calls.append(real.__name__)
            if len(calls) > at:
                raise _Killed
            return real(*args)

        return call

    monkeypatch.setattr(os, "link", step(real_link))
    monkeypatch.setattr(os, "replace", step(real_replace))
    with pytest.raises(_Killed):
        checkpoint.write_npz(path, keep=True, k=np.int64(3))
    monkeypatch.undo()
    ks = [int(checkpoint.read_npz(p)["k"]) for p in (path, tmp_path / PREV)]
    assert ks == [[2, 1], [2, 1], [2, 2]][at], calls


def test_damaged_archives_are_one_error_naming_the_file(tmp_path):
    good = tmp_path / "good.npz"
    checkpoint.write_npz(good, phi=np.arange(4000.0))
    raw = good.read_bytes()
    np.save(tmp_path / "one.npy", np.zeros(3))
    damaged = {
        "truncated": raw[:1000],
        "zeroed": bytes(len(raw)),
        "empty": b"",
        "text": b"phi = 1\n",
        "npy": (tmp_path / "one.npy").read_bytes(),
        "flipped": raw[:20000] + bytes([raw[20000] ^ 0xFF]) + raw[20001:],
    }
    for name, data in damaged.items():
        path = tmp_path / f"{name}.npz"
        path.write_bytes(data)
        with pytest.raises(checkpoint.ReadError, match=f"{path}: cannot be read"):
            checkpoint.read_npz(path)
    with pytest.raises(FileNotFoundError):
        checkpoint.read_npz(tmp_path / "missing.npz")


# ---------------------------------------------------------------------------------------
# Resuming: the previous generation when the last one is damaged
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run3(tmp_path_factory, tight) -> Path:
    """A 3-iteration run with both checkpoint generations (every rank's own folder)."""
    out = tmp_path_factory.mktemp("run3") / "run"
    assert _optimize(tight, out, 3) == 0
    return out


def _rewrite(path: Path, **changes) -> None:
    """Rewrite the archive at ``path`` with some entries replaced (None: removed)."""
    data = checkpoint.read_npz(path)
    data.update(changes)
    checkpoint.write_npz(path, **{k: v for k, v in data.items() if v is not None})


DAMAGE = {
    "truncated": lambda p: p.write_bytes(p.read_bytes()[:1000]),
    "zeroed": lambda p: p.write_bytes(bytes(p.stat().st_size)),
    "not a zip": lambda p: p.write_text("iteration,objective_mm\n"),
    "missing": lambda p: p.unlink(),
    "missing key": lambda p: _rewrite(p, history=None),
    "NaN": lambda p: _rewrite(p, lam=np.float64(np.nan)),
    "wrong shape": lambda p: _rewrite(p, best_phi=np.zeros((3, 3))),
    "a snapshot's row too many": lambda p: _rewrite(p, snapshot_iterations=np.arange(5)),
    "text for a number": lambda p: _rewrite(p, step=np.array("0.1")),
}


@pytest.mark.parametrize("damage", DAMAGE)
def test_damaged_checkpoint_resumes_from_the_previous_one(run3, tight, tmp_path, caplog, damage):
    from dea_fenicsx.optim import resume_checkpoint

    run = shutil.copytree(run3, tmp_path / "run")
    expected = checkpoint.read_npz(run / PREV)
    DAMAGE[damage](run / CHECKPOINT)
    cfg = config.load(str(tight))
    # the tool's loggers do not propagate (base.logs): listen on the module's own
    logger = logging.getLogger("dea_fenicsx.optim.history")
    logger.addHandler(caplog.handler)
    try:
        data = resume_checkpoint(run / CHECKPOINT, cfg, design_grid(cfg).shape, MPI.COMM_SELF)
    finally:
        logger.removeHandler(caplog.handler)
    assert data.keys() == expected.keys()
    for key, value in expected.items():
        np.testing.assert_array_equal(data[key], value, err_msg=key)
    (warning,) = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert str(run / CHECKPOINT) in warning and str(run / PREV) in warning, warning
    # the previous generation was copied over the damaged one: two complete ones again
    assert (run / CHECKPOINT).read_bytes() == (run / PREV).read_bytes()


def test_no_complete_checkpoint_left_or_another_configuration(run3, tight, tmp_path):
    from dea_fenicsx.optim import CheckpointDamaged, CheckpointError, resume_checkpoint

    cfg = config.load(str(tight))
    shape = design_grid(cfg).shape
    run = shutil.copytree(run3, tmp_path / "run")
    for name in (CHECKPOINT, PREV):
        DAMAGE["truncated"](run / name)
    with pytest.raises(CheckpointDamaged) as err:
        resume_checkpoint(run / CHECKPOINT, cfg, shape, MPI.COMM_SELF)
    message = str(err.value)
    assert f"{run / CHECKPOINT}: cannot be read" in message
    assert f"{run / PREV}: cannot be read" in message
    assert "start again without --resume" in message and "another --out" in message
    (run / PREV).unlink()
    with pytest.raises(CheckpointDamaged, match="there is no previous checkpoint"):
        resume_checkpoint(run / CHECKPOINT, cfg, shape, MPI.COMM_SELF)
    (run / CHECKPOINT).unlink()
    assert resume_checkpoint(run / CHECKPOINT, cfg, shape, MPI.COMM_SELF) is None
    # a complete checkpoint of another configuration is the user's choice, not damage:
    # refused at once, the previous generation untouched
    run = shutil.copytree(run3, tmp_path / "other")
    before = (run / PREV).read_bytes()
    other = config.replace(cfg, area_fraction=0.3)
    with pytest.raises(CheckpointError, match="another configuration") as err:
        resume_checkpoint(run / CHECKPOINT, other, shape, MPI.COMM_SELF)
    assert not isinstance(err.value, CheckpointDamaged)
    assert (run / PREV).read_bytes() == before


def test_truncated_checkpoint_on_resume_carries_on_from_the_previous(tight, tmp_path, capsys):
    """Issue 28: a checkpoint truncated to 1,000 bytes gave a traceback (exit 1)."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert _optimize(tight, a, 3) == 0
    DAMAGE["truncated"](a / CHECKPOINT)
    capsys.readouterr()
    assert _optimize(tight, a, 5, "--resume") == 0
    err = capsys.readouterr().err
    assert f"{a / CHECKPOINT}: cannot be read" in err and str(a / PREV) in err, err
    assert "Traceback" not in err
    assert _optimize(tight, b, 5) == 0
    _same_run(b, a)


def test_no_complete_checkpoint_on_resume_exits_2(tight, tmp_path, capsys):
    run = tmp_path / "run"
    assert _optimize(tight, run, 2) == 0
    for name in (CHECKPOINT, PREV):
        DAMAGE["truncated"](run / name)
    capsys.readouterr()
    assert _optimize(tight, run, 3, "--resume") == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("dea-fenicsx: error:") == 1, err
    assert str(run / CHECKPOINT) in err and str(run / PREV) in err
    assert "start again without --resume" in err and "another --out" in err
    # a folder with one generation only (written before there were two)
    (run / PREV).unlink()
    assert _optimize(tight, run, 3, "--resume") == 2
    assert "there is no previous checkpoint" in capsys.readouterr().err
    # and, as it says, without --resume the run starts again in the folder
    assert _optimize(tight, run, 2) == 0
    assert len(checkpoint.read_npz(run / CHECKPOINT)["history"]) == 2


def test_resume_before_the_first_feasible_design(tight, tmp_path):
    """Found by the fault-injection test: a checkpoint written before any design met the
    area constraint (small_case1's first iteration has f = 0.476) held the best objective
    as -inf, and ``--resume`` refused it as non-finite (exit 2)."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert _optimize(tight, a, 1) == 0
    data = checkpoint.read_npz(a / CHECKPOINT)
    assert int(data["best_iteration"]) == -1 and np.isfinite(data["best_objective_mm"])
    # as a checkpoint of an earlier version wrote it
    _rewrite(a / CHECKPOINT, best_objective_mm=np.float64(-np.inf))
    assert _optimize(tight, a, 3, "--resume") == 0
    assert _optimize(tight, b, 3) == 0
    _same_run(b, a)


def test_a_resumed_run_counts_its_progress_on(run3, tight, tmp_path, capsys):
    """The progress of a resumed run counts from its checkpoint's rows (it began at 1)."""
    run = shutil.copytree(run3, tmp_path / "run")
    args = ["optimize", str(tight), "--out", str(run), "--max-iter", "4", "--resume"]
    capsys.readouterr()
    assert main([*args, "--no-verify", "--no-report"]) == 0
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("optimize: ")]
    assert lines and lines[-1].startswith("optimize: 4/4 it"), lines


def test_a_checkpoint_of_before_the_snapshot_rows_resumes(run3, tight, tmp_path):
    """A checkpoint without ``snapshot_iterations`` (older code) numbers its snapshots by
    the CLI's interval, which it was written with; the resumed run writes the rows on."""
    run = shutil.copytree(run3, tmp_path / "run")
    for name in (CHECKPOINT, PREV):
        assert list(checkpoint.read_npz(run / name)["snapshot_iterations"]) == [0]
        _rewrite(run / name, snapshot_iterations=None)
    assert _optimize(tight, run, 7, "--resume") == 0
    assert list(checkpoint.read_npz(run / CHECKPOINT)["snapshot_iterations"]) == [0, 5]
    assert list(np.load(run / "snapshots.npz")["iteration"]) == [0, 5]


def test_several_electrodes_resume_from_the_previous_checkpoint(tmp_path, capsys):
    """With ``[[electrodes]]`` the optimiser falls back the same way."""
    a, b = tmp_path / "a", tmp_path / "b"
    small = ["--mesh", "12", "--grid", "41", "--solver", "warm_atol=1e-10"]
    assert _optimize(Path("positioner"), a, 2, *small) == 0
    DAMAGE["zeroed"](a / CHECKPOINT)
    capsys.readouterr()
    assert _optimize(Path("positioner"), a, 3, *small, "--resume") == 0
    err = capsys.readouterr().err
    assert f"{a / CHECKPOINT}: cannot be read" in err and str(a / PREV) in err, err
    for name in (CHECKPOINT, PREV):
        DAMAGE["truncated"](a / name)
    assert _optimize(Path("positioner"), a, 4, *small, "--resume") == 2
    assert "start again without --resume" in capsys.readouterr().err
    assert _optimize(Path("positioner"), b, 3, *small) == 0
    ha, hb = read_history(a), read_history(b)
    assert ha is not None and hb is not None and ha.keys() == hb.keys()
    for key in ha:
        if key not in ("step_s", "snes_iterations"):
            np.testing.assert_allclose(ha[key], hb[key], rtol=RTOL, atol=1e-10, err_msg=key)


@pytest.mark.mpi
def test_every_rank_resumes_from_rank_0s_choice(tmp_path):
    """Under mpirun rank 0 reads and checks; all ranks get its arrays, or all its error."""
    from dea_fenicsx.optim import CheckpointDamaged, resume_checkpoint

    run = Path(comm.bcast(str(tmp_path), root=0)) / "run"
    if comm.rank == 0:
        run.mkdir()
        for k in (1, 2):
            checkpoint.write_npz(run / CHECKPOINT, keep=True, **_fake_checkpoint(k))
        DAMAGE["truncated"](run / CHECKPOINT)
    comm.barrier()
    cfg = config.load(str(SMALL_CASE1))
    data = resume_checkpoint(run / CHECKPOINT, cfg, (41, 41), comm)
    assert comm.allgather(float(data["lam"][0])) == [1.0] * comm.size
    if comm.rank == 0:
        DAMAGE["zeroed"](run / PREV)
        DAMAGE["zeroed"](run / CHECKPOINT)
    comm.barrier()
    with pytest.raises(CheckpointDamaged, match="no complete checkpoint is left"):
        resume_checkpoint(run / CHECKPOINT, cfg, (41, 41), comm)


def _fake_checkpoint(k: int) -> dict[str, np.ndarray]:
    """The smallest checkpoint that ``read_checkpoint`` takes (no configuration entry)."""
    return {
        "phi": np.zeros((41, 41)),
        "lam": np.full(1, float(k)),
        "targets": np.full(1, 0.45),
        **{k: np.float64(v) for k, v in dict(xi=0, step=1e-3, jref=1, motion=0).items()},
        **{k: np.int64(0) for k in ("rejections", "stalls", "restarted", "unregularised")},
        **{k: np.int64(0) for k in ("phase", "phase_start", "feasible")},
        "history": np.zeros((k, len(HISTORY_FIELDS))),
        "snapshots": np.zeros((1, 41, 41)),
        "reason": np.array(""),
    }


# ---------------------------------------------------------------------------------------
# Fault injection: SIGKILL at 10 moments, each followed by --resume; a reader meanwhile
# ---------------------------------------------------------------------------------------

KILL_SEED = 28
ITERATIONS = 30


def _spawn(case: Path, out: Path, log, resume: bool) -> subprocess.Popen:
    """``dea-fenicsx optimize`` in a process of its own (stderr to ``log``)."""
    args = [sys.executable, "-m", "dea_fenicsx", "optimize", str(case), "--out", str(out)]
    args += ["--quiet", "--no-report", "--max-iter", str(ITERATIONS)]
    return subprocess.Popen(
        args + ["--resume"] * resume, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log
    )


def _schedule(rng: random.Random) -> list[tuple[str, int, float]]:
    """Ten moments ``(kind, iterations, delay s)`` in the order of the run: six within the
    iterations (``delay`` after the checkpoint of ``iterations`` iterations, drawn without
    replacement, so also while the next checkpoint is written in the background), two
    during the start-up of a process (``delay`` after its start) placed among them, and two
    during the final records and the verification (after the final checkpoint)."""
    moments = [
        ("iteration", k, rng.uniform(0.0, 0.05))
        for k in sorted(rng.sample(range(1, ITERATIONS - 2), 6))
    ]
    for _ in range(2):
        moments.insert(rng.randrange(len(moments) + 1), ("start-up", 0, rng.uniform(0.0, 2.0)))
    return moments + [("end", ITERATIONS, rng.uniform(0.0, 0.5)) for _ in range(2)]


def _kill_at(proc: subprocess.Popen, out: Path, moment: tuple[str, int, float]) -> bool:
    """SIGKILL ``proc`` at ``moment`` (``_schedule``); False if it finished before. A
    start-up kill comes ``delay`` after the start or at the process's first checkpoint,
    whichever is first (a fast start-up is over well before 2 s)."""
    kind, iterations, delay = moment
    ckpt = out / CHECKPOINT

    def stamp() -> int | None:
        try:
            return ckpt.stat().st_mtime_ns
        except FileNotFoundError:
            return None

    first = seen = stamp()
    due = time.monotonic() + delay if kind == "start-up" else None
    if kind == "iteration" and first is not None:
        seen = None  # the checkpoint the process resumes from may already be that far
        # past the planned moment (a loaded machine let an earlier kill land late): one
        # iteration further at least, so that the kills still move along the run
        iterations = max(iterations, len(checkpoint.read_npz(ckpt)["history"]) + 1)
    while proc.poll() is None:
        now = time.monotonic()
        current = stamp()
        if kind == "start-up" and current != first:
            due = now  # its first checkpoint: the start-up is over, kill before it goes on
        if due is None and current not in (None, seen):
            seen = current
            data = checkpoint.read_npz(ckpt)
            rows, final = len(data["history"]), str(data.get("reason", "")) != ""
            if (kind == "iteration" and rows >= iterations) or (kind == "end" and final):
                due = now + delay
        if due is not None and now >= due:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.001)
    return False


class _Reader(threading.Thread):
    """Reads the run folder's files in a loop with the tool's own readers (``solve --design``'s,
    ``report``'s, ``--resume``'s) until stopped, counting the reads and every failure."""

    def __init__(self, out: Path, cfg: config.Config) -> None:
        super().__init__(daemon=True)
        self.out, self.cfg = out, cfg
        self.shape = design_grid(cfg).shape
        self.halt = threading.Event()
        self.reads: dict[str, int] = {}
        self.failures: list[str] = []

    def _history(self, path: Path) -> None:
        rows = read_history(path.parent)
        if rows is not None:  # a row for every iteration, none half written
            assert np.array_equal(rows["iteration"], np.arange(len(rows["iteration"])))

    def _result(self, path: Path) -> None:
        assert "reason" in json.loads(path.read_text())

    def readers(self):
        from dea_fenicsx.optim import read_checkpoint

        cover = membrane_extent(self.cfg)
        yield "levelset.npz", lambda p: levelset.load_npz(p, cover=cover)
        yield "history.csv", self._history
        yield "result.json", self._result
        for name in (CHECKPOINT, PREV):
            yield name, lambda p: read_checkpoint(p, self.cfg, self.shape)

    def run(self) -> None:
        while not self.halt.is_set():
            for name, read in self.readers():
                path = self.out / name
                if not path.exists():  # not written yet (a file once there stays there)
                    continue
                try:
                    read(path)
                except Exception as err:  # noqa: BLE001 - every failure is the test's finding
                    self.failures.append(f"{name}: {type(err).__name__}: {err}")
                else:
                    self.reads[name] = self.reads.get(name, 0) + 1
            time.sleep(0.002)


@pytest.mark.slow
def test_kill_9_at_ten_moments_then_resume_ends_at_the_uninterrupted_design(tight, tmp_path):
    ref, out = tmp_path / "ref", tmp_path / "killed"
    logs = tmp_path / "logs"
    logs.mkdir()
    with open(logs / "ref.txt", "w") as log:
        reference = _spawn(tight, ref, log, resume=False)
    reader = _Reader(out, config.load(str(tight)))
    reader.start()
    moments = _schedule(random.Random(KILL_SEED))
    done = []  # (kind, iterations in the checkpoint after the kill)
    try:
        for i, moment in enumerate(moments):
            with open(logs / f"{i}.txt", "w") as log:
                proc = _spawn(tight, out, log, resume=i > 0)
            if not _kill_at(proc, out, moment):
                pytest.fail(f"finished before kill {i} at {moment}; killed so far: {done}")
            ckpt = out / CHECKPOINT
            rows = len(checkpoint.read_npz(ckpt)["history"]) if ckpt.exists() else 0
            done.append((moment[0], rows))
        with open(logs / "last.txt", "w") as log:
            last = _spawn(tight, out, log, resume=True)
        assert last.wait(timeout=300) == 0, (logs / "last.txt").read_text()
    finally:
        reader.halt.set()
        reader.join()
    assert reference.wait(timeout=300) == 0, (logs / "ref.txt").read_text()
    for log in sorted(logs.iterdir()):
        assert "Traceback" not in log.read_text(), f"{log.name}: {log.read_text()}"
    assert reader.failures == [], reader.failures[:5]
    assert min(reader.reads.get(n, 0) for n in (CHECKPOINT, PREV, "history.csv")) >= 10, (
        reader.reads
    )
    # the moments reached where they were meant to: each kind, and kills all along the run
    assert {kind for kind, _ in done} == {"start-up", "iteration", "end"}, done
    assert len({rows for _, rows in done}) >= 5, done
    _same_run(ref, out)
    expected, got = (json.loads((d / "result.json").read_text()) for d in (ref, out))
    assert (got["iterations"], got["reason"]) == (expected["iterations"], expected["reason"])
    assert got["objective_mm"] == pytest.approx(expected["objective_mm"], rel=RTOL)
    for key in ("objective_sharp_mm", "objective_levelset_sharp_mm"):
        assert got[key] == pytest.approx(expected[key], rel=SHARP_RTOL), key
    assert not list(out.glob(".*.tmp")), "a partially written file was left behind"


def test_another_configuration_is_named_by_toml_keys_in_the_files_units():
    # the refusal named Config fields only ("differences in voltage"): now the TOML key
    # and both values in the file's units, the run's first
    from dea_fenicsx.optim.history import config_differences, config_fingerprint

    cfg = config.load("case1", {"mesh.n": 12})
    now = config.replace(cfg, voltage=5e3, mesh_n=14, petsc_options={"snes_rtol": 1e-9})
    diff = config_differences(config_fingerprint(cfg), config_fingerprint(now))
    assert "loading.voltage_kV 6 kV -> 5 kV" in diff
    assert "mesh.n 12 -> 14" in diff
    assert "solver.petsc.snes_rtol (unset) -> 1e-09" in diff
