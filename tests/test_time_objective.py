"""Designs for the time response of a viscoelastic membrane (``[time]``): the keys, the
weights of the objective, its adjoint gradient (Taylor), the equilibrium design of a
viscoelastic material, and an optimisation whose every record is a march."""

import json

import numpy as np
import pytest
from test_cli import _run
from test_visco_reference import BRANCHES
from test_visco_state import _cfg, _state

from dea_fenicsx import config
from dea_fenicsx.app.report import read_config
from dea_fenicsx.config.history import VoltageHistory
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.timeobjective import TimeResponseObjective
from dea_fenicsx.state.timestep import march

PRESET = {"preset": "vhb4910-wang2016"}


def _raw(time=None, material=None, **extra):
    raw = {
        "name": "timed",
        "material": dict(PRESET if material is None else material),
        "targets": [{"point_mm": [10.0, 0.0], "direction": [1.0, 0.0]}],
        "mesh": {"n": 8},
        "levelset": {"grid": 21},
        "loading": {"voltage_kV": 4.0},
        "time": {"history": "step:4", "time_s": 0.3, "dt_s": 0.1} if time is None else time,
    }
    raw.update(extra)
    return raw


@pytest.mark.parametrize(
    ("time", "extra", "key", "words"),
    [
        ({"history": "step:4"}, {}, "time.time_s", "positive time"),
        # the range says so too (it read [0, 1e+06], then refused 0)
        ({"history": "step:4", "time_s": 0.0}, {}, "time.time_s", r"must lie in \(0, 1e\+06\]"),
        ({"history": "step:4", "time_s": -1.0}, {}, "time.time_s", r"must lie in \(0, 1e\+06\]"),
        ({"history": "stp:4", "time_s": 1.0}, {}, "time.history", "step:KV"),
        ({"objective": "mean"}, {}, "time.objective", "only used with time.history"),
        ({"history": "step:4", "time_s": 0.1, "dt_s": 0.5}, {}, "time.dt_s", "must not exceed"),
        # 1e11 steps: the march's times filled the memory (a numpy traceback) or ran for years
        ({"history": "step:4", "time_s": 1e6, "dt_s": 1e-5}, {}, "time.dt_s", "at most 1e\\+06"),
        (
            {"history": "step:4", "objective": "mean", "window_s": [1.0, 0.5]},
            {},
            "time.window_s",
            "0 <= start < end",
        ),
        (
            {"history": "step:4", "time_s": 1.0, "window_s": [0.0, 1.0]},
            {},
            "time.window_s",
            "is not used",
        ),
        (None, {"material": {"model": "neo-hookean"}}, "time.history", "viscoelastic"),
        (
            None,
            {"optimization": {"voltages_kV": [3.0, 4.0]}},
            "optimization.voltages_kV",
            "time objective",
        ),
        (None, {"breakdown": {"constraint": True}}, "breakdown.constraint", "time objective"),
    ],
)
def test_bad_time_keys_are_refused_naming_the_key(time, extra, key, words):
    raw = _raw(time)
    raw.update(extra)
    with pytest.raises(config.ConfigError, match=words) as err:
        config.from_dict(raw)
    assert f"'{key}'" in str(err.value)


def test_a_time_outside_a_csv_history_is_refused(tmp_path):
    (tmp_path / "v.csv").write_text("t,kV\n0,0\n0.2,4\n1.0,4\n")
    raw = _raw({"history": "v.csv", "time_s": 2.0, "dt_s": 0.5})
    with pytest.raises(config.ConfigError, match="outside the history .* 1 s"):
        config.from_dict(raw, base=tmp_path)
    raw["time"]["time_s"] = 1.0  # the CSV is found relative to the config file
    assert config.from_dict(raw, base=tmp_path).time.history.kind == "table"


