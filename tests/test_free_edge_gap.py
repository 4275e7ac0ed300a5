"""The insulating gap between electrodes on a membrane with free edges: mapped back to the
reference configuration by the solved prestretch's smallest principal stretch (a free
edge necks below the frame's stretches), not by the frame's."""

from __future__ import annotations

import tomllib
from importlib import resources

import pytest
from mpi4py import MPI

from dea_fenicsx import cases, config
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.designs import Designs
from dea_fenicsx.state import margins

SMALL = {"mesh.n": 12, "levelset.grid": 41}


@pytest.mark.mpi
def test_the_smallest_prestretch_of_a_framed_square_is_the_frame_s():
    cfg = config.load("case1", overrides={**SMALL, "membrane.prestretch": [3.5, 2.5]})
    problem = Problem.build(cfg, MPI.COMM_WORLD)
    assert margins.smallest_prestretch(problem.state) == pytest.approx(2.5, rel=1e-9)
    assert problem.gap_stretch() is None  # clamped all round: the frame's (unchanged)


@pytest.mark.mpi
def test_the_gap_of_a_strip_with_free_edges_uses_the_solved_prestretch():
    electrodes = [
        {"name": "A", "area_fraction": 0.3, "point_mm": [-5.0, 0.0]},
        {"name": "B", "area_fraction": 0.3, "point_mm": [5.0, 0.0], "normal": [-1.0, 0.0]},
    ]
    cases_ = [
        {
            "name": "a",
            "voltages_kV": {"A": 6.0},
            "targets": [{"point_mm": [29.9, 0.0], "direction": [1.0, 0.0]}],
        }
    ]
    raw = tomllib.loads(
        resources.files("dea_fenicsx.cases").joinpath("pure-shear.toml").read_text()
    )
    del raw["targets"], raw["optimization"], raw["design"], raw["loading"]
    raw.update(electrodes=electrodes, load_cases=cases_, mesh={"n": 12}, levelset={"grid": 41})
    cfg = config.from_dict(raw)
    problem = Problem.build(cfg, MPI.COMM_WORLD)
    stretch = problem.gap_stretch()
    # the free edges neck in x below the frame's lambda_x = 1 (and lambda_y = 3)
    assert 0.3 < stretch < 0.95
    designs = Designs(cfg, problem.grid, stretch)
    grid = problem.grid
    assert designs.gap == pytest.approx(
        cfg.min_gap / stretch + cases.GAP_MARGIN * grid.h, rel=1e-12
    )
    assert designs.gap > cases.design_gap(cfg, grid)  # the frame's would be too small
