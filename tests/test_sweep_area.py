"""``sweep area``: one optimisation per area fraction, table and plot (paper Fig. 5)."""

import csv

import pytest

from dea_fenicsx import config
from dea_fenicsx.app.cli import main
from dea_fenicsx.app.sweep import AREA_FIELDS, parse_fractions, sweep_area


def test_parse_fractions():
    assert parse_fractions("0.2:0.5:0.05") == pytest.approx([0.2 + 0.05 * k for k in range(7)])
    assert parse_fractions("0.3,0.45") == [0.3, 0.45]
    with pytest.raises(config.ConfigError, match="--fractions"):
        parse_fractions("0.2:0.5:-1")


def test_sweep_area_table_and_plot(tmp_path):
    cfg = config.replace(config.load("case1"), mesh_n=8, grid_n=41, smoothing=1.5e-3)
    rows = sweep_area(cfg, [0.45, 0.3], tmp_path, max_iter=2, verify=False)
    assert [r["area_fraction_target"] for r in rows] == [0.3, 0.45]
    with open(tmp_path / "area_fraction.csv") as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == list(AREA_FIELDS) and len(table) == 2
    assert all("nan" not in v.lower() for row in table for v in row.values())
    assert rows[0]["intuitive_mm"] == pytest.approx(rows[1]["intuitive_mm"])
    assert (tmp_path / "area_fraction.png").stat().st_size > 10_000
    assert (tmp_path / "f0.30" / "result.json").exists()


def test_sweep_area_cli_rejects_bad_fractions(capsys):
    assert main(["sweep", "area", "case1", "--fractions", "0.2:1.2:0.5"]) == 2
    assert "--fractions" in capsys.readouterr().err


def test_sweep_area_refuses_several_electrodes(tmp_path, capsys):
    """Their fractions are per electrode: a sweep of optimization.area_fraction would run
    the same optimisation at every fraction and tabulate it as different ones."""
    out = tmp_path / "sweep"
    assert main(["sweep", "area", "positioner", "--fractions", "0.2,0.3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "several electrodes (A, B)" in err and "electrodes[i].area_fraction" in err
    assert err.count("\n") == 1 and not out.exists()


def test_area_plot_legend_hides_no_point():
    # the rectangle with a hole and free sides, 2 fractions: the legend fixed in the lower
    # right covered the conforming mark at f = 0.30
    from dea_fenicsx.app.sweep import area_figure

    rows = [
        {"area_fraction_target": 0.2, "displacement_mm": 0.486, "conforming_mm": 0.427},
        {"area_fraction_target": 0.3, "displacement_mm": 0.518, "conforming_mm": 0.460},
    ]
    for r in rows:
        r["intuitive_mm"] = 0.692
    fig = area_figure(rows, "rect, 6 kV")
    ax = fig.axes[0]
    box = ax.get_legend().get_window_extent()
    for r in rows:
        for y in (r["displacement_mm"], r["conforming_mm"]):
            assert not box.contains(*ax.transData.transform((r["area_fraction_target"], y)))


def test_the_area_plot_of_a_design_for_a_time_names_its_objective(tmp_path, monkeypatch):
    """A design for a time is scored by its march: the plot says which (the history, the
    time), not the equilibrium's voltage ('rect-step, 3 kV' over the displacement at 1 s)."""
    from mpi4py import MPI

    from dea_fenicsx.app import sweep

    raw = {
        "name": "rect-step",
        "material": {"preset": "vhb4910-wang2016"},
        "loading": {"voltage_kV": 3.0},
        "targets": [{"point_mm": [10.0, 0.0], "direction": [1.0, 0.0]}],
        "time": {"history": "step:3", "time_s": 1.0, "dt_s": 0.25},
    }
    cfg = config.from_dict(raw)
    drawn = {}
    monkeypatch.setattr(sweep, "area_png", lambda rows, path, *labels: drawn.update(a=labels))
    row = dict.fromkeys(AREA_FIELDS, 0.1)
    sweep._area_table([row], tmp_path, cfg, MPI.COMM_SELF)
    assert drawn["a"] == (
        "rect-step: step:3, objective at 1 s",
        "objective: summed directional displacement (mm)",
    )
    mean = config.from_dict(
        {**raw, "time": {"history": "step:3", "objective": "mean", "window_s": [0.5, 1.0]}}
    )
    sweep._area_table([row], tmp_path, mean, MPI.COMM_SELF)
    assert drawn["a"][0] == "rect-step: step:3, objective: mean over 0.5-1 s"
    sweep._area_table([row], tmp_path, config.load("case1"), MPI.COMM_SELF)  # an equilibrium
    assert drawn["a"] == ("case1, 6 kV", sweep.AREA_YLABEL)
