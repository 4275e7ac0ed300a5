"""Config validation: every bad value is named (key, value, what is allowed); good ones run.

The property tests throw random configs at ``config.from_dict``: each one is either
accepted (and then builds and solves at 4 elements per side) or rejected with a
``ConfigError`` that names the key, shows the value and says what is allowed.
"""

import copy
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dea_fenicsx import config
from dea_fenicsx.config import SCHEMA, Config, ConfigError
from dea_fenicsx.config.schema import _show

BASE = {"name": "t", "targets": [{"point_mm": [1.0, 2.0], "direction": [1.0, 0.0]}]}
SECTIONS = [
    s for s in SCHEMA if s not in ("", "targets", "electrodes", "load_cases", "load_cases.targets")
]
ALLOWED = re.compile(
    r"must|allowed|did you mean|is required|only used|not supported|PETSc refused|not an option"
)
KEY_PATTERNS = (
    re.compile(r"unknown config key '([^']+)' = "),
    re.compile(r"unknown PETSc option '([^']+)' = "),
    re.compile(r"config key '([^']+)' = "),
    re.compile(r"config key '([^']+)' is required"),
)
_MISSING = object()


def _with(**changes) -> dict:
    """BASE with ``section__key=value`` (or a whole ``section=value``) changes."""
    raw = copy.deepcopy(BASE)
    for name, value in changes.items():
        section, _, key = name.partition("__")
        if key:
            raw.setdefault(section, {})[key] = value
        else:
            raw[section] = value
    return raw


def _lookup(raw: dict, key: str):
    """The raw value at a dotted key such as ``targets[0].point_mm`` (or _MISSING)."""
    m = re.fullmatch(r"targets\[(\d+)\](?:\.(.*))?", key, flags=re.S)
    if m:
        path = ["targets", int(m.group(1))] + ([m.group(2)] if m.group(2) is not None else [])
    elif key.startswith("solver.petsc."):
        path = ["solver", "petsc", key[len("solver.petsc.") :]]
    elif "." in key:
        path = key.split(".", 1)
    else:
        path = [key]
    node = raw
    for part in path:
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                return _MISSING
        elif not isinstance(node, dict) or part not in node:
            return _MISSING
        node = node[part]
    return node


def assert_good_message(err: ConfigError, raw: dict) -> None:
    """The message names the key, shows the value (unless missing) and what is allowed."""
    msg = str(err)
    assert "\n" not in msg and len(msg) < 2000, msg
    key = None
    for pattern in KEY_PATTERNS:
        m = pattern.search(msg)
        if m:
            key = m.group(1)
            break
    assert key is not None, f"no key named in: {msg}"
    assert ALLOWED.search(msg), f"nothing said about what is allowed: {msg}"
    value = _lookup(raw, key)
    if "is required" in msg:
        assert value is _MISSING, msg
        return
    if value is _MISSING:  # a relation names a key left at its default
        section, _, name = key.partition(".")
        default = SCHEMA[section][name][1] if name in SCHEMA.get(section, {}) else _MISSING
        assert f"= {_show(default)} (default):" in msg, msg
        return
    assert _show(value) in msg, f"value {value!r} not shown: {msg}"


# -- strategies ------------------------------------------------------------------------
junk = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.booleans(),
    st.text(max_size=6),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.sampled_from(["a", "n", "x"]), st.integers(0, 3), max_size=2),
)


def _valid_value(typ, default, check):
    if isinstance(check, tuple) and check and isinstance(check[0], str):
        return st.sampled_from(check)
    if isinstance(check, tuple):
        lo, hi, lo_open, hi_open = check
        if typ is int:
            return st.integers(lo + lo_open, min(hi - hi_open, lo + 300))
        return st.floats(lo, hi, exclude_min=lo_open, exclude_max=hi_open)
    if typ is bool:
        return st.booleans()
    if typ is list:
        return st.lists(st.floats(-25, 25), min_size=2, max_size=2)
    if typ is dict:
        return st.just({})
    return st.text(st.characters(min_codepoint=48, max_codepoint=122), min_size=1, max_size=8)


