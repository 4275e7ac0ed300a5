"""The built-in case ``plate`` (the positioner driving a glued plate against a spring):
valid, a few optimiser iterations at small settings improve both load cases (two ranks as
one), ``optimize plate`` writes the springs into result.json and holds the gap in its mask,
and a bad body exits 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx import config
from dea_fenicsx.optim import Optimizer
from dea_fenicsx.optim.analysis import Problem


def _small() -> config.Config:
    return config.replace(config.load("plate"), mesh_n=12, grid_n=41, smoothing=1.5e-3)


def test_the_plate_case_is_the_positioner_with_a_sprung_plate():
    cfg = config.load("plate")
    (plate,) = cfg.bodies
    assert plate.ring.radius == 0.005 and plate.ring.center == (0.0, 0.0)
    assert plate.spring == pytest.approx(163.3) and plate.direction is None
    assert plate.shear_modulus == pytest.approx(1000 * cfg.constants["mu"])
    assert [t.body for t in cfg.targets] == ["plate", "plate"]
    assert [c.name for c in cfg.load_cases] == ["x", "y"]


@pytest.mark.mpi
def test_a_few_iterations_improve_both_load_cases():
    histories = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        result = Optimizer(Problem.build(_small(), comm)).run(max_iter=6)
        histories.append(
            np.array([[h["objective_x_mm"], h["objective_y_mm"]] for h in result.history])
        )
    h = histories[0]
    assert len(h) == 6 and np.all(h[-1] > h[0]) and np.all(h[0] > 0), h
    np.testing.assert_allclose(histories[0], histories[1], rtol=1e-8)


@pytest.mark.mpi
def test_the_intuitive_design_sharp_on_the_conforming_mesh():
    """The sharp check with the plate: its own cell group (stiff, sprung, off the
    electrodes) on a mesh conforming to both electrodes, the electrodes' area fractions of
    the free membrane; each load case's sharp stroke
    within a few per cent of the smoothed one (measured 3.0 % and 2.8 % at these coarse
    settings), the springs' force and work of the sharp solve, two ranks as one."""
    from dea_fenicsx.meshes import body_group
    from dea_fenicsx.optim.verify import conforming_electrodes, conforming_solve_electrodes

    cfg = _small()
    optimizer = Optimizer(Problem.build(cfg))
    phis = list(optimizer.intuitive())
    optimizer.objective.solve(phis, gradient=False)
    smoothed = [-J * 1e3 for J in optimizer.objective.cases.objectives]
    sharp = conforming_solve_electrodes(cfg, optimizer.grid, phis)
    alone = conforming_solve_electrodes(cfg, optimizer.grid, phis, comm=MPI.COMM_SELF)
    assert sharp["objective_mm"] == pytest.approx(alone["objective_mm"], rel=1e-8)
    # fractions of the free membrane (the square less the plate), as the optimiser's 0.3
    for fraction in sharp["electrode_area_fractions"].values():
        assert fraction == pytest.approx(0.3, rel=3e-3)  # measured: 0.29975
    for case, value in zip(sharp["load_cases"], smoothed, strict=True):
        assert case["objective_mm"] == pytest.approx(value, rel=0.05)
        (spring,) = case["springs"]
        d = np.array(spring["displacement_mm"]) * 1e-3
        assert spring["spring_force_N"] == pytest.approx(list(-163.3 * d), rel=1e-6)
    data = conforming_electrodes(cfg, optimizer.grid, phis).mesh_data
    for name in ("electrode_A", "electrode_B"):
        assert np.intersect1d(data.cells(name), data.cells(body_group(0))).size == 0


def test_optimize_plate_reports_the_springs(tmp_path):
    from dea_fenicsx.app import maskfile, report
    from dea_fenicsx.app.cli import main

    out = tmp_path / "run"
    args = ["--mesh", "12", "--grid", "41", "--max-iter", "3", "--no-verify"]
    assert main(["optimize", "plate", *args, "--out", str(out), "-q"]) == 0
    result = json.loads((out / "result.json").read_text())
    for case in result["load_cases"]:
        (spring,) = case["springs"]
        (target,) = case["targets"]
        assert target["body"] == "plate"
        d = np.array(spring["displacement_mm"]) * 1e-3
        assert spring["spring_work_J"] == pytest.approx(0.5 * 163.3 * d @ d, rel=1e-6)
        assert spring["spring_force_N"] == pytest.approx(list(-163.3 * d), rel=1e-6)
    assert report.read_config(out).bodies == config.load("plate").bodies
    # the gap held beside the plate too, where the membrane barely stretches along its edge
    # (with the frame's bound the default settings gave 0.81 mm there; these coarse ones hold
    # it either way: the grid's margin is wider)
    assert result["min_gap_mm"] >= 1.0
    assert maskfile.dxf_min_gap(out / "mask.dxf") >= 1.0


def test_a_body_outside_the_membrane_exits_2(tmp_path, capsys):
    from dea_fenicsx.app.cli import main

    path = tmp_path / "bad.toml"
    text = (
        'name = "bad"\n[[bodies]]\nname = "plate"\ncenter_mm = [19.0, 0.0]\nradius_mm = 5.0\n'
        '[[targets]]\nbody = "plate"\ndirection = [1.0, 0.0]\n'
    )
    path.write_text(text)
    assert main(["solve", str(path), "--json"]) == 2
    assert "bodies[0].center_mm" in capsys.readouterr().err


def test_solve_plate_names_the_body_and_its_spring(capsys):
    from dea_fenicsx.app.cli import main

    assert main(["solve", "plate", "--mesh", "12"]) == 0
    out = capsys.readouterr().out
    assert "load case x: A 6 kV, B 0 kV): body plate along [1.0, 0.0]:" in out
    assert out.count("spring on body plate: force") == 2