def test_a_tracking_error_is_the_rms_distance_to_the_trajectory(tmp_path):
    (tmp_path / "r.csv").write_text("t_s,target_0_mm\n0,0\n1,2\n")
    spec = {"history": "step:4", "objective": "track", "window_s": [0.0, 1.0], "dt_s": 0.25}
    spec["trajectory"] = "r.csv"
    t = config.from_dict(_raw(spec), base=tmp_path).time
    times = np.concatenate([[0.0], t.times()])
    np.testing.assert_allclose(t.wanted()[:, 0], 2e-3 * times)
    J, dJ = t.value(t.wanted() + 1e-3)  # 1 mm off all along: an RMS error of 1 mm
    assert J == pytest.approx(1e-3)
    np.testing.assert_allclose(dJ[:, 0], t.weights())  # d sqrt(sum c e^2) = c e / J
    for bad, words in (
        ({"trajectory": "missing.csv"}, "cannot be read"),
        ({"window_s": [0.0, 2.0]}, "within the trajectory's times"),
        ({"trajectory": ""}, "must name a CSV"),
    ):
        with pytest.raises(config.ConfigError, match=words) as err:
            config.from_dict(_raw({**spec, **bad}), base=tmp_path)
        assert "time." in str(err.value)
    (tmp_path / "two.csv").write_text("0,1,2\n1,1,2\n")
    with pytest.raises(config.ConfigError, match="1 value"):
        config.from_dict(_raw({**spec, "trajectory": "two.csv"}), base=tmp_path)
    with pytest.raises(config.ConfigError, match="only used with time.objective = 'track'"):
        config.from_dict(_raw({"history": "step:4", "time_s": 1.0, "trajectory": "r.csv"}))


def test_the_weights_pick_the_time_or_integrate_the_window():
    at = config.from_dict(_raw()).time
    np.testing.assert_array_equal(at.weights(), [0, 0, 0, 1])
    mean = config.from_dict(
        _raw({"history": "step:4", "objective": "mean", "window_s": [0.2, 1.0], "dt_s": 0.1})
    ).time
    w, t = mean.weights(), np.concatenate([[0.0], mean.times()])
    assert w.sum() == pytest.approx(1.0)
    # the trapezoidal mean of a linear function over [0.2, 1] is its midpoint value
    assert w @ (3 * t + 1) == pytest.approx(3 * 0.6 + 1)
    assert np.all(w[t < 0.15] == 0)


@pytest.mark.mpi
def test_a_viscoelastic_material_is_designed_for_its_equilibrium():
    """Without [time] a viscoelastic state solves the equilibrium branch alone (every
    branch relaxed), which a long held march reaches."""
    visco = _state(_cfg(BRANCHES))
    X = visco.Q.tabulate_dof_coordinates()[:, 0]
    visco.set_design_values(-X)
    visco.solve(6e3)
    equilibrium = visco.directional_displacements().copy()
    elastic = _state(_cfg(()))
    elastic.set_design_values(-X)
    elastic.solve(6e3)
    np.testing.assert_allclose(equilibrium, elastic.directional_displacements(), rtol=1e-10)
    response = march(visco, VoltageHistory("step", 6.0), np.cumsum(10.0 ** np.arange(-1, 7)))
    np.testing.assert_allclose(response.displacements[-1], equilibrium, rtol=1e-6)
    visco.solve(6e3)  # and after the march the equilibrium again
    np.testing.assert_allclose(visco.directional_displacements(), equilibrium, rtol=1e-8)