def _typo(word: str):
    """A near miss of a real key (drop, double or swap a letter)."""
    return st.integers(0, max(len(word) - 1, 0)).flatmap(
        lambda i: st.sampled_from(
            [word[:i] + word[i + 1 :], word[:i] + word[i] + word[i:], word[:i] + "x" + word[i:]]
        )
    )


# PETSc's names (PETSc itself checks them; no list is kept in the package)
petsc_names = st.one_of(
    st.sampled_from(
        ["snes_max_it", "snes_rtol", "snes_atol", "snes_type", "snes_linesearch_type"]
        + ["ksp_type", "ksp_rtol", "ksp_max_it", "pc_type", "pc_factor_mat_solver_type"]
    ),
    st.sampled_from(["snes_max_it", "snes_rtol", "pc_type", "snes_type"]).flatmap(_typo),
    st.sampled_from(["-snes_rtol", "dea_snes_rtol", "mat_mumps_icntl_14", "snes_qn_type"]),
)
petsc_values = st.one_of(
    st.integers(-2, 50),
    st.floats(-1.0, 1.0),
    st.sampled_from(["lu", "mumps", "newtonls", "bt", "gmres", "1e-8", "abc", "true"]),
    st.booleans(),
    st.floats(allow_nan=True, allow_infinity=True),
)


@st.composite
def any_config(draw) -> dict:
    """BASE with a few random edits: valid values, junk, typos, unknown keys, bad targets."""
    raw = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(0, 5))):
        section = draw(st.sampled_from(SECTIONS + [""]))
        schema = SCHEMA[section]
        kind = draw(st.sampled_from(["valid", "valid", "valid", "junk", "typo", "drop"]))
        key = draw(st.sampled_from(sorted(schema)))
        typ, default, check, _ = schema[key]
        table = raw if section == "" else raw.setdefault(section, {})
        if not isinstance(table, dict):
            continue
        if kind == "valid":
            table[key] = draw(_valid_value(typ, default, check))
        elif kind == "junk":
            table[key] = draw(junk)
        elif kind == "typo":
            table[draw(_typo(key))] = draw(_valid_value(typ, default, check))
        elif key in table:
            del table[key]
    if draw(st.integers(0, 4)) == 0:
        raw["solver"] = {"petsc": draw(st.dictionaries(petsc_names, petsc_values, max_size=3))}
    if draw(st.integers(0, 5)) == 0:
        raw[draw(st.sampled_from(SECTIONS))] = draw(junk)
    if draw(st.integers(0, 3)) == 0:
        point = st.one_of(st.lists(st.floats(-30, 30), min_size=2, max_size=2), junk)
        direction = st.one_of(
            st.lists(st.floats(-2, 2), min_size=2, max_size=2),
            st.just([0, 0]),
            st.just([1e308, -1e308]),
            junk,
        )
        target = st.fixed_dictionaries({"point_mm": point, "direction": direction})
        raw["targets"] = draw(st.one_of(st.lists(target, max_size=3), junk))
    return raw


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(any_config())
def test_random_configs_accepted_or_named(raw):
    try:
        cfg = config.from_dict(raw)
    except ConfigError as err:
        assert_good_message(err, raw)
        return
    # accepted: SI, finite, and everything the model needs holds
    assert isinstance(cfg, Config)
    half = cfg.half
    for t in cfg.targets:
        assert max(abs(t.point[0]), abs(t.point[1])) < half
        assert math.hypot(*t.direction) == pytest.approx(1.0)
    # mu_2 / mu (Mooney-Rivlin) may be 0: neo-Hookean written as Mooney-Rivlin
    ratio = cfg.constants.get("mr_ratio", 0.0)
    assert 0 <= ratio < 1
    moduli = [v for k, v in cfg.constants.items() if k != "mr_ratio"]
    for value in (cfg.side, cfg.thickness, cfg.permittivity, *moduli):
        assert math.isfinite(value) and value > 0
    assert 0 < cfg.area_fraction < 1 and cfg.prestretch >= 1 and cfg.voltage >= 0
    assert cfg.optimization["min_iter"] <= cfg.optimization["max_iter"]
    assert cfg.smoothing >= 0.5 * cfg.side / (cfg.grid_n - 1) * (1 - 1e-9)


