"""The command line: solve, JSON record, files, errors, and serial == mpirun -n 2."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx import config, levelset
from dea_fenicsx.app.cli import main

ROOT = Path(__file__).resolve().parents[1]
JSON_KEYS = {
    "case",
    "design",
    "voltage_kV",
    "targets",
    "objective_mm",
    "mean_displacement_mm",
    "area_fraction",
    "snes_iterations",
    "dofs",
    "cells",
    "wall_s",
}


def _run(args, nproc=1):
    cmd = [sys.executable, "-m", "dea_fenicsx", *args]
    if nproc > 1:
        cmd = ["mpirun", "-n", str(nproc), *cmd]
    env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)


def test_solve_case1_json_fields(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["solve", "case1", "--mesh", "16", "--json", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert JSON_KEYS <= set(rec)
    assert rec["case"] == "case1" and rec["design"] == "intuitive" and rec["voltage_kV"] == 6.0
    t = rec["targets"][0]
    assert t["point_mm"] == [0.0, 0.0] and t["direction"] == [1.0, 0.0]
    # a few mm towards +x, nothing sideways (the design is symmetric about y = 0)
    assert 3.0 < t["displacement_mm"] < 10.0
    assert rec["objective_mm"] == pytest.approx(t["displacement_mm"])
    assert rec["area_fraction"] == pytest.approx(0.5, abs=1e-3)
    assert "mm" in capsys.readouterr().out


def test_solve_levelset_file_and_out_dir(tmp_path):
    grid = levelset.Grid.square(0.02, 81)
    phi = -grid.X  # the left half again, given as a file
    levelset.save_npz(tmp_path / "levelset.npz", grid, phi)
    rc = main(
        [
            "solve",
            "case1",
            "--mesh",
            "16",
            "--design",
            str(tmp_path / "levelset.npz"),
            "--json",
            str(tmp_path / "a.json"),
            "--out",
            str(tmp_path / "run"),
        ]
    )
    assert rc == 0
    main(["solve", "case1", "--mesh", "16", "--json", str(tmp_path / "b.json")])
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert a["objective_mm"] == pytest.approx(b["objective_mm"], rel=1e-9)
    assert (tmp_path / "run" / "state.xdmf").exists() and (tmp_path / "run" / "state.h5").exists()
    png = tmp_path / "run" / "deformed.png"
    assert png.exists() and png.stat().st_size > 10_000
    log = (tmp_path / "run" / "run.log").read_text()
    assert "wrote to" in log and "state.xdmf state.h5 deformed.png" in log


def test_solve_out_of_several_electrodes_writes_the_pictures_and_fields(tmp_path):
    """``solve --out`` of a design of several electrodes writes what the help promises
    (it left the folder empty, without even its run.log): every load case's actuated
    membrane, its field maps and their XDMF, named in run.log."""
    small = ROOT / "tests" / "data" / "small_positioner.toml"
    run = tmp_path / "run"
    assert main(["solve", str(small), "--out", str(run), "-q"]) == 0
    names = ["deformed.png"] + [f"fields_{c}.{e}" for c in ("x", "y") for e in ("png", "xdmf")]
    for name in names:
        assert (run / name).stat().st_size > 1000, name
    log = (run / "run.log").read_text()
    assert "solve" in log and "wrote to" in log and "fields_y.xdmf" in log


def test_voltage_zero_gives_no_displacement(tmp_path):
    main(["solve", "case2", "--mesh", "8", "--voltage", "0", "--json", str(tmp_path / "z.json")])
    rec = json.loads((tmp_path / "z.json").read_text())
    assert abs(rec["objective_mm"]) < 1e-12


@pytest.mark.parametrize(
    "args, message",
    [
        (["solve", "case9"], "config file 'case9' not found"),
        (["solve", "case1", "--voltage", "-1"], "--voltage -1.0: must lie in [0, 100]"),
        (["optimize", "case1", "--starts", "65"], "--starts 65: must lie in [1, 64]"),
        (["optimize", "case1", "--grid", "5000"], "--grid 5000: must lie in [11, 4097]"),
        (["bench", "--mesh", "8", "5000"], "--mesh 5000: must lie in [4, 4096]"),
        (["solve", "case1", "--mesh", "2"], "--mesh 2"),
        (["solve", "case1", "--design", "missing.npz"], "missing.npz"),
    ],
)
def test_bad_input_exits_2_with_message(args, message, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize(
    "flag, key, value, shown",
    [
        ("--mesh", "mesh.n", "50", "50"),
        ("--grid", "levelset.grid", "101", "101"),
        ("--area-fraction", "optimization.area_fraction", "0.5", "0.5"),
        ("--voltage", "loading.voltage_kV", "7", "7.0"),
        ("--starts", "optimization.starts", "2", "2"),
    ],
)
def test_flags_read_the_ranges_from_the_schema(
    monkeypatch, capsys, tmp_path, flag, key, value, shown
):
    """A range narrowed in the schema (still holding case1's own value) refuses the flag:
    the rule is stated once."""
    from dea_fenicsx import config

    section, name = key.split(".")
    typ, default, _, help = config.SCHEMA[section][name]
    low = config.load("case1")  # case1's value, in the user's unit, is in the narrowed range
    own = {
        "mesh.n": low.mesh_n,
        "levelset.grid": low.grid_n,
        "optimization.area_fraction": low.area_fraction,
        "loading.voltage_kV": low.voltage / 1e3,
        "optimization.starts": low.optimization["starts"],
    }[key]
    narrowed = (typ, default, (0, own, True, False), help)
    monkeypatch.setitem(config.SCHEMA[section], name, narrowed)
    assert main(["optimize", "case1", flag, value, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{flag} {shown}: must lie in (0, {own:g}]" in err and "Traceback" not in err


def test_bad_config_key_is_named(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(
        'name = "x"\n[material]\nshear_modulus_kPa = -3\n'
        "[[targets]]\npoint_mm = [0, 0]\ndirection = [1, 0]\n"
    )
    assert main(["solve", str(cfg)]) == 2
    assert "material.shear_modulus_kPa" in capsys.readouterr().err
    cfg.write_text('name = "x"\n[membrane]\nprestrech = 3\n')
    assert main(["solve", str(cfg)]) == 2
    assert "did you mean 'prestretch'" in capsys.readouterr().err


def test_console_script_and_help():
    res = _run(["--help"])
    assert res.returncode == 0 and "solve" in res.stdout
    res = _run(["solve", "--help"])
    assert res.returncode == 0 and "example" in res.stdout
    # every built-in case is named (the help named three of seven)
    assert all(case in " ".join(res.stdout.split()) for case in config.BUILTIN_CASES)
    from dea_fenicsx import load_config  # and the API's loader's docstring

    assert all(f"``{case}``" in load_config.__doc__ for case in config.BUILTIN_CASES)


@pytest.mark.parametrize(
    "command",
    [
        ["solve"],
        ["optimize"],
        ["report"],
        ["sweep", "voltage"],
        ["sweep", "area"],
        ["sweep", "workspace"],
        ["bench"],
    ],
)
def test_help_is_plain_text(command, capsys):
    """No reST markup in a command's help (sweep workspace printed its module docstring's
    ``--steps N`` and :math:`u(p) - u_{pre}(p)`)."""
    with pytest.raises(SystemExit):
        main([*command, "--help"])
    text = capsys.readouterr().out
    assert "usage:" in text
    assert not any(mark in text for mark in ("``", ":math:", ":func:", ":class:")), text


@pytest.mark.parametrize("case", ["case1", "case3"])
def test_serial_equals_mpirun_2(case):
    args = ["solve", case, "--mesh", "16", "--json"]
    serial = json.loads(_run(args).stdout)
    res = _run(args, nproc=2)
    assert res.returncode == 0, res.stderr
    parallel = json.loads(res.stdout)
    s = np.array([t["displacement_mm"] for t in serial["targets"]])
    p = np.array([t["displacement_mm"] for t in parallel["targets"]])
    np.testing.assert_allclose(p, s, rtol=1e-6)
    assert parallel["dofs"] == serial["dofs"]


def test_optimize_takes_the_run_lock_once(tmp_path, monkeypatch):
    """``optimize`` locks its run folder in ``optimize_case`` alone (the command does not
    lock it around the call as well), and logs to it inside the lock."""
    from dea_fenicsx.app import run, runlock

    held = []
    hold = runlock.hold

    def counted(folder, *args, **kwargs):
        held.append(Path(folder))
        return hold(folder, *args, **kwargs)

    monkeypatch.setattr(runlock, "hold", counted)
    monkeypatch.setattr(run, "_optimize_case", lambda *args, **kwargs: {})
    assert main(["optimize", "case1", "--out", str(tmp_path / "run"), "-q"]) == 0
    assert held == [tmp_path / "run"]
    assert (tmp_path / "run" / "run.log").is_file()


def test_voltage_flags_read_the_bound_from_the_schema(monkeypatch, capsys, tmp_path):
    """The voltage flags outside the config keys (``--critical-step``, ``sweep voltage
    --to``) take their bound from ``loading.voltage_kV``'s range too."""
    from dea_fenicsx import config

    typ, default, _, help = config.SCHEMA["loading"]["voltage_kV"]
    narrowed = (typ, default, (0, 7, False, False), help)
    monkeypatch.setitem(config.SCHEMA["loading"], "voltage_kV", narrowed)
    assert main(["solve", "case1", "--critical", "--critical-step", "7.5"]) == 2
    assert "--critical-step 7.5: must lie in [0.02, 7] kV" in capsys.readouterr().err
    assert main(["sweep", "voltage", str(tmp_path), "--to", "7.5"]) == 2
    assert "--to 7.5: must lie in (0, 7] kV" in capsys.readouterr().err