@pytest.mark.mpi
def test_the_response_picture_marks_what_the_objective_measures(tmp_path, monkeypatch):
    """response.png: the tracking objective's window shaded and its wanted trajectory
    drawn (the picture had a line at the window's end, labelled 'objective time'); the
    title says what is measured when."""
    from types import SimpleNamespace

    from matplotlib.figure import Figure

    from dea_fenicsx.app import timeresponse

    drawn = []
    monkeypatch.setattr(Figure, "savefig", lambda fig, path, **kw: drawn.append(fig))
    (tmp_path / "r.csv").write_text("t_s,target_0_mm\n0,0\n1,2\n")
    spec = {"history": "step:4", "objective": "track", "window_s": [0.5, 1.0], "dt_s": 0.25}
    times = [0.0, 0.25, 0.5, 0.75, 1.0]
    curves = {"optimized": SimpleNamespace(times=times, displacements=[[1e-3 * t] for t in times])}
    for time, title in (
        ({**spec, "trajectory": "r.csv"}, "objective: RMS error to the trajectory over 0.5-1 s"),
        ({**spec, "objective": "mean"}, "objective: mean over 0.5-1 s"),
        (None, "objective at 0.3 s"),
    ):
        cfg = config.from_dict(_raw(time), base=tmp_path)
        timeresponse.write_responses(tmp_path / "response.png", curves, cfg)
        ax = drawn[-1].axes[0]
        assert ax.get_title().endswith(title)
        labels = [a.get_label() for a in (*ax.get_lines(), *ax.patches)]
        if time is None:
            assert "objective time" in labels and "objective window" not in labels
            continue
        assert "objective window" in labels and "objective time" not in labels
        wanted = [line for line in ax.get_lines() if line.get_label() == "wanted"]
        if time["objective"] == "track":
            np.testing.assert_allclose(wanted[0].get_ydata(), 2.0 * np.array(times))
        else:
            assert not wanted


@pytest.mark.parametrize("objective", ["at", "mean", "track"])
def test_time_objective_gradient_passes_the_taylor_test(tmp_path, objective):
    """The grid gradient of the loop's objective; the mean's and the tracking error's
    window starts at 0 under a voltage at 0 (a CSV history), so the instantaneous
    response's term is in it."""
    (tmp_path / "v.csv").write_text("0,2\n0.25,5\n1,5\n")
    (tmp_path / "r.csv").write_text("t_s,target_0_mm\n0,0.5\n0.4,3\n")
    spec = {"history": str(tmp_path / "v.csv"), "dt_s": 0.1, "objective": objective}
    spec.update({"time_s": 0.3} if objective == "at" else {"window_s": [0.0, 0.3]})
    if objective == "track":
        spec["trajectory"] = str(tmp_path / "r.csv")
    raw = _raw(spec)
    raw["solver"] = {"petsc": {"snes_rtol": 1e-13, "snes_atol": 1e-13}}
    problem = Problem.build(config.from_dict(raw))
    obj = TimeResponseObjective(problem)
    X, Y = problem.grid.X, problem.grid.Y
    phi = -X + 0.002 * np.cos(300 * Y)
    dphi = 2e-3 * np.sin(200 * X + 100 * Y + 0.3)
    _, j0, (g,) = obj.solve([phi])
    dot = float(np.sum(g * dphi))
    assert abs(dot) > 1e-3 * abs(j0)
    r1 = []
    for h in (0.1, 0.05, 0.025, 0.0125):
        r1.append(abs(obj.solve([phi + h * dphi], gradient=False)[1] - j0 - h * dot))
    rates = np.log2(np.array(r1[:-1]) / r1[1:])
    assert np.all(rates > 1.9), (r1, rates)


