"""Several electrodes designed for their load cases' time responses: the gradient of
every electrode (Taylor), an optimisation serial and on 2 ranks, and the scaled
waveforms."""

import json
from importlib import resources

import numpy as np
import pytest
from test_cli import _run

from dea_fenicsx import config, levelset
from dea_fenicsx.cases import intuitive_electrodes
from dea_fenicsx.config.history import VoltageHistory
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.timeloadcases import TimeLoadCaseObjective


def _positioner_text(time: str) -> str:
    """The positioner with the viscoelastic preset at 4 kV, a coarse mesh and ``time``."""
    text = resources.files("dea_fenicsx.cases").joinpath("positioner.toml").read_text()
    head, rest = text.split("[material]", 1)
    body = rest.split("[design]", 1)[1].replace("6.0", "4.0")
    coarse = "[mesh]\nn = 8\n[levelset]\ngrid = 21\n"
    return f'{head}[material]\npreset = "vhb4910-wang2016"\n{coarse}{time}[design]{body}'


AT = '[time]\nhistory = "ramp:4:0.2"\ntime_s = 0.3\ndt_s = 0.1\n'


def test_each_case_follows_the_waveform_to_its_voltages(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(_positioner_text(AT))
    cfg = config.load(path)
    x = cfg.time.case_histories(cfg, 0)
    assert x.voltages(0.1) == [2e3, 0.0] and x.voltages(1.0) == [4e3, 0.0]
    assert VoltageHistory("table", times=(0, 1), levels=(0, -2)).scaled(4.0).levels == (0, -4)
    zero = _positioner_text(AT.replace("ramp:4:0.2", "step:0"))
    path.write_text(zero)
    with pytest.raises(config.ConfigError, match="time.history.*not be zero"):
        config.load(path)


@pytest.mark.mpi
def test_every_electrodes_gradient_passes_the_taylor_test(tmp_path):
    path = tmp_path / "p.toml"
    mean = AT.replace("time_s = 0.3", 'objective = "mean"\nwindow_s = [0.1, 0.3]')
    path.write_text(_positioner_text(mean))
    cfg = config.load(path)
    problem = Problem.build(config.replace(cfg, petsc_options={"snes_rtol": 1e-13}))
    obj = TimeLoadCaseObjective(problem)
    X, Y = problem.grid.X, problem.grid.Y
    phis = [-X - 0.008 + 0.002 * np.cos(300 * Y), -Y - 0.008 + 0.002 * np.sin(250 * X)]
    dphis = [2e-3 * np.sin(200 * X + 100 * Y + 0.3), 2e-3 * np.cos(150 * X - 120 * Y)]
    _, j0, grads = obj.solve(phis)
    for e in range(2):  # each electrode alone: its own gradient
        step = [d if i == e else 0 * d for i, d in enumerate(dphis)]
        dot = float(np.sum(grads[e] * step[e]))
        assert abs(dot) > 1e-3 * abs(j0)
        r1 = []
        for h in (0.1, 0.05, 0.025):
            trial = [p + h * d for p, d in zip(phis, step, strict=True)]
            r1.append(abs(obj.solve(trial, gradient=False)[1] - j0 - h * dot))
        rates = np.log2(np.array(r1[:-1]) / r1[1:])
        assert np.all(rates > 1.9), (e, r1, rates)


@pytest.mark.slow
def test_optimize_several_electrodes_for_a_time(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(_positioner_text(AT))
    runs = {}
    for ranks in (1, 2):
        out = tmp_path / f"run{ranks}"
        args = ["optimize", str(path), "--out", str(out), "--max-iter", "4", "--quiet"]
        done = _run(args, nproc=ranks)
        assert done.returncode == 0, done.stderr
        runs[ranks] = json.loads((out / "result.json").read_text())
        assert (out / "response.png").stat().st_size > 0 and (out / "mask.dxf").is_file()
        assert not (out / "deformed.png").exists()  # an equilibrium, not the objective's
        assert not list(out.glob("fields*"))  # so are the field maps
    # report draws what optimize drew: no equilibrium pictures, a warning where asked for
    out = tmp_path / "run1"
    done = _run(["report", str(out), "--only", "fields", "mask"])
    assert done.returncode == 0, done.stderr
    assert "a design for a time ([time]): no field maps" in done.stderr
    assert not list(out.glob("fields*")) and not (out / "deformed.png").exists()
    # a whole report draws response.png again, every load case marched
    (out / "response.png").unlink()
    done = _run(["report", str(out)])
    assert done.returncode == 0, done.stderr
    assert (out / "response.png").stat().st_size > 0
    # nothing left to draw: refused (it printed "wrote to DIR/: " and nothing, status 0)
    done = _run(["report", str(out), "--only", "deformed", "fields"])
    assert done.returncode == 2, done.stderr
    assert "no deformed.png nor field maps" in done.stderr and "ask for pattern" in done.stderr
    one, two = runs[1], runs[2]
    assert [c["name"] for c in one["load_cases"]] == ["x", "y"]
    assert one["objective_mm"] > one["intuitive"]["objective_mm"]
    assert one["time_objective"]["window_s"] == [0.3, 0.3]
    case = one["load_cases"][0]["targets"][0]
    assert len(case["displacements_mm"]) == 4 and case["displacement_mm"] > 0
    assert one["conforming"]["objective_mm"] > 0
    assert two["objective_mm"] == pytest.approx(one["objective_mm"], rel=1e-6)


@pytest.mark.mpi
def test_the_level_set_gap_of_a_time_record_is_opened_by_the_smaller_prestretch(tmp_path):
    """``min_gap_mm`` is what the reference gap is at least once prestretched, as in the
    equilibrium record: the frame's smaller stretch (2 of [3, 2]), not lambda_x (3: a strip
    with free sides read 42.3 mm beside its mask's 29.2 mm)."""
    path = tmp_path / "p.toml"
    text = _positioner_text(AT).replace("prestretch = 3.0", "prestretch = [3.0, 2.0]")
    path.write_text(text)
    cfg = config.load(path)
    assert cfg.stretches == (3.0, 2.0)
    obj = TimeLoadCaseObjective(Problem.build(cfg))
    phis = np.stack(intuitive_electrodes(cfg, obj.problem.grid))  # the corner split
    info, J = obj.march(phis)
    record = obj.record(phis, "intuitive", info, J)
    gap = levelset.min_gap(list(phis)) * 2.0 * 1e3
    assert gap > 1.0
    assert record["min_gap_mm"] == pytest.approx(gap, rel=1e-12)
