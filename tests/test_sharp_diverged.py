"""A sharp check whose solve diverges (a design driven at its stability limit): the warning
and ``result.json`` name the design, what of it was solved, the load case and the voltage,
and a limit point as the sharp electrodes' loss of stability, else SNES's failure; the
summary falls back to the smoothed values and names the level-set gap. Serial and
mpirun -n 2 (the warning once, from rank 0)."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import pytest
from mpi4py import MPI

from dea_fenicsx import config
from dea_fenicsx.app.designs import SeveralElectrodes
from dea_fenicsx.optim import verify
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.optimizer import Optimizer
from dea_fenicsx.state import SolverDivergedError, stability

COMM = MPI.COMM_WORLD
ARGS = ["--max-iter", "2", "--mesh", "12", "--grid", "41", "--no-report", "-q"]


def _shared(tmp_path: Path) -> Path:
    return Path(COMM.bcast(str(tmp_path), root=0))


def _positioner(volts_a: float) -> config.Config:
    """The positioner at small settings, electrode A at ``volts_a`` (kV) in load case x."""
    cfg = config.replace(config.load("positioner"), mesh_n=12, grid_n=41)
    x, y = cfg.load_cases
    x = dataclasses.replace(x, voltages=(volts_a * 1e3, 0.0))
    return config.replace(cfg, load_cases=(x, y))


@pytest.mark.mpi
def test_sharp_solve_past_the_limit_point_says_the_electrodes_lose_stability():
    """The intuitive design's contours at 8 kV in load case x, beyond the sharp electrodes'
    limit point (about 7.2 kV at these settings): the stability check names it."""
    cfg = _positioner(8.0)
    problem = Problem.build(cfg, COMM)
    phis = Optimizer(problem).intuitive()
    with pytest.raises(verify.SharpSolveDivergedError) as caught:
        verify.conforming_solve_electrodes(cfg, problem.grid, phis, comm=COMM)
    err = caught.value
    assert err.load_case == "x" and err.voltage == pytest.approx(8e3)
    assert err.critical is not None and err.voltage_reached <= err.critical < 7.5e3
    text = str(err)
    assert text.startswith("load case x, 8 kV: the sharp electrodes lose stability at about 7.")
    assert "(a limit point, pull-in: the smallest tangent eigenvalue falls to 0 there" in text
    assert f"the last equilibrium is at {err.voltage_reached / 1e3:.4g} kV" in text


@pytest.mark.parametrize(
    ("critical", "reason"),
    [
        (5.95e3, "the sharp electrode loses stability at about 5.95 kV (a limit point, pull-in"),
        (None, "SNES diverged at 6 kV (DIVERGED_MAX_IT after 20 Newton iterations; the last"),
    ],
)
def test_sharp_solve_of_one_electrode_says_its_voltage(critical, reason):
    err = SolverDivergedError(5.9e3, 6e3, "DIVERGED_MAX_IT", 20, critical)
    assert str(verify.SharpSolveDivergedError(err, None, 6e3)).startswith(f"at 6 kV: {reason}")


def _diverging(monkeypatch, critical: float | None) -> None:
    """Every sharp check's solve diverges at 6.97 kV, 6.96 kV reached (as SNES did for the
    user's mask read back); the stability check finds the limit point ``critical`` (V) or,
    with None, none."""
    real = verify._sharp_state

    def state(*args):
        st = real(*args)

        def solve(voltage=None, warm=True, ramp=True):
            raise SolverDivergedError(6.96e3, 6.97e3, "DIVERGED_MAX_IT", 50)

        st.solve = solve
        return st

    def diagnose(st, err):
        if critical is None:
            return err
        return SolverDivergedError(6.96e3, 6.97e3, err.reason, err.iterations, critical)

    monkeypatch.setattr(verify, "_sharp_state", state)
    monkeypatch.setattr(stability, "diagnose", diagnose)


@pytest.mark.mpi
@pytest.mark.parametrize(
    ("critical", "reason"),
    [
        (
            6.965e3,
            "the sharp electrodes lose stability at about 6.965 kV (a limit point, pull-in: the "
            "smallest tangent eigenvalue falls to 0 there; the last equilibrium is at 6.96 kV)",
        ),
        (
            None,
            "SNES diverged at 6.97 kV (DIVERGED_MAX_IT after 50 Newton iterations; the last "
            "equilibrium is at 6.96 kV), where the stability check finds no limit point",
        ),
    ],
)
def test_diverged_sharp_check_names_design_load_case_and_voltage(
    tmp_path, monkeypatch, capsys, critical, reason
):
    from dea_fenicsx.app.cli import main

    _diverging(monkeypatch, critical)
    out = _shared(tmp_path) / "run"
    assert main(["optimize", "positioner", "--out", str(out), *ARGS]) == 0
    COMM.barrier()  # rank 0 writes result.json
    record = json.loads((out / "result.json").read_text())
    # the first load case's solve diverges: x, at its 6 kV
    error = f"conforming-mesh check failed: load case x, 6 kV: {reason}"
    for rec in (record["conforming"], record["conforming_levelset"]):
        assert rec == {"error": error}
    assert record["intuitive"]["conforming"] == {"error": error}
    captured = capsys.readouterr()
    if COMM.rank == 0:
        lines = captured.err.splitlines()
        for design, of in (
            ("optimized", "level-set contour"),
            ("optimized", "mask read back"),
            ("intuitive", "mask read back"),
        ):
            head = f"warning: the sharp check of the {design} design failed (its {of}, "
            said = head + f"load case x, 6 kV: {reason}); result.json keeps the smoothed values"
            assert sum(line.startswith(said) for line in lines) == 1, (said, lines)
        assert len(lines) == 3, lines  # the three warnings, no solver text beside them
        assert "SolverDivergedError" not in captured.err
        # -q: no summary printed (its fallback to the smoothed values is tested below)
    else:
        assert captured.err == ""


def _record(**changes) -> dict:
    """A several-electrode run's record of the positioner with its sharp checks failed."""
    cases = [
        {"name": n, "objective_mm": v, "objective_sharp_mm": None, "improvement_percent": None,
         "improvement_smoothed_percent": p}
        for n, v, p in (("x", 9.5, 44.8), ("y", 5.2, 26.0))
    ]  # fmt: skip
    intuitive = {
        "objective_mm": 10.7,
        "objective_sharp_mm": None,
        "load_cases": [{"objective_mm": 6.6, "objective_sharp_mm": None},
                       {"objective_mm": 4.1, "objective_sharp_mm": None}],
    }  # fmt: skip
    record = {
        "objective_mm": 14.7,
        "objective_sharp_mm": None,
        "improvement_percent": None,
        "improvement_smoothed_percent": 37.6,
        "improvement_basis": "sharp",
        "improvement_error": "no sharp objective of the optimized, intuitive design",
        "iterations": 10,
        "reason": "maximum iterations",
        "min_gap_mm": 2.0,
        "load_cases": cases,
        "intuitive": intuitive,
    }
    return {**record, **changes}