# -- accepted configs run --------------------------------------------------------------
@st.composite
def runnable_config(draw) -> dict:
    """Valid-looking physical configs over a wide range (the validator has the last word)."""
    f = st.floats
    side = draw(f(20.0, 60.0))
    inside = f(-0.45 * side, 0.45 * side)
    model = draw(st.sampled_from(["neo-hookean", "mooney-rivlin", "gent"]))
    material = {
        "model": model,
        "shear_modulus_kPa": draw(f(10.0, 200.0)),
        "bulk_modulus_kPa": draw(f(1e3, 1e4)),
        "permittivity": draw(f(1e-11, 8e-11)),
    }
    if model == "gent":
        material["gent_jm"] = draw(f(20.0, 300.0))
    if model == "mooney-rivlin":
        material["mooney_rivlin_ratio"] = draw(f(0.0, 0.5))
    directions = st.lists(f(-1.0, 1.0), min_size=2, max_size=2)
    targets = draw(
        st.lists(
            st.fixed_dictionaries(
                {"point_mm": st.lists(inside, min_size=2, max_size=2), "direction": directions}
            ),
            min_size=1,
            max_size=3,
        )
    )
    grid = draw(st.integers(21, 101))
    return {
        "name": "run",
        "membrane": {
            "side_mm": side,
            "thickness_mm": draw(f(0.5, 2.0)),
            "prestretch": draw(f(1.0, 4.0)),
        },
        "material": material,
        "loading": {"voltage_kV": draw(f(0.0, 8.0)), "voltage_steps": draw(st.integers(1, 6))},
        "targets": targets,
        "mesh": {
            "n": 4,
            "cell_type": draw(st.sampled_from(["triangle", "quadrilateral"])),
            "structured": draw(st.booleans()),
            "degree": draw(st.integers(1, 2)),
        },
        "levelset": {"grid": grid, "smoothing_mm": draw(f(0.6, 2.0)) * side / (grid - 1)},
        "design": {
            "intuitive": draw(st.sampled_from(["half-plane", "outside-disk", "full"])),
            "point_mm": draw(st.lists(inside, min_size=2, max_size=2)),
            "normal": draw(directions),
            "radius_mm": draw(f(1.0, 0.4 * side)),
        },
        "optimization": {"area_fraction": draw(f(0.1, 0.9))},
    }


def _tiny_run(raw: dict) -> None:
    """Accepted (else the message is checked and the example dropped): build and solve."""
    from dea_fenicsx.optim.analysis import Problem
    from dea_fenicsx.state import SolverDivergedError

    try:
        cfg = config.from_dict(raw)
    except ConfigError as err:
        assert_good_message(err, raw)
        assume(False)
    from petsc4py import PETSc

    before = PETSc.Options().getAll()
    try:
        gmsh_quads = cfg.cell_type == "quadrilateral" and not cfg.structured
        problem = Problem.build(config.replace(cfg, mesh_n=6 if gmsh_quads else 4))
        info = problem.solve(problem.intuitive())
    except SolverDivergedError as err:
        # a clear failure is a valid outcome (e.g. pull-in); the message says where
        assert "kV" in str(err) and err.voltage_reached <= err.voltage_tried
        return
    except ConfigError as err:
        # a PETSc option PETSc did not use (reported once the solvers are set up)
        said = ("PETSc did not use", "PETSc refused")
        assert any(s in str(err) for s in said), err
        assert_good_message(err, raw)
        return
    finally:  # the state restores the global options database: no config leaks into the next
        assert PETSc.Options().getAll() == before
    assert info.voltage == pytest.approx(cfg.voltage)
    record = problem.record(problem.intuitive(), "intuitive", info, 0.0)
    assert np.isfinite(record["objective_mm"])
    assert np.all(np.isfinite(problem.state.w.x.array))


@settings(max_examples=3, deadline=None, suppress_health_check=list(HealthCheck))
@given(runnable_config())
def test_accepted_physical_configs_build_and_solve(raw):
    _tiny_run(raw)


@settings(max_examples=3, deadline=None, suppress_health_check=list(HealthCheck))
@given(any_config())
def test_accepted_random_configs_build_and_solve(raw):
    _tiny_run(raw)


