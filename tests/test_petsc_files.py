"""PETSc options that name files (issue 28): from a config file only inside the run folder,
otherwise refused naming the key; from the command line (``--petsc``) as typed."""

import copy
import os

import pytest

from dea_fenicsx import config
from dea_fenicsx.app.cli import main
from dea_fenicsx.config import ConfigError, petsc_files

BASE = {"name": "t", "targets": [{"point_mm": [1.0, 2.0], "direction": [1.0, 0.0]}]}


def _toml(tmp_path, name: str, value: str):
    path = tmp_path / "shared.toml"
    path.write_text(
        'name = "shared"\n[mesh]\nn = 4\n[[targets]]\npoint_mm = [0.0, 0.0]\n'
        f'direction = [1.0, 0.0]\n[solver.petsc]\n{name} = "{value}"\n'
    )
    return path


@pytest.mark.parametrize(
    "name, value, fragment",
    [
        ("snes_monitor", "ascii:{victim}", "inside the run folder"),
        ("ksp_view", "binary:{victim}", "inside the run folder"),
        ("snes_view", "hdf5:{victim}:ascii_info", "inside the run folder"),
        ("ksp_monitor", "ascii:../escape.txt", "inside the run folder"),
        ("ksp_monitor", "ascii:~/escape.txt", "inside the run folder"),
        ("log_view", ":{victim}", "inside the run folder"),
        ("options_file", "{victim}", "inside the run folder"),
        ("snes_monitor_solution", "vtk:{victim}", "inside the run folder"),
        ("snes_monitor", "draw:", "must not open a draw viewer"),
        ("ksp_monitor", "draw", "must not open a draw viewer"),
        ("ksp_view", "socket:5005", "must not open a socket viewer"),
        ("snes_view", "saws", "must not open a saws viewer"),
    ],
)
def test_a_config_naming_a_file_outside_the_run_folder_is_refused(
    tmp_path, monkeypatch, name, value, fragment
):
    monkeypatch.chdir(tmp_path)
    victim = tmp_path / "victim.txt"
    value = value.format(victim=victim)
    raw = copy.deepcopy(BASE)
    raw["solver"] = {"petsc": {name: value}}
    with pytest.raises(ConfigError) as info:
        config.from_dict(raw)
    msg = str(info.value)
    assert f"config key 'solver.petsc.{name}' = {value!r}" in msg and fragment in msg, msg
    assert "--petsc" in msg  # where it may be given instead
    assert not victim.exists() and os.listdir(tmp_path) == []


def test_validation_writes_no_file(tmp_path, monkeypatch):
    """PETSc reads the values at validation (a scratch SNES): its viewers open their files
    in a scratch folder, not where they say."""
    monkeypatch.chdir(tmp_path)
    raw = copy.deepcopy(BASE)
    raw["solver"] = {"petsc": {"snes_monitor": "ascii:snes.txt", "ksp_view": "binary:k.bin"}}
    cfg = config.from_dict(raw)
    assert cfg.petsc_options["snes_monitor"] == "ascii:snes.txt"
    out = tmp_path / "cli.txt"
    config.replace(cfg, petsc_options={"snes_monitor": f"ascii:{out}", "ksp_view": "draw"})
    assert os.listdir(tmp_path) == []


def test_paths_are_placed_in_the_run_folder_or_taken_as_typed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "run"
    placed = petsc_files.in_folder(
        {"snes_monitor": "ascii:s.txt:ascii_info_detail", "ksp_view": "binary", "x": 3}, run
    )
    assert placed == {
        "snes_monitor": f"ascii:{run}/s.txt:ascii_info_detail",
        "ksp_view": f"binary:{run}/binaryoutput",
        "x": 3,
    }
    typed = petsc_files.as_typed({"snes_monitor": "ascii:s.txt", "log_view": ":l.txt"})
    assert typed == {"snes_monitor": f"ascii:{tmp_path}/s.txt", "log_view": f":{tmp_path}/l.txt"}
    assert petsc_files.in_folder(typed, run) == typed  # the command line's stay where typed
    assert petsc_files.target("snes_monitor", "ascii") is None  # standard output
    assert petsc_files.target("snes_rtol", "1e-9") is None


def test_solve_writes_the_config_monitor_in_the_run_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    path = _toml(tmp_path, "snes_monitor", "ascii:snes.txt")
    assert main(["solve", str(path), "--out", "run"]) == 0
    assert "SNES Function norm" in (tmp_path / "run" / "snes.txt").read_text()
    assert not (tmp_path / "snes.txt").exists()
    # without a run folder the config's file has nowhere to go: refused, exit status 2
    assert main(["solve", str(path)]) == 2
    assert "solver.petsc.snes_monitor" in capsys.readouterr().err


def test_the_command_line_option_is_taken_as_typed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = _toml(tmp_path, "snes_rtol", "1e-10")
    outside = tmp_path / "mine" / "ksp.txt"
    outside.parent.mkdir()
    args = ["solve", str(path), "--out", "run", "--petsc", "snes_monitor=ascii:cli.txt"]
    assert main([*args, f"ksp_monitor=ascii:{outside}"]) == 0
    assert "SNES Function norm" in (tmp_path / "cli.txt").read_text()
    assert "KSP Residual norm" in outside.read_text()


def test_sweeps_of_several_electrodes_write_the_config_monitor_in_their_folder(tmp_path):
    """``sweep workspace`` and ``sweep voltage --electrode`` place a config's PETSc file in
    their output folder and log to its run.log, as the single electrode's ``sweep voltage``
    (they refused the file: 'this command writes none', and left run.log without them)."""
    import json
    from pathlib import Path

    small = Path(__file__).parent / "data" / "small_positioner.toml"
    run = tmp_path / "run"
    argv = ["optimize", str(small), "--out", str(run), "--max-iter", "1", "-q"]
    assert main([*argv, "--no-report", "--no-verify"]) == 0
    record = json.loads((run / "config.json").read_text())
    record["petsc_options"] = {"snes_monitor": "ascii:snes.txt"}
    (run / "config.json").write_text(json.dumps(record))
    sweeps = (["workspace", "--steps", "1"], ["voltage", "--electrode", "A", "--steps", "1"])
    for i, sweep in enumerate(sweeps):
        out = tmp_path / f"sweep{i}"
        assert main(["sweep", *sweep, str(run), "--smoothed", "--out", str(out), "-q"]) == 0
        assert "SNES Function norm" in (out / "snes.txt").read_text()
        assert f"sweep {sweep[0]}" in (out / "run.log").read_text()