def _summary(record: dict) -> str:
    return SeveralElectrodes(Problem.build(_positioner(6.0), MPI.COMM_SELF)).summary(record)


def test_summary_of_failed_sharp_checks_is_the_smoothed_values_with_the_level_set_gap():
    head, x, y = _summary(_record()).splitlines()
    assert head == (
        "positioner: smoothed electrodes (no sharp check, see result.json): intuitive "
        "10.7000 mm, optimized 14.7000 mm (+37.60 %); 10 iterations (maximum iterations); "
        "level-set gap 2.000 mm"
    )
    assert x == "  load case x: intuitive 6.6000 mm, optimized 9.5000 mm (+44.80 %)"
    assert y == "  load case y: intuitive 4.1000 mm, optimized 5.2000 mm (+26.00 %)"
    assert "n/a" not in head


def test_summary_with_sharp_values_names_the_level_set_gap():
    record = _record(objective_sharp_mm=15.9, improvement_percent=45.9)
    record.pop("improvement_error")
    record["intuitive"]["objective_sharp_mm"] = 10.9
    head = _summary(record).splitlines()[0]
    assert head.startswith("positioner: sharp electrodes: intuitive 10.9000 mm, optimized 15.9000")
    assert head.endswith("(+45.90 %); 10 iterations (maximum iterations); level-set gap 2.000 mm")


def test_mask_gap_is_logged_by_its_name(tmp_path, caplog):
    """The gap of the mask drawn (read back from mask.dxf) is told as the mask's, apart from
    the summary's level-set gap."""
    from dea_fenicsx.app import electrodes, maskfile

    cfg = _positioner(6.0)
    opt = Optimizer(Problem.build(cfg, MPI.COMM_SELF))
    phis = opt.intuitive()
    # the tool's loggers do not propagate (base.logs): listen on the module's own
    logger = logging.getLogger(electrodes.__name__)
    logger.addHandler(caplog.handler)
    try:
        with caplog.at_level("INFO", logger=electrodes.__name__):
            gap, _ = electrodes.produce(opt, tmp_path, phis, phis, parts=("mask",))
    finally:
        logger.removeHandler(caplog.handler)
    assert gap == pytest.approx(maskfile.dxf_min_gap(tmp_path / "mask.dxf")) and gap >= 1.0
    assert f"mask gap {gap:.3f} mm (between electrodes in mask.dxf, read back)" in caplog.messages
