"""The viscoelastic [material] keys and the voltage histories: values and refusals."""

import math

import numpy as np
import pytest

from dea_fenicsx import config, forms
from dea_fenicsx.config import ConfigError
from dea_fenicsx.config.history import VoltageHistory, parse_history, time_grid


def _raw(**material):
    return {
        "name": "visco",
        "material": material,
        "targets": [{"point_mm": [10.0, 0.0], "direction": [1.0, 0.0]}],
    }


def test_preset_sets_the_whole_material():
    cfg = config.from_dict(_raw(preset="vhb4910-wang2016"))
    assert cfg.material == "gent"
    assert cfg.constants == {"mu": 15.36e3, "kappa": 15.36e6, "jm": 3 * (5.99**2 - 1)}
    assert [b.mu for b in cfg.branches] == [26.06e3, 26.53e3, 10.83e3]
    assert [b.tau for b in cfg.branches] == [0.6074, 6.56, 61.25]
    assert config.from_dict(_raw()).branches == ()


def test_branch_keys_add_branches_to_the_equilibrium_material():
    cfg = config.from_dict(
        _raw(branch_moduli_kPa=[20, 5.5], relaxation_times_s=[0.5, 10], branch_model="gent",
             branch_gent_jm=40.0)
    )  # fmt: skip
    assert cfg.material == "neo-hookean"
    assert cfg.branches == (
        forms.Branch("gent", 20e3, 0.5, 40.0),
        forms.Branch("gent", 5.5e3, 10.0, 40.0),
    )


@pytest.mark.parametrize(
    ("material", "key", "words"),
    [
        ({"branch_moduli_kPa": [20], "relaxation_times_s": [0.0]}, "relaxation_times_s", "> 0"),
        ({"branch_moduli_kPa": [20], "relaxation_times_s": [-1]}, "relaxation_times_s", "> 0"),
        (
            {"branch_moduli_kPa": [20, 3], "relaxation_times_s": [1]},
            "relaxation_times_s",
            "one entry",
        ),
        ({"branch_moduli_kPa": [-2], "relaxation_times_s": [1]}, "branch_moduli_kPa", ">= 0"),
        ({"branch_moduli_kPa": "x", "relaxation_times_s": [1]}, "branch_moduli_kPa", "array"),
        (
            {"preset": "vhb4910-wang2016", "model": "gent"},
            "model",
            "must not be given with material.preset",
        ),
        ({"preset": "vhb"}, "preset", "must be one of"),
        ({"branch_model": "mooney-rivlin"}, "branch_model", "must be one of"),
    ],
)
def test_bad_material_keys_are_refused_by_name(material, key, words):
    with pytest.raises(ConfigError, match=f"material.{key}") as err:
        config.from_dict(_raw(**material))
    assert words in str(err.value)


def test_histories_evaluate():
    assert parse_history("step:5").kv(0.0) == 0.0
    assert parse_history("step:5").voltage(1e-9) == 5e3
    ramp = parse_history("ramp:4:2")
    assert [ramp.kv(t) for t in (0.0, 1.0, 2.0, 9.0)] == [0.0, 2.0, 4.0, 4.0]
    sine = parse_history("sine:3:0.5")
    assert sine.kv(0.5) == pytest.approx(3.0, abs=1e-15)
    assert sine.kv(1.0) == pytest.approx(0.0, abs=1e-14)
    np.testing.assert_allclose(time_grid(1.0, 0.25), [0.25, 0.5, 0.75, 1.0])


def test_csv_history_interpolates_and_holds(tmp_path):
    path = tmp_path / "h.csv"
    path.write_text("t_s,kV\n0,0\n1,2\n3,2\n4,0\n")
    h = parse_history(str(path))
    assert h == VoltageHistory("table", times=(0.0, 1.0, 3.0, 4.0), levels=(0.0, 2.0, 2.0, 0.0))
    assert [h.kv(t) for t in (0.5, 2.0, 3.5, 10.0)] == [1.0, 2.0, 1.0, 0.0]


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("0,0\n1,2\n1,3\n", "times must increase, row 3"),
        ("0,0\n2,2\n1,3\n", "times must increase, row 3"),
        ("0,0\n1,abc\n", "row 2"),
        ("0,0\n1,2,3\n", "row 2"),
        ("0,0\n", "at least two rows"),
        ("0,0\n1,nan\n", "not finite"),
    ],
)
def test_bad_csv_histories_are_refused(tmp_path, text, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ConfigError, match="history") as err:
        parse_history(str(path))
    assert words in str(err.value)


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("square:5", "must be step:KV"),
        ("ramp:5", "takes 2 value"),
        ("ramp:5:0", "positive"),
        ("sine:5:-1", "positive"),
        ("step:x", "must be a number"),
        ("step:500", "[-100, 100]"),
        ("missing.csv", "cannot read"),
    ],
)
def test_bad_history_specs_are_refused(spec, words):
    with pytest.raises(ConfigError) as err:
        parse_history(spec)
    assert words in str(err.value)


def test_time_grid_refusals_name_the_flag():
    with pytest.raises(ConfigError, match="--until"):
        time_grid(0.0, 0.1)
    with pytest.raises(ConfigError, match="--dt"):
        time_grid(1.0, 2.0)
    with pytest.raises(ConfigError, match="--dt"):
        time_grid(1.0, math.nan)
    # solve --history step:4 --until 1e9 --dt 0.2 died allocating 37 GiB of times
    with pytest.raises(ConfigError, match=r"--until 1e\+09 with --dt 0.2: 5e\+09 time steps"):
        time_grid(1e9, 0.2)


def test_viscoelastic_config_round_trips_through_config_json():
    """A run folder's config.json gives back the same configuration, branches included."""
    import json

    from dea_fenicsx.app import report

    cfg = config.from_dict(_raw(preset="vhb4910-wang2016"))
    assert cfg.branches
    data = json.loads(json.dumps(report.config_to_dict(cfg), default=list))
    assert report.config_from_dict(data) == cfg


def test_histories_per_electrode_and_their_refusals():
    from dea_fenicsx.config.history import ElectrodeHistories, parse_histories

    both = parse_histories(["B=ramp:4:2", "A=step:2"], ("A", "B", "C"))
    assert isinstance(both, ElectrodeHistories)
    assert both.voltages(1.0) == [2e3, 2e3, 0.0]  # C not given: 0 V throughout
    assert parse_histories(["sine:3:1"], ()).kind == "sine"
    for specs, names, words in (
        (["A=step:4"], (), "one SPEC"),
        (["step:4", "step:2"], (), "one SPEC"),
        (["A=step:4", "A=step:2"], ("A",), "given twice"),
        (["D=step:4"], ("A", "B"), "NAME one of A, B"),
        (["A=ramp:4"], ("A",), "takes 2 value"),
    ):
        with pytest.raises(ConfigError, match=words):
            parse_histories(specs, names)
