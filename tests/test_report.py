"""optimize -> pictures and masks; report, sweep voltage, quiet/verbose/run.log; mpirun -n 2."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx import levelset
from dea_fenicsx.app import maskfile
from dea_fenicsx.app.cli import main
from dea_fenicsx.base import logs

ROOT = Path(__file__).resolve().parents[1]
PICTURES = ("pattern.png", "deformed.png", "fields.png", "history.png", "evolution.gif")
FILES = (*PICTURES, "fields.xdmf", "fields.h5", "mask.svg", "mask.dxf", "config.json", "run.log")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "case1"
    args = ["optimize", "case1", "--max-iter", "3", "--mesh", "10", "--grid", "41"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    logs.close_file()
    return out


def test_optimize_writes_pictures_masks_and_log(run_dir):
    import imageio.v3 as iio

    for name in FILES:
        assert (run_dir / name).is_file(), name
    for name in PICTURES[:-1]:
        image = iio.imread(run_dir / name)
        assert image.shape[0] > 300 and image.shape[1] > 300, name
        assert image[..., :3].std() > 20, f"{name} looks blank"
    deformed = iio.imread(run_dir / "deformed.png")
    assert deformed.shape[1] > 1.6 * deformed.shape[0]  # optimised and intuitive side by side
    gif = iio.imread(run_dir / "evolution.gif", index=None)
    assert gif.shape[0] >= 2 and gif.shape[1:3] == (400, 400)
    # the default install has a video writer (imageio-ffmpeg, a dependency)
    video = iio.imread(run_dir / "evolution.mp4", index=None, plugin="FFMPEG")
    assert video.shape[0] >= gif.shape[0] and video.shape[1:3] == (400, 400)
    assert "evolution.mp4 skipped" not in (run_dir / "run.log").read_text()
    log = (run_dir / "run.log").read_text()
    assert "optimize case1 --max-iter 3" in log and "1 process(es)" in log
    assert "wrote to" in log
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["mesh_n"] == 10 and cfg["grid_n"] == 41 and cfg["name"] == "case1"


def test_report_regenerates_and_mask_options(run_dir, capsys):
    for name in ("pattern.png", "mask.svg", "mask.dxf"):
        (run_dir / name).unlink()
    args = ["report", str(run_dir), "--only", "pattern", "mask", "--reference"]
    assert main(args) == 0
    assert (run_dir / "pattern.png").is_file() and (run_dir / "mask.svg").is_file()
    assert "mask.dxf" in capsys.readouterr().err  # "wrote to DIR/: ..." (log, stderr)
    grid, phi = levelset.load_npz(run_dir / "levelset.npz")
    area = levelset.exact_area(phi, grid) * 1e6
    assert maskfile.read_dxf_area(run_dir / "mask.dxf") == pytest.approx(area, rel=0.01)
    # prestretched (default) with a minimum feature size, quietly
    assert main(["report", str(run_dir), "--only", "mask", "--min-feature", "0.5", "-q"]) == 0
    assert capsys.readouterr() == ("", "")
    pre = maskfile.read_dxf_area(run_dir / "mask.dxf")
    assert pre == pytest.approx(9 * area, rel=0.05)
    logs.close_file()


def test_report_errors(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "no such run folder" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2  # empty folder: no config, no design
    assert "config" in capsys.readouterr().err
    # a mask option with --only parts that draw no mask (it was dropped unseen)
    for flag in (["--min-feature", "2"], ["--reference"]):
        assert main(["report", str(tmp_path), "--only", "deformed", "pattern", *flag]) == 2
        err = capsys.readouterr().err
        assert f"{flag[0]} shapes the mask, which --only deformed pattern does not draw" in err
    logs.close_file()


def test_report_with_another_config_warns_naming_the_keys(run_dir, tmp_path, capsys):
    """--config of another case than the folder's config.json: drawn as asked, with a
    warning naming what differs (the pictures of case2's target over case1's history were
    drawn silently); the folder's own configuration draws without one."""
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    args = ["report", str(copy), "--only", "history"]
    assert main([*args, "--config", "case2"]) == 0
    err = capsys.readouterr().err
    assert f"warning: --config case2 is not the configuration {copy} was run with" in err
    assert "optimization.area_fraction 0.45 -> 0.65" in err and "name 'case1' -> 'case2'" in err
    assert main(args) == 0 and "warning" not in capsys.readouterr().err
    logs.close_file()


