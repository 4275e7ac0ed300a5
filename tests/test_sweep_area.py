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
