"""Breakdown and loss-of-tension margins of every ``solve`` (issue 18, points 4-5, their
reporting halves), at small settings (``tests/data/small_case1.toml``)."""

from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx import config
from dea_fenicsx.app import post
from dea_fenicsx.app.cli import main
from dea_fenicsx.optim import Problem
from dea_fenicsx.state import margins

SMALL_CASE1 = Path(__file__).parent / "data" / "small_case1.toml"
CFG = config.load(SMALL_CASE1)


@pytest.fixture(scope="module")
def problem():
    return Problem.build(CFG)


def _gathered_min(values: np.ndarray) -> float:
    return MPI.COMM_WORLD.allreduce(float(np.min(values)), op=MPI.MIN)


@pytest.mark.mpi
def test_breakdown_ratio_of_a_homogeneous_state(problem):
    """Full electrode in the rigid frame: lambda = sqrt(lambda1 lambda2) = 3 everywhere, so
    E / E_B = (Phi / (H lambda3)) / (E_B0 3^R) with the defaults E_B0 = 51 MV/m, R = 1.13;
    the smallest principal stress is the (uniform) one of the maps."""
    problem.solve(np.full(problem.grid.shape, 0.01), voltage=6e3, warm=False)
    st = problem.state
    lam3 = st.w.x.array[st.L_to_W]
    assert np.ptp(lam3) < 1e-9
    expected = 6e3 / (CFG.thickness * float(lam3[0])) / (51e6 * 3.0**1.13)
    m = margins.evaluate(st)
    assert m["breakdown_ratio_max"] == pytest.approx(expected, rel=1e-9)
    assert m["breakdown_within_safety"] is True
    stress = post.field_maps(st)["stress_min_kPa"].x.array
    assert m["min_principal_stress_kPa"] == pytest.approx(_gathered_min(stress), rel=1e-12)
    assert 0 < m["min_principal_stress_kPa"] < 1e3


@pytest.mark.mpi
def test_margins_of_the_intuitive_design_same_on_two_ranks(problem):
    """The intuitive design at 6 kV: the largest E / E_B is the largest of the map, the
    smallest principal stress and its cell are the map's (the mirror cell below the
    symmetry line); serially measured values, so serial = mpirun -n 2 to 1e-6."""
    problem.solve(problem.intuitive(), voltage=6e3, warm=False)
    st = problem.state
    m = margins.evaluate(st)
    maps = post.field_maps(st)
    top = MPI.COMM_WORLD.allreduce(float(np.max(maps["breakdown_ratio"].x.array)), op=MPI.MAX)
    assert m["breakdown_ratio_max"] == pytest.approx(top, rel=1e-12)
    np.testing.assert_allclose(
        [m["breakdown_ratio_max"], m["min_principal_stress_kPa"], *m["min_principal_stress_at_mm"]],
        [0.3010743382190253, 74.02666804709412, -1.666666666666667, -19.444444444444446],
        rtol=1e-6,
    )
    # the membrane away from the electrode keeps its prestretch tension, the field lowers it
    assert m["min_principal_stress_kPa"] > 0


def test_solve_reports_the_margins(tmp_path, capsys):
    import json

    out = tmp_path / "s.json"
    assert main(["solve", str(SMALL_CASE1), "--json", str(out)]) == 0
    if MPI.COMM_WORLD.rank == 0:
        rec = json.loads(out.read_text())
        assert 0 < rec["breakdown_ratio_max"] < 1 and rec["breakdown_within_safety"] is True
        assert len(rec["min_principal_stress_at_mm"]) == 2
        assert all(abs(c) <= 20.0 for c in rec["min_principal_stress_at_mm"])


@pytest.mark.parametrize(
    "line, key",
    [
        ("field_MV_per_m = 0.0", "breakdown.field_MV_per_m"),
        ("exponent = 11.0", "breakdown.exponent"),
        ("safety = 1.5", "breakdown.safety"),
        ("safety = 0.0", "breakdown.safety"),
        ("safety = 'high'", "breakdown.safety"),
        ("strength = 3.0", "breakdown.strength"),
    ],
)
def test_bad_breakdown_keys_exit_2_naming_the_key(tmp_path, capsys, line, key):
    text = SMALL_CASE1.read_text() + f"\n[breakdown]\n{line}\n"
    path = tmp_path / "c.toml"
    path.write_text(text)
    assert main(["solve", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"'{key}'" in err and "Traceback" not in err


def test_breakdown_keys_in_si_and_a_lower_safety_flags_the_design(problem):
    raw = {
        "name": "b",
        "targets": [{"point_mm": [0.0, 0.0], "direction": [1.0, 0.0]}],
        "breakdown": {"field_MV_per_m": 80.0, "exponent": 0.5, "safety": 0.2},
    }
    b = config.from_dict(raw).breakdown
    assert b == {
        "field": 80e6,
        "exponent": 0.5,
        "safety": 0.2,
        "constraint": False,
        "aggregation": 20.0,
    }
    assert config.load("case1").breakdown == {
        "field": 51e6,
        "exponent": 1.13,
        "safety": 1.0,
        "constraint": False,
        "aggregation": 20.0,
    }
    problem.solve(problem.intuitive(), voltage=6e3, warm=False)
    st = problem.state
    ratio = margins.evaluate(st)["breakdown_ratio_max"]
    st.cfg = config.replace(CFG, breakdown={**CFG.breakdown, "safety": 0.9 * ratio})
    try:
        assert margins.evaluate(st)["breakdown_within_safety"] is False
    finally:
        st.cfg = CFG