@pytest.mark.slow
def test_optimize_for_a_time_improves_and_records_marches(tmp_path):
    """A few iterations on a coarse mesh, serial and under mpirun -n 2: the same history;
    every record is a march, the sharp one on the conforming mesh too."""
    path = tmp_path / "timed.toml"
    lines = [
        'name = "timed"',
        "[material]",
        'preset = "vhb4910-wang2016"',
        "[loading]",
        "voltage_kV = 4.0",
        "[[targets]]",
        "point_mm = [10.0, 0.0]",
        "direction = [1.0, 0.0]",
        "[mesh]",
        "n = 8",
        "[levelset]",
        "grid = 21",
        "[time]",
        'history = "step:4"',
        "time_s = 0.3",
        "dt_s = 0.1",
        # the wiring off: on this 21-node grid it drops the islands the holes start's
        # first steps cut off, and 6 iterations reach 0.88 mm against the intuitive 1.51
        # (2.11 mm with it off); the test is of the time objective, not of the wiring
        "[design]",
        "wiring = false",
    ]
    path.write_text("\n".join(lines) + "\n")
    runs = {}
    for ranks in (1, 2):
        out = tmp_path / f"run{ranks}"
        args = ["optimize", str(path), "--out", str(out), "--max-iter", "6"]
        done = _run(args + ["--quiet"] * (ranks == 2), nproc=ranks)
        assert done.returncode == 0, done.stderr
        runs[ranks] = json.loads((out / "result.json").read_text())
        assert (out / "response.png").stat().st_size > 0
        if ranks == 1:  # the files written are listed, response.png among them
            assert f"wrote to {out}/: response.png" in done.stderr, done.stderr
    # the voltage sweep of a design for a time is of equilibria, and says so
    done = _run(["sweep", "voltage", str(tmp_path / "run1"), "--to", "4", "--steps", "2"])
    assert done.returncode == 0, done.stderr
    swept = json.loads((tmp_path / "run1" / "sweep_voltage.json").read_text())
    assert swept["response"] == "equilibrium (branches relaxed)"
    assert "equilibrium (branches relaxed), not a march through time" in done.stdout
    # a whole report draws response.png again, as optimize drew it (it kept the old one)
    (tmp_path / "run1" / "response.png").unlink()
    done = _run(["report", str(tmp_path / "run1")])
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "run1" / "response.png").stat().st_size > 0
    one, two = runs[1], runs[2]
    assert one["time_objective"]["objective"] == "at"
    assert one["times_s"][-1] == pytest.approx(0.3)
    assert one["objective_mm"] > one["intuitive"]["objective_mm"]
    # the sharp electrode on the conforming mesh is marched too (8 x 8 cells: 13 % apart),
    # the contour's (a mask's score would be an equilibrium)
    assert one["objective_sharp_mm"] == pytest.approx(one["objective_mm"], rel=0.2)
    assert one["objective_sharp_mm"] == one["conforming"]["objective_mm"]
    assert one["objective_sharp_mm"] > one["intuitive"]["objective_sharp_mm"]
    assert two["objective_mm"] == pytest.approx(one["objective_mm"], rel=1e-6)
    # the run folder's config.json gives back the time objective (report, resume)
    assert read_config(tmp_path / "run1") == config.load(path)


@pytest.mark.mpi
@pytest.mark.parametrize("hold_s", [None, 30.0])
def test_a_viscoelastic_masks_prestretch_is_the_marchs(hold_s):
    """The map a mask is drawn with (and the smallest stretch the gap closes by) on a fresh
    state is the march's prestretched state at t = 0 (relaxed, or held): it was the virgin
    membrane's instantaneous stretch, so report drew another mask than optimize (a
    two-electrode VHB strip: gap 29.11 against 29.21 mm). A strip with free sides."""
    from dea_fenicsx.app import mask

    time = {"history": "step:4", "time_s": 0.2, "dt_s": 0.1}
    if hold_s is not None:
        time["hold_s"] = hold_s
    membrane = {
        "shape": "rectangle",
        "width_mm": 40.0,
        "height_mm": 24.0,
        "clamped": ["top", "bottom"],
        "prestretch": [1.6, 2.2],
    }
    cfg = config.from_dict(_raw(time=time, membrane=membrane))
    points = np.array([[0.0, 0.0], [0.015, 0.004], [0.0199, -0.002], [-0.01, 0.011]])
    problem = Problem.build(cfg)
    fresh = mask.prestretch_map(problem.state)(points)
    response = TimeResponseObjective(problem)
    response.march(problem.intuitive())
    marched = mask.prestretch_map(problem.state)(points)
    np.testing.assert_allclose(fresh, marched, rtol=0, atol=1e-12)
    # and not the virgin membrane's instantaneous stretch (what it was: 0.1 mm off)
    virgin = Problem.build(cfg)
    virgin.state.fields.viscous.virgin()
    virgin.state.solve_prestretch()
    assert np.abs(mask.prestretch_map(virgin.state)(points) - marched).max() > 1e-5