# -- one example per rule --------------------------------------------------------------
@pytest.mark.parametrize(
    "changes, key, fragment",
    [
        ({"membrane__prestrech": 3}, "membrane.prestrech", "did you mean 'prestretch'"),
        ({"meshh": {"n": 8}}, "meshh", "did you mean 'mesh'"),
        # the sections by their TOML names ([[load_cases.targets]] is load_cases')
        ({"foo": 1}, "foo", "time, solver"),
        ({"foo": 1}, "foo", "load_cases, bodies"),
        ({"membrane__prestretch": 0.9}, "membrane.prestretch", "must lie in [1, 10]"),
        ({"material__shear_modulus_kPa": 0}, "material.shear_modulus_kPa", "must lie in (0"),
        ({"material__permittivity": -4e-11}, "material.permittivity", "must lie in (0"),
        ({"material__bulk_modulus_kPa": float("nan")}, "material.bulk_modulus_kPa", "finite"),
        ({"material__model": "neohookean"}, "material.model", "did you mean 'neo-hookean'"),
        ({"material__gent_jm": 50}, "material.gent_jm", "only used with material.model"),
        (
            {"material__model": "gent", "material__gent_jm": 10},
            "material.gent_jm",
            "must exceed I1 - 3 = 15.01",
        ),
        ({"loading__voltage_kV": -1}, "loading.voltage_kV", "must lie in [0, 100]"),
        ({"loading__voltage_steps": 2.5}, "loading.voltage_steps", "must be an integer"),
        # a boolean as TOML writes it (it read Python's True)
        ({"loading__voltage_steps": True}, "loading.voltage_steps", "= true: must be an integer"),
        ({"optimization__area_fraction": 1.0}, "optimization.area_fraction", "(0, 1)"),
        (
            {"optimization__min_iter": 50, "optimization__max_iter": 10},
            "optimization.min_iter",
            "must not exceed optimization.max_iter (with 'optimization.max_iter' = 10)",
        ),
        (
            {"optimization__penalty_max": 0.5, "optimization__penalty_init": 2.0},
            "optimization.penalty_init",
            "must not exceed optimization.penalty_max (with 'optimization.penalty_max' = 0.5)",
        ),
        ({"optimization__holes_x": 0}, "optimization.holes_x", "must lie in [1, 200]"),
        ({"optimization__holes_x": 150}, "optimization.holes_x", "grid spacing"),
        (
            {"optimization__hole_radius_mm": 5.0, "optimization__holes_x": 8},
            "optimization.hole_radius_mm",
            "merge",
        ),
        ({"mesh__n": 3}, "mesh.n", "must lie in [4, 4096]"),
        ({"levelset__grid": 5}, "levelset.grid", "must lie in [11, 4097]"),
        (
            {"levelset__grid": 21, "levelset__smoothing_mm": 0.5},
            "levelset.smoothing_mm",
            "half a grid spacing",
        ),
        (
            {"mesh__cell_type": "quadrilateral", "mesh__structured": False, "mesh__degree": 2},
            "mesh.degree",
            "must be 1 on gmsh quadrilateral meshes",
        ),
        ({"mesh__cell_type": "quadrilaterl"}, "mesh.cell_type", "did you mean 'quadrilateral'"),
        ({"mesh__diagonal": "crosed"}, "mesh.diagonal", "did you mean 'crossed'"),
        (
            {"mesh__cell_type": "quadrilateral", "mesh__structured": False, "mesh__n": 4},
            "mesh.n",
            "must be >= 6 on gmsh quadrilateral meshes",
        ),
        ({"design__point_mm": [25.0, 0.0]}, "design.point_mm", "inside the membrane"),
        ({"design__normal": [0, 0]}, "design.normal", "non-zero"),
        (
            {"design__intuitive": "outside-disk", "design__radius_mm": 30.0},
            "design.radius_mm",
            "covers the membrane",
        ),
        ({"membrane__thickness_mm": 50.0}, "membrane.thickness_mm", "smaller than"),
        ({"name": "../evil"}, "name", "letters, digits"),
        ({"name": 3}, "name", "must be a string"),
        ({"targets": []}, "targets", "non-empty array"),
        (
            {"targets": [{"point_mm": [20.0, 0.0], "direction": [1, 0]}]},
            "targets[0].point_mm",
            "inside",
        ),
        (
            {"targets": [{"point_mm": [0, 0], "direction": [0.0, 0.0]}]},
            "targets[0].direction",
            "non-zero",
        ),
        (
            {"targets": [{"point_mm": [0, 0], "direction": [1, 0, 0]}]},
            "targets[0].direction",
            "two",
        ),
        (
            {"targets": [{"point_mm": [0, 0], "directon": [1, 0]}]},
            "targets[0].directon",
            "did you mean",
        ),
        ({"targets": [{"point_mm": [0, 0]}]}, "targets[0].direction", "is required"),
        # values: PETSc reads them (a scratch SNES at validation) and refuses bad ones
        (
            {"solver__petsc": {"snes_max_it": "many"}},
            "solver.petsc.snes_max_it",
            "PETSc refused it: Input string many has no integer value",
        ),
        (
            {"solver__petsc": {"snes_rtol": "tiny"}},
            "solver.petsc.snes_rtol",
            "PETSc refused it: Input string tiny has no numeric value",
        ),
        ({"solver__petsc": {"snes_type": "newton"}}, "solver.petsc.snes_type", "'newtonls'"),
        ({"solver__petsc": {"pc_type": "luu"}}, "solver.petsc.pc_type", "did you mean 'lu'"),
        (
            {"solver__petsc": {"ksp_type": "nonsense"}},
            "solver.petsc.ksp_type",
            "Unable to find requested KSP type nonsense; PETSc lists cg",
        ),
        (
            {"solver__petsc": {"npc_snes_type": "newtonls", "npc_snes_linesearch_type": "btt"}},
            "solver.petsc.npc_snes_linesearch_type",
            "did you mean 'bt'",
        ),
        # the state's strategies: typed [solver] keys (their old names in the PETSc table
        # are moved to them and checked like them)
        ({"solver__petsc": {"predictor": "often"}}, "solver.petsc.predictor", "true or false"),
        ({"solver__lag_rtol": 2.0}, "solver.lag_rtol", "must lie in [0, 1]"),
        ({"solver__warm_anderson": -1}, "solver.warm_anderson", "must lie in [0, 100]"),
        ({"solver__warm_atol": 0.0}, "solver.warm_atol", "must lie in (0, 1]"),
        ({"solver__condense": "no"}, "solver.condense", "must be true or false"),
        ({"solver__warm_atoll": 1e-7}, "solver.warm_atoll", "did you mean 'warm_atol'"),
        ({"solver__petsc": {"-snes_rtol": 1e-8}}, "solver.petsc.-snes_rtol", "leading '-'"),
        (
            {"solver__petsc": {"dea_snes_rtol": 1e-8}},
            "solver.petsc.dea_snes_rtol",
            "without the prefix",
        ),
        (
            {"solver__petsc": {"snes_error_if_not_converged": True}},
            "solver.petsc.snes_error_if_not_converged",
            "not supported",
        ),
        ({"solver__prefix": "-x"}, "solver.prefix", "options prefix"),
        ({"solver__petsc": 3}, "solver.petsc", "must be a table"),
    ],
)
def test_each_rule_names_key_value_and_allowed(changes, key, fragment):
    raw = _with(**changes)
    with pytest.raises(ConfigError) as info:
        config.from_dict(raw)
    msg = str(info.value)
    assert f"'{key}'" in msg and fragment in msg, msg
    assert_good_message(info.value, raw)