def _in_a_fresh_interpreter(code: str) -> None:
    """Run ``code`` (which prints ``ok`` last) in a new Python without MPI's launcher
    variables: what it imports is its own."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_"))}
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300
    )
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-2000:]


def test_a_square_membranes_solve_does_not_load_gmsh():
    """gmsh (its module loads the OCC kernel: 0.6 s of a start-up) is imported only where a
    gmsh mesh is built or read; Case I's square is DOLFINx's own rectangle."""
    code = (
        "import sys\n"
        "from mpi4py import MPI\n"
        "from dea_fenicsx import config\n"
        "from dea_fenicsx.app import cli, report\n"
        "from dea_fenicsx.optim.analysis import Problem\n"
        "Problem.build(config.replace(config.load('case1'), mesh_n=4), MPI.COMM_SELF)\n"
        "assert 'gmsh' not in sys.modules, 'gmsh imported'\n"
        "print('ok')\n"
    )
    _in_a_fresh_interpreter(code)


def test_help_does_not_load_dolfinx():
    """``--help`` (and every parser) reads the report's parts from ``app.options``: the
    drawing modules, and DOLFINx with them, are imported only by the commands that draw."""
    code = (
        "import sys\n"
        "from dea_fenicsx.app.cli import main\n"
        "for args in (['--help'], ['report', '--help']):\n"
        "    try:\n"
        "        main(args)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "loaded = [m for m in ('dolfinx', 'dea_fenicsx.app.report', 'dea_fenicsx.state')\n"
        "          if m in sys.modules]\n"
        "assert not loaded, loaded\n"
        "print('ok')\n"
    )
    _in_a_fresh_interpreter(code)


def test_usage_errors_and_help_print_once_under_mpirun():
    """Every rank parses the command line: its error and its help come from rank 0 alone
    (each rank printed them: the same lines twice on two ranks), every rank exits alike."""
    bad = _run(["sweep", "voltage", "runs/x", "--voltages", "2:8:2"], nproc=2)
    assert bad.returncode == 2
    assert bad.stderr.count("unrecognized arguments: --voltages 2:8:2") == 1, bad.stderr
    helped = _run(["solve", "--help"], nproc=2)
    assert helped.returncode == 0 and helped.stdout.count("usage: dea-fenicsx solve") == 1
