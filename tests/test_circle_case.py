"""The built-in case ``circle`` (a circular membrane, an off-centre target): valid, and a
few optimiser iterations at small settings improve it and hold the area fraction of the
membrane, on two ranks as on one."""

from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx import cases, config
from dea_fenicsx.optim import Optimizer, area_ok
from dea_fenicsx.optim.analysis import Problem


def _small() -> config.Config:
    cfg = config.load("circle")
    return config.replace(cfg, mesh_n=12, grid_n=41, smoothing=1.5e-3)


def test_the_circle_case_is_a_circle_with_an_off_centre_target():
    cfg = config.load("circle")
    assert cfg.membrane.shape == "circle" and cfg.membrane.outline.radius == 0.02
    assert cfg.targets[0].point == (0.008, 0.0)
    assert cfg.membrane.clamped == ("outer",)


@pytest.mark.mpi
def test_a_few_iterations_improve_the_circle_and_hold_its_area():
    histories = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        problem = Problem.build(_small(), comm)
        result = Optimizer(problem).run(max_iter=8)
        histories.append(
            np.array([[h["objective_mm"], h["area_fraction"]] for h in result.history])
        )
        grid = problem.grid
        assert cases.area_fraction(problem.cfg, grid, result.phi) == pytest.approx(
            result.history[-1]["area_fraction"], rel=1e-12
        )
    h = histories[0]
    assert len(h) == 8 and h[-1, 0] > 2 * h[0, 0] > 0
    assert area_ok(h[-1, 1], problem.cfg)
    np.testing.assert_allclose(histories[0], histories[1], rtol=1e-8)


def test_optimize_runs_on_the_circle_case(tmp_path):
    import json

    from dea_fenicsx.app import report
    from dea_fenicsx.app.cli import main

    out = tmp_path / "run"
    args = ["--mesh", "12", "--grid", "41", "--max-iter", "4", "--no-report", "--no-verify"]
    assert main(["optimize", "circle", *args, "--out", str(out), "-q"]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["objective_mm"] > result["intuitive"]["objective_mm"] > 0
    assert result["area_fraction"] == pytest.approx(0.45, abs=0.45 * 0.005)
    assert report.read_config(out).membrane == config.load("circle").membrane


@pytest.mark.mpi
def test_optimize_on_the_circle_writes_sharp_values_and_masks(tmp_path):
    """With the sharp check and the report: the headline improvement is the conforming
    mesh's sharp one (the smoothed beside it), for the optimised and both intuitive designs,
    and mask.dxf holds the disk's outline (3 x 3 prestretched) and the clipped electrode."""
    import json

    from dea_fenicsx.app.cli import main
    from dea_fenicsx.app.maskfile import read_dxf_area

    out = MPI.COMM_WORLD.bcast(str(tmp_path / "run"), root=0)
    args = ["--mesh", "12", "--grid", "41", "--max-iter", "4"]
    assert main(["optimize", "circle", *args, "--out", out, "-q"]) == 0
    result = json.loads(open(f"{out}/result.json").read())
    assert result["improvement_basis"] == "sharp"
    sharp = [
        result["objective_sharp_mm"],
        result["intuitive"]["objective_sharp_mm"],
        result["intuitive_same_area"]["objective_sharp_mm"],
    ]
    assert sharp[0] > sharp[1] > sharp[2] > 0
    assert result["improvement_percent"] == pytest.approx(100 * (sharp[0] / sharp[1] - 1))
    assert result["improvement_smoothed_percent"] > 0
    # the level set's sharp electrode on the conforming mesh has the design's (grid) area
    assert result["conforming_levelset"]["electrode_area_fraction"] == pytest.approx(
        result["area_fraction"], rel=5e-3
    )
    disk_mm2 = 9 * np.pi * 20.0**2
    mask_fraction = read_dxf_area(f"{out}/mask.dxf") / disk_mm2
    assert mask_fraction == pytest.approx(result["area_fraction"], rel=5e-3)
    # the mask's (the headline's) mesh has the mask's area to 1 %: measured 0.65 % on this
    # 4-iteration design, whose 17 islands include specks far smaller than its 3.3 mm
    # cells (labelled by their cells' midpoints) and whose edge along the disk is chords
    assert result["conforming"]["mask"] == "mask.dxf"
    assert result["conforming"]["electrode_area_fraction"] == pytest.approx(mask_fraction, rel=1e-2)
