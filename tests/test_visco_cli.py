"""``solve --history``: the time response of the VHB preset, its files, and its refusals."""

import csv
import json

import numpy as np
import pytest

from dea_fenicsx.app.cli import main

CASE = """name = "vhb"
[membrane]
prestretch = 3.0
[material]
{material}
[loading]
voltage_kV = 4.0
[[targets]]
point_mm = [0.0, 0.0]
direction = [1.0, 0.0]
[design]
intuitive = "half-plane"
point_mm = [0.0, 0.0]
normal = [1.0, 0.0]
[mesh]
n = 4
"""
PRESET = 'preset = "vhb4910-wang2016"'


def _case(tmp_path, material=PRESET):
    path = tmp_path / "vhb.toml"
    path.write_text(CASE.format(material=material))
    return str(path)


def test_step_history_creeps_and_writes_csv_and_plot(tmp_path, capsys):
    out = tmp_path / "run"
    rec_file = tmp_path / "r.json"
    args = ["solve", _case(tmp_path), "--history", "step:4", "--until", "2", "--dt", "0.5"]
    assert main([*args, "--out", str(out), "--json", str(rec_file)]) == 0
    # each target named by its point and direction (two at one point were told apart by
    # their index alone)
    assert "target 0 at [0.0, 0.0] mm along [1.0, 0.0]: " in capsys.readouterr().out
    rows = list(csv.reader((out / "history.csv").open()))
    energies = ["stored_energy_mJ", "dissipated_energy_mJ", "gibbs_energy_mJ"]
    assert rows[0] == ["t_s", "voltage_kV", "target_0_mm", *energies]
    table = np.array(rows[1:], dtype=float)
    np.testing.assert_allclose(table[:, 0], [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(table[:, 1], [0.0, 4.0, 4.0, 4.0, 4.0])
    disp = table[:, 2]
    assert disp[0] == 0.0
    # the step's displacement keeps growing: the branches relax (creep)
    assert np.all(np.diff(disp) > 0), disp
    assert disp[-1] > 1.05 * disp[1]
    assert (out / "history.png").stat().st_size > 1000
    rec = json.loads(rec_file.read_text())
    np.testing.assert_allclose(rec["displacements_mm"][0], disp, rtol=1e-8)
    # what the branches dissipate only grows; the held voltage's Gibbs energy only falls
    assert rec["dissipated_energy_mJ"][0] == 0 and np.all(np.diff(table[:, 4]) > 0)
    assert np.all(np.diff(table[1:, 5]) < 0)
    np.testing.assert_allclose(rec["stored_energy_mJ"], table[:, 3], rtol=1e-8)


def test_a_held_prestretch_and_fields_at_chosen_times(tmp_path):
    out = tmp_path / "run"
    args = ["solve", _case(tmp_path), "--history", "step:4", "--until", "1", "--dt", "0.5"]
    assert main([*args, "--hold", "2", "--fields-at", "0,0.9", "--out", str(out)]) == 0
    text = (out / "fields.xdmf").read_text()
    # u_mm, u_induced_mm and lambda3 at 0 and at the step nearest 0.9 s
    assert text.count('Time Value="0"') == 3 and text.count('Time Value="1"') == 3
    held = np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)
    assert main([*args, "--out", str(tmp_path / "relaxed")]) == 0
    relaxed = np.loadtxt(tmp_path / "relaxed" / "history.csv", delimiter=",", skiprows=1)
    # held for 2 s only, the branches still carry prestress: a stiffer, smaller response
    assert 0 < held[-1, 2] < 0.99 * relaxed[-1, 2]


@pytest.mark.parametrize(
    ("material", "extra", "words"),
    [
        (PRESET, ["--history", "ramp:4"], "takes 2 value"),
        (PRESET, ["--history", "step:4", "--dt", "0"], "--dt"),
        (PRESET, ["--history", "step:4", "--voltage", "3"], "without --voltage"),
        (PRESET, ["--history", "step:4", "--hold", "-1"], "--hold"),
        (PRESET, ["--history", "step:4", "--fields-at", "1"], "needs --out"),
        ('model = "neo-hookean"', ["--history", "step:4"], "must be viscoelastic"),
        (
            "branch_moduli_kPa = [20.0]\nrelaxation_times_s = [0.0]",
            ["--history", "step:4"],
            "material.relaxation_times_s",
        ),
    ],
)
def test_bad_input_exits_2_naming_it(tmp_path, capsys, material, extra, words):
    assert main(["solve", _case(tmp_path, material), *extra]) == 2
    assert words in capsys.readouterr().err


def test_csv_history_that_does_not_parse_exits_2(tmp_path, capsys):
    bad = tmp_path / "v.csv"
    bad.write_text("t,kV\n0,0\n0.5,oops\n")
    assert main(["solve", _case(tmp_path), "--history", str(bad)]) == 2
    assert "row 3" in capsys.readouterr().err
    bad.write_text("0,0\n1,2\n0.5,3\n")
    assert main(["solve", _case(tmp_path), "--history", str(bad)]) == 2
    assert "times must increase" in capsys.readouterr().err


def test_each_electrode_has_its_own_history(tmp_path, capsys):
    """The positioner's two electrodes driven in time: A alone and B alone move the centre
    by mirror images about the diagonal (the design is symmetric about y = x); both with
    the same history move it along the diagonal."""
    from importlib import resources

    text = resources.files("dea_fenicsx.cases").joinpath("positioner.toml").read_text()
    head, rest = text.split("[material]", 1)
    body = rest.split("[design]", 1)[1]
    path = tmp_path / "pos.toml"
    path.write_text(f"{head}[material]\n{PRESET}\n[mesh]\nn = 8\n[design]{body}")
    base = ["solve", str(path), "--until", "1", "--dt", "0.5"]
    runs = {}
    for name, specs in {
        "A": ["A=step:4"],
        "B": ["B=step:4"],
        "AB": ["A=step:4", "B=step:4"],
    }.items():
        out = tmp_path / name
        args = [a for s in specs for a in ("--history", s)]
        assert main([*base, *args, "--out", str(out)]) == 0
        rows = list(csv.reader((out / "history.csv").open()))
        assert rows[0][:5] == ["t_s", "voltage_A_kV", "voltage_B_kV", "target_0_mm", "target_1_mm"]
        runs[name] = np.array(rows[1:], dtype=float)
    a, b, both = runs["A"], runs["B"], runs["AB"]
    np.testing.assert_allclose(a[:, 1:3], [[0, 0], [4, 0], [4, 0]])
    np.testing.assert_allclose(b[:, 1:3], [[0, 0], [0, 4], [0, 4]])
    assert a[-1, 3] > 0.1  # A moves the centre along +x
    np.testing.assert_allclose(b[:, 3:5], a[:, [4, 3]], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(both[:, 3], both[:, 4], rtol=1e-6, atol=1e-9)
    for bad, words in ((["C=step:4"], "NAME one of A, B"), (["step:4"], "NAME=SPEC")):
        assert main([*base, *[a for s in bad for a in ("--history", s)]]) == 2
        assert words in capsys.readouterr().err