def test_defaults_and_builtin_cases_are_valid():
    cfg = config.from_dict(copy.deepcopy(BASE))
    assert cfg.material == "neo-hookean" and cfg.voltage == 6e3 and cfg.mesh_n == 40
    for case in config.BUILTIN_CASES:
        assert config.load(case).name == case
    # PETSc options that are known and fine, or unknown to us but not a typo, pass through
    ok = _with(
        solver__petsc={"snes_rtol": "1e-9", "mat_mumps_icntl_14": 80, "snes_qn_type": "lbfgs"}
    )
    assert config.from_dict(ok).petsc_options["mat_mumps_icntl_14"] == 80


def test_units_are_si_and_directions_normalised():
    raw = _with(
        targets=[{"point_mm": [5, 5], "direction": [3, 4]}],
        loading={"voltage_kV": 4},
        material={"shear_modulus_kPa": 45},
    )
    cfg = config.from_dict(raw)
    assert cfg.targets[0].point == (5e-3, 5e-3)
    assert cfg.targets[0].direction == pytest.approx((0.6, 0.8))
    assert cfg.voltage == 4e3 and cfg.constants["mu"] == 45e3
    huge = config.from_dict(_with(targets=[{"point_mm": [0, 0], "direction": [1e308, 1e308]}]))
    assert huge.targets[0].direction == pytest.approx((2**-0.5, 2**-0.5))