def test_sweep_voltage_csv_and_alpha(run_dir, capsys):
    assert main(["sweep", "voltage", str(run_dir), "--to", "4", "--steps", "2", "-q"]) == 0
    with open(run_dir / "sweep_voltage.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["voltage_kV"]) for r in rows] == [0.0, 2.0, 4.0]
    for r in rows[1:]:
        jo, ji, alpha = (float(r[k]) for k in ("optimized_mm", "intuitive_mm", "alpha_percent"))
        assert ji > 0
        assert alpha == pytest.approx(100 * (jo - ji) / ji)
    assert float(rows[2]["intuitive_mm"]) > float(rows[1]["intuitive_mm"])
    assert (run_dir / "sweep_voltage.png").stat().st_size > 10_000
    logs.close_file()


def test_sweep_voltage_stops_at_last_converged_voltage(run_dir, tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["sweep", "voltage", str(run_dir), "--to", "12", "--steps", "2", "--out", str(out)]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "last converged voltage" in captured.err
    summary = json.loads((out / "sweep_voltage.json").read_text())
    for d in summary["designs"].values():
        # the membrane loses stability between 6 and 12 kV (about 7.7 kV for Case I)
        assert 6.0 < d["last_converged_kV"] < 12.0
        assert "last converged voltage" in d["stopped"]
    volts = [r["voltage_kV"] for r in summary["rows"]]
    assert volts[:2] == [0.0, 6.0] and max(volts) < 12.0
    assert "last converged voltage" in (out / "run.log").read_text()
    logs.close_file()


def test_verbose_and_help(run_dir, capsys):
    assert main(["report", str(run_dir), "--only", "mask", "-v"]) == 0
    err = capsys.readouterr().err
    assert "report: pattern+mask in" in err  # timings only with --verbose
    logs.close_file()
    for sub in (["report"], ["sweep"], ["sweep", "voltage"], ["sweep", "area"]):
        with pytest.raises(SystemExit):
            main([*sub, "--help"])
        text = capsys.readouterr().out
        assert "example" in text and "dea-fenicsx" in text


def test_report_under_mpirun_2_matches_serial(run_dir, tmp_path):
    """Collective field computations, rank-0 files: the same mask and fields under MPI."""
    par = tmp_path / "par"
    par.mkdir()
    for name in ("levelset.npz", "config.json", "history.csv", "snapshots.npz"):
        (par / name).write_bytes((run_dir / name).read_bytes())
    env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
    cmd = ["mpirun", "-n", "2", sys.executable, "-m", "dea_fenicsx", "report", str(par), "-q"]
    cmd += ["--only", "deformed", "fields", "mask"]  # the collective parts
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert res.returncode == 0, res.stderr
    for name in ("deformed.png", "fields.png", "fields.xdmf", "mask.dxf", "run.log"):
        assert (par / name).is_file(), name
    a_par = maskfile.read_dxf_area(par / "mask.dxf")
    assert main(["report", str(run_dir), "--only", "mask", "-q"]) == 0
    logs.close_file()
    assert a_par == pytest.approx(maskfile.read_dxf_area(run_dir / "mask.dxf"), rel=1e-12)
    log = (par / "run.log").read_text()
    assert "2 process(es)" in log and log.count("dea-fenicsx 0.1.0") == 1
    h5py = pytest.importorskip("h5py")  # Debian's python3-h5py; not a hard dependency
    with h5py.File(par / "fields.h5") as fp, h5py.File(run_dir / "fields.h5") as fs:
        for name in ("strain_max", "true_field_MV_m"):
            vp = np.sort(np.ravel(fp[f"Function/{name}/0"][()]))
            vs = np.sort(np.ravel(fs[f"Function/{name}/0"][()]))
            np.testing.assert_allclose(vp, vs, rtol=1e-6, atol=1e-9)


def test_config_reference_documents_every_key_with_its_default():
    import tomllib

    from dea_fenicsx.config import SCHEMA

    rows = {}
    for line in (ROOT / "docs" / "config.md").read_text().splitlines():
        if line.startswith("| `"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0].strip("`")] = cells[1]
    for section, keys in SCHEMA.items():
        for key, (_, default, _, _) in keys.items():
            name = f"{section}.{key}" if section else key
            assert name in rows, f"docs/config.md lacks {name}"
            if default is None:
                assert rows[name] == "required", name
            else:
                documented = tomllib.loads(f"v = {rows[name]}")["v"]
                assert documented == default, f"{name}: docs {rows[name]}, code {default!r}"


def _damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: min(1000, len(data) // 2)])
    elif how == "zeroed":
        path.write_bytes(bytes(len(data)))
    else:  # text where numbers or an archive belong
        path.write_text("not, what\nthe tool, wrote\n")


@pytest.mark.parametrize("how", ["truncated", "zeroed", "garbage"])
def test_damaged_run_files_give_a_message_never_a_traceback(run_dir, tmp_path, capsys, how):
    """Every file of a run folder that report, sweep and solve --design read, damaged in
    turn: the command exits 0 (a picture left out, with a warning) or 2 naming the file."""
    import shutil

    for name in ("levelset.npz", "history.csv", "result.json", "config.json", "snapshots.npz"):
        run = tmp_path / f"{how}-{name}"
        shutil.copytree(run_dir, run)
        if name == "result.json":  # read only without config.json
            (run / "config.json").unlink()
        _damage(run / name, how)
        design = ["--design", str(run / "levelset.npz")]
        commands = [
            ["report", str(run), "--only", "history", "animation", "mask"],
            ["sweep", "voltage", str(run), "--to", "1", "--steps", "1", "-q"],
            ["solve", "case1", "--mesh", "6", *design],
        ]
        for command in commands:
            code = main(command)
            err = capsys.readouterr().err
            assert code in (0, 2), (name, command, err)
            assert "Traceback" not in err
            if code == 2:
                assert str(run / name) in err or str(run) in err, (name, err)
            elif name in ("history.csv", "snapshots.npz") and command[0] == "report":
                assert name in err, err  # the warning names what was left out
        logs.close_file()


def test_damaged_levelsets_of_several_electrodes(tmp_path):
    """``levelsets.npz`` (several electrodes) damaged or of other electrodes: one error
    naming the file."""
    from dea_fenicsx import config
    from dea_fenicsx.app.electrodes import read_levelsets, write_levelsets
    from dea_fenicsx.optim.analysis import design_grid

    cfg = config.load("positioner")
    grid = design_grid(cfg)
    names = [e.name for e in cfg.electrodes]
    path = tmp_path / "levelsets.npz"
    write_levelsets(path, grid, np.stack([-grid.X - 1e-3 * k for k in range(len(names))]), names)
    assert read_levelsets(path, cfg, grid).shape == (len(names), *grid.shape)
    good = path.read_bytes()
    for how in ("truncated", "zeroed", "garbage"):
        path.write_bytes(good)
        _damage(path, how)
        with pytest.raises(levelset.LevelSetFileError, match=str(path)):
            read_levelsets(path, cfg, grid)
    write_levelsets(path, grid, np.stack([-grid.X]), ["other"])
    with pytest.raises(levelset.LevelSetFileError, match="the configuration has"):
        read_levelsets(path, cfg, grid)
    with pytest.raises(levelset.LevelSetFileError, match="does not exist"):
        read_levelsets(tmp_path / "none.npz", cfg, grid)


@pytest.mark.parametrize(
    ("case", "overrides"),
    [
        ("case1", {}),
        ("case1", {"design.wiring": True, "design.terminals": [{"side": "top"}]}),
        ("case1", {"design.wiring": True, "design.terminals": [{"box_mm": [-20, -20, 20, -19]}]}),
        ("plate", {}),
        ("pure-shear", {}),
        ("circle", {}),
    ],
)
def test_a_run_folders_config_json_gives_back_the_configuration(case, overrides):
    """config.json (report, sweep, resume read it) round-trips every configuration: bodies,
    zones, terminals and outlines included."""
    from dea_fenicsx import config
    from dea_fenicsx.app.report import config_from_dict, config_to_dict

    cfg = config.load(case, overrides=overrides)
    assert config_from_dict(json.loads(json.dumps(config_to_dict(cfg)))) == cfg