def test_replace_rechecks_relations():
    cfg = config.load("case1")
    with pytest.raises(ConfigError, match="levelset.smoothing_mm' = 0.5: must be at least half"):
        config.replace(cfg, grid_n=21)
    with pytest.raises(ConfigError, match="optimization.area_fraction"):
        config.replace(cfg, area_fraction=1.5)
    assert config.replace(cfg, mesh_n=8).mesh_n == 8


@pytest.mark.parametrize(
    "key, field, value",
    [
        ("mesh.n", "mesh_n", 50),
        ("levelset.grid", "grid_n", 101),
        ("optimization.area_fraction", "area_fraction", 0.5),
        ("loading.voltage_kV", "voltage", 5e3),
    ],
)
def test_replace_reads_the_ranges_from_the_schema(monkeypatch, key, field, value):
    """A range narrowed in the schema is the range of ``replace`` too: it is stated once."""
    cfg = config.load("case1")
    section, name = key.split(".")
    typ, default, _, help = config.SCHEMA[section][name]
    monkeypatch.setitem(config.SCHEMA[section], name, (typ, default, (0, 1e-3, True, False), help))
    with pytest.raises(ConfigError, match=rf"'{key}' = .*must lie in \(0, 0.001\]"):
        config.replace(cfg, **{field: value})


def test_load_errors(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml' not found"):
        config.load(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="is a directory"):
        config.load(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[membrane\nside_mm = 40\n')
    with pytest.raises(ConfigError, match="malformed TOML"):
        config.load(bad)
    bad.write_bytes(b'name = "\xff\xfe"\n')
    with pytest.raises(ConfigError, match="cannot be read|malformed"):
        config.load(bad)
    bad.write_text(
        'name = "x"\n[[targets]]\npoint_mm = [0, 0]\ndirection = [1, 0]\n'
        "[loading]\nvoltage_kV = inf\n"
    )
    with pytest.raises(ConfigError, match=r"bad.toml: config key 'loading.voltage_kV' = inf"):
        config.load(bad)


@pytest.mark.parametrize("value", ["lu", "stdout", "1"])
def test_viewer_option_needs_a_viewer_type(value):
    """PETSc refuses ``-ksp_monitor lu`` when the solver is created: the config says so first."""
    raw = {
        "name": "t",
        "targets": [{"point_mm": [1.0, 2.0], "direction": [1.0, 0.0]}],
        "solver": {"petsc": {"ksp_monitor": value}},
    }
    with pytest.raises(config.ConfigError, match="solver.petsc.ksp_monitor.*Unsupported viewer"):
        config.from_dict(raw)


def test_nonlinear_preconditioner_options_are_the_snes_options():
    """``npc_snes_*`` are checked as the SNES options they are (accepted, values checked)."""
    cfg = config.load("case1", overrides={"solver.petsc": {"npc_snes_linesearch_type": "bt"}})
    assert cfg.petsc_options["npc_snes_linesearch_type"] == "bt"


def test_a_dict_override_merges_into_the_files_table():
    # {"optimization": {"max_iter": 5}} replaced case2's whole [optimization]: its area
    # fraction 0.65 fell back silently to the default 0.45
    dotted = config.load("case2", {"optimization.max_iter": 5})
    nested = config.load("case2", {"optimization": {"max_iter": 5}})
    assert nested.area_fraction == dotted.area_fraction == 0.65
    assert nested.optimization == dotted.optimization
    assert nested.optimization["max_iter"] == 5
    # the levels rule sees a nested levels key as it sees a dotted one
    fine = config.load("case1", {"optimization": {"levels": [10, 20]}})
    assert (fine.mesh_n, fine.grid_n) == (20, 41)
    with pytest.raises(ConfigError, match=r"optimization\.max_iter"):
        config.load("case2", {"optimization": {"max_iter": -1}})
