"""Loading and validation of a configuration: TOML to ``Config`` (SI units), the
relations between keys, ``replace`` of validated fields.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from dea_fenicsx.config import bodies as bodies_table
from dea_fenicsx.config import design_checks, electrodes, levels, petsc_files, relations
from dea_fenicsx.config import membrane as membrane_table
from dea_fenicsx.config import timeobjective as time_objective
from dea_fenicsx.config import zonerules as zone_rules
from dea_fenicsx.config.petsc import check_petsc_options, split_strategies
from dea_fenicsx.config.schema import (
    _NAME_RE,
    BUILTIN_CASES,
    MODEL_KEYS,
    SCHEMA,
    STRATEGY_KEYS,
    Config,
    ConfigError,
    IntuitiveDesign,
    _check_value,
    _fail,
    _number,
    _r,
    _section,
    _show,
    _unit,
    _unknown,
    _vector,
    breakdown_si,
    check_key,
    max_voltage_kV,
    tension_si,
)
from dea_fenicsx.config.viscous import parse_material


# -- relations between keys ------------------------------------------------------------
def initial_hole_radius(cfg: Config) -> float:
    """Radius (m) of the initial holes or disks (``optimization.hole_radius_mm``, 0: auto).

    With 0 the radius gives the initial area fraction f, capped below touching.
    """
    return relations.initial_radius_mm(relations.values(cfg)) * 1e-3


def _defaults(section: str) -> dict[str, Any]:
    return {k: v[1] for k, v in SCHEMA[section].items() if v[1] is not None}


def _follow(cfg: Config, given: dict[str, Any]) -> Config:
    """``cfg`` with the defaults that break a relation following the keys the user set
    (``config.relations``; ``given`` empty: every key is the user's). With levels the
    lattice's width is the coarsest level's to hold (``_lattice_of_the_coarsest``,
    ``_check_levels``), not the finest's."""
    skip = relations.LATTICE if len(cfg.optimization.get("levels", [])) > 1 else frozenset()
    moved = relations.resolve(relations.values(cfg), given or None, skip)
    opt = {k.split(".", 1)[1]: x for k, x in moved.items() if k.startswith("optimization.")}
    changes: dict[str, Any] = {"optimization": {**cfg.optimization, **opt}} if opt else {}
    if "levelset.smoothing_mm" in moved:
        changes["smoothing"] = moved["levelset.smoothing_mm"] * 1e-3
    return dataclasses.replace(cfg, **changes) if changes else cfg


def _check_design_voltages(opt: dict[str, Any], fail) -> None:
    """``optimization.voltages_kV``, ``voltage_weights`` (lists) and ``stable_up_to_kV``."""
    kv, weights = opt["voltages_kV"], opt["voltage_weights"]
    top = max_voltage_kV()
    numbers = isinstance(kv, list | tuple) and all(
        _number(v) and math.isfinite(v) and 0.0 < v <= top for v in kv
    )
    if not numbers or len(kv) > 32:
        fail(
            "optimization.voltages_kV",
            kv,
            f"must be an array of at most 32 voltages in (0, {top:g}] kV (empty: "
            "loading.voltage_kV)",
        )
    if len(set(kv)) != len(kv):
        fail("optimization.voltages_kV", kv, "must not repeat a voltage")
    if not isinstance(weights, list | tuple):
        fail("optimization.voltage_weights", weights, "must be an array of numbers >= 0")
    if weights and not kv:
        fail(
            "optimization.voltage_weights",
            weights,
            "must be empty unless optimization.voltages_kV lists the voltages they weigh",
        )
    if weights and len(weights) != len(kv):
        fail(
            "optimization.voltage_weights",
            weights,
            f"must hold one weight per voltage of optimization.voltages_kV ({len(kv)})",
        )
    if not all(_number(w) and math.isfinite(w) and w >= 0.0 for w in weights):
        fail("optimization.voltage_weights", weights, "must be numbers >= 0")
    if weights and sum(weights) == 0.0:
        fail("optimization.voltage_weights", weights, "must not all be 0")


def check(cfg: Config, given: dict[str, Any] | None = None) -> Config:
    """Check the relations between keys of a (possibly modified) configuration.

    Called by ``from_dict`` and ``replace``, so that command line overrides (mesh, grid,
    area fraction, voltage) are held to the same rules as the TOML file.

    Args:
        cfg: The configuration (SI).
        given: Values as the user wrote them, by dotted key, shown in the messages.

    Raises:
        ConfigError: naming the key, its value and what is allowed.
    """
    given = given or {}

    def fail(key: str, value: Any, allowed: str) -> None:
        if key in given or not given:
            _fail(key, given.get(key, value), allowed)
        raise ConfigError(f"config key '{key}' = {_show(value)} (default): {allowed}")

    cfg = levels.apply(cfg, given, fail)
    if cfg.optimization.get("levels") and given:
        # the levels set the mesh and the grid: the defaults that depend on them follow
        given = {**given, "mesh.n": cfg.mesh_n, "levelset.grid": cfg.grid_n}
    _check_ranges(cfg, fail)
    _check_geometry(cfg, fail)
    cfg = _follow(cfg, given)
    if cfg.optimization.get("levels") and given:
        cfg = _lattice_of_the_coarsest(cfg, given, fail)
    for rule in (
        zone_rules.check,
        _check_optimization,
        _check_mesh,
        design_checks.features,
        time_objective.check,
    ):
        rule(cfg, fail)
    cfg = _check_solver(cfg, fail)
    _check_levels(cfg, fail)
    return cfg


def _lattice_of_the_coarsest(cfg: Config, given: dict[str, Any], fail) -> Config:
    """``cfg`` with the initial lattice's defaults (``holes_x``, ``holes_y``) following the
    coarsest level's grid: that level alone starts from the lattice (the finer ones carry
    its design), so the rules on the holes' width are its grid's, and a lattice that level
    cannot hold is refused naming it (the finest level's grid was named)."""
    coarse = levels.level_config(cfg, 0)
    if coarse is cfg:
        return cfg
    at_level = {**given, "mesh.n": coarse.mesh_n, "levelset.grid": coarse.grid_n}
    try:
        followed = _follow(coarse, at_level).optimization
    except ConfigError as err:
        sizes = cfg.optimization["levels"]
        fail(levels.KEY, sizes, f"level {sizes[0]} (grid {coarse.grid_n}): {err}")
    lattice = {k: followed[k] for k in ("holes_x", "holes_y")}
    return dataclasses.replace(cfg, optimization={**cfg.optimization, **lattice})


def _check_levels(cfg: Config, fail) -> None:
    """Every coarser level of ``optimization.levels`` a valid configuration (e.g. the
    initial holes at least one of its grid spacings wide), before anything is computed."""
    sizes = cfg.optimization.get("levels", [])
    for i, n in enumerate(sizes[:-1]):
        try:
            check(levels.level_config(cfg, i))
        except ConfigError as err:
            fail(levels.KEY, sizes, f"level {n} (grid {levels.grid_of(n)}): {err}")


def _check_ranges(cfg: Config, fail) -> None:
    """The fields a ``replace`` changes (command line overrides), held to the schema's rules."""
    for key, value in (
        ("mesh.n", cfg.mesh_n),
        ("levelset.grid", cfg.grid_n),
        ("optimization.area_fraction", cfg.area_fraction),
        ("loading.voltage_kV", _r(cfg.voltage / 1e3)),
    ):
        try:
            check_key(key, value)
        except ConfigError as err:
            fail(key, value, str(err).split(": ", 1)[1])


def _check_targets(cfg: Config, fail) -> None:
    """Every target point inside the membrane: the square's open interior, or strictly
    inside another membrane's outline and off its holes."""
    half = cfg.side / 2
    inside = cfg.membrane.contains([t.point for t in cfg.targets])
    for i, t in enumerate(cfg.targets):
        if cfg.is_default_membrane and max(abs(t.point[0]), abs(t.point[1])) >= half:
            fail(
                f"targets[{i}].point_mm",
                [_r(p * 1e3) for p in t.point],
                f"must lie inside the membrane (-{half * 1e3:g}, {half * 1e3:g})^2 mm, "
                "not on the frame",
            )
        if not cfg.is_default_membrane and not inside[i]:
            fail(
                f"targets[{i}].point_mm",
                [_r(p * 1e3) for p in t.point],
                f"must lie inside the membrane ({membrane_table.describe(cfg.membrane)}), "
                "not on its boundary or in a hole",
            )


def _check_intuitive_in_membrane(cfg: Config, fail) -> None:
    """The intuitive design's point inside a membrane other than today's square."""
    d, m = cfg.intuitive, cfg.membrane
    if d.kind in ("half-plane", "outside-disk") and not m.outline.contains([d.point])[0]:
        fail(
            "design.point_mm",
            [_r(p * 1e3) for p in d.point],
            f"must lie inside the membrane's outline ({membrane_table.describe(m)}), else "
            "the intuitive electrode may be empty or cover everything",
        )


def _check_geometry(cfg: Config, fail) -> None:
    """The targets and the intuitive design inside the membrane (the relations between
    keys, thickness and side among them, are ``config.relations``)."""
    half = cfg.side / 2
    _check_targets(cfg, fail)
    bodies_table.check_placed(cfg, fail)
    bodies_table.check_targets(cfg.targets, cfg.bodies, fail)
    if not cfg.is_default_membrane:
        _check_intuitive_in_membrane(cfg, fail)
        return
    d = cfg.intuitive
    if d.kind == "half-plane" and max(abs(d.point[0]), abs(d.point[1])) >= half:
        fail(
            "design.point_mm",
            [_r(p * 1e3) for p in d.point],
            f"must lie inside the membrane (-{half * 1e3:g}, {half * 1e3:g})^2 mm, else the "
            "intuitive half-plane electrode is empty or covers everything",
        )
    if d.kind == "outside-disk":
        if max(abs(d.point[0]), abs(d.point[1])) > half:
            fail(
                "design.point_mm",
                [_r(p * 1e3) for p in d.point],
                f"the disk centre must lie in the membrane [-{half * 1e3:g}, {half * 1e3:g}]^2 mm",
            )


def _check_optimization(cfg: Config, fail) -> None:
    """The design voltages and their weights."""
    _check_design_voltages({**_defaults("optimization"), **cfg.optimization}, fail)


def _check_mesh(cfg: Config, fail) -> None:
    """Meshes DOLFINx 0.5 cannot build, the name, the backend."""
    if cfg.cell_type == "quadrilateral" and not cfg.structured and cfg.mesh_n < 6:
        # found by the property test: a valid, convex gmsh quadrilateral mesh at n = 4 (with
        # three targets embedded) that DOLFINx 0.5's create_mesh refuses ("Data size mismatch
        # between local and global adjacency lists")
        fail(
            "mesh.n",
            cfg.mesh_n,
            "must be >= 6 on gmsh quadrilateral meshes (mesh.structured = false): DOLFINx 0.5 "
            "cannot build some coarser ones",
        )
    if cfg.degree > 1 and cfg.cell_type == "quadrilateral" and not cfg.structured:
        fail(
            "mesh.degree",
            cfg.degree,
            "must be 1 on gmsh quadrilateral meshes (mesh.structured = false)",
        )
    if not _NAME_RE.match(cfg.name):
        fail(
            "name",
            cfg.name,
            "must be 1-100 letters, digits, '.', '_', '+' or '-' (it names the run folder)",
        )
    backends = SCHEMA["solver"]["backend"][2]
    if cfg.backend not in backends:  # from_dict checked it; replace() may not have
        fail("solver.backend", cfg.backend, f"must be one of {list(backends)}")


def _check_solver(cfg: Config, fail) -> Config:
    """The [solver] strategies (typed keys; their old names in ``solver.petsc`` moved to
    them, with a warning) and the PETSc options (``config.petsc``)."""
    petsc, moved = split_strategies(cfg.petsc_options)
    strategies = {**cfg.strategies, **moved}
    for key, value in strategies.items():
        if key not in STRATEGY_KEYS:
            _unknown(f"solver.{key}", value, "in [solver]", SCHEMA["solver"])
        typ, _, rule, help = SCHEMA["solver"][key]
        try:
            _check_value(f"solver.{key}", value, typ, rule, help)
        except ConfigError as err:
            fail(f"solver.{key}", value, str(err).split(": ", 1)[1])
    check_petsc_options(cfg.petsc_prefix, petsc)
    if moved or strategies != cfg.strategies:
        cfg = dataclasses.replace(cfg, petsc_options=petsc, strategies=strategies)
    return cfg


def from_dict(raw: dict[str, Any], base: Path | None = None) -> Config:
    """Validate a raw (TOML) dictionary and convert it to SI.

    Args:
        raw: The TOML tables.
        base: Folder of the config file, for relative paths in it (None: the working
            directory).

    Raises:
        ConfigError: naming the offending key, its value and what is allowed.
    """
    if not isinstance(raw, dict):
        raise ConfigError(f"config must be a TOML table, not {_show(raw)}")
    sec = _sections(raw)
    top, mem, mat, load, mesh, ls, des, opt, sol, brk, ten, tim = (sec[k] for k in _SECTIONS)
    given_membrane = raw.get("membrane", {})
    membrane = membrane_table.parse(mem, given_membrane, base)
    design_zones = membrane_table.parse_zones(des, membrane)
    side = membrane_table.extent(membrane)
    targets, intuitive, area_fraction, voltage, multi = _electrodes(raw, sec, side / 2)
    if not isinstance(sol["petsc"], dict):
        _fail("solver.petsc", sol["petsc"], "must be a table of PETSc options")
    # a config file may be someone else's: the files it names stay in the run folder
    petsc_files.check_config(sol["petsc"])
    model, constants, branches = parse_material(mat, raw.get("material", {}), _constants(mat))
    bodies = bodies_table.parse(raw.get("bodies"), membrane, constants["mu"])
    targets = bodies_table.resolve_targets(targets, bodies)
    if bodies and branches:
        _fail("bodies", raw["bodies"], "are not supported with a viscoelastic material yet")
    cfg = Config(
        name=top["name"],
        side=side,
        thickness=mem["thickness_mm"] * 1e-3,
        prestretch=membrane.prestretch[0],
        membrane=membrane,
        zones=design_zones,
        material=model,
        constants=constants,
        permittivity=mat["permittivity"],
        voltage=voltage,
        voltage_steps=load["voltage_steps"],
        prestretch_steps=load["prestretch_steps"],
        max_halvings=load["max_halvings"],
        targets=tuple(targets),
        mesh_n=mesh["n"],
        cell_type=mesh["cell_type"],
        structured=mesh["structured"],
        degree=mesh["degree"],
        diagonal=mesh["diagonal"],
        grid_n=ls["grid"],
        smoothing=ls["smoothing_mm"] * 1e-3,
        intuitive=intuitive,
        area_fraction=area_fraction,
        optimization=opt,
        petsc_prefix=sol["prefix"],
        petsc_options=dict(sol["petsc"]),
        backend=sol["backend"],
        strategies={k: sol[k] for k in STRATEGY_KEYS},
        breakdown=breakdown_si(brk),
        tension=tension_si(ten),
        min_gap=des["min_gap_mm"] * 1e-3,
        min_feature=des["min_feature_mm"] * 1e-3,
        min_area=des["min_area_mm2"] * 1e-6,
        feature_configuration=des["feature_configuration"],
        feature_continuation=des["feature_continuation"],
        wiring=des["wiring"],
        terminals=membrane_table.terminals(des["terminals"], membrane),
        branches=branches,
        bodies=bodies,
        time=time_objective.parse(tim, raw.get("time", {}), base, len(targets)),
        **multi,
    )
    single_targets = None if "electrodes" in raw else raw.get("targets")  # electrodes.parse
    return check(cfg, _given(raw, single_targets, top["name"]))


#: The schema's sections of single keys, in ``from_dict``'s order.
_SECTIONS = (
    "",
    "membrane",
    "material",
    "loading",
    "mesh",
    "levelset",
    "design",
    "optimization",
    "solver",
    "breakdown",
    "tension",
    "time",
)


def _electrodes(raw: dict[str, Any], sec: dict[str, dict[str, Any]], half: float) -> tuple:
    """The targets, the intuitive design, the area fraction, the voltage (SI) and, with
    several electrodes, ``Config``'s ``electrodes`` and ``load_cases`` (else ``{}``).

    The section ``optimization`` loses its ``area_fraction`` (a ``Config`` field)."""
    des, opt = sec["design"], sec["optimization"]
    several = electrodes.parse(raw, half)
    if several is None:
        targets = electrodes.parse_targets(raw.get("targets"), "targets", None)
    else:
        elecs, cases, targets = several
    dpoint = _vector("design.point_mm", des["point_mm"])
    dnormal = _unit(_vector("design.normal", des["normal"], nonzero=True))
    intuitive = IntuitiveDesign(
        kind=des["intuitive"],
        point=(dpoint[0] * 1e-3, dpoint[1] * 1e-3),
        normal=dnormal,
        radius=des["radius_mm"] * 1e-3,
    )
    area_fraction = opt.pop("area_fraction")
    voltage = sec["loading"]["voltage_kV"] * 1e3
    multi = {}
    if several is not None and len(elecs) == len(cases) == 1:
        # one electrode in one load case: the single-electrode configuration itself
        area_fraction, intuitive = elecs[0].area_fraction, elecs[0].intuitive
        voltage = cases[0].voltages[0]
    elif several is not None:
        # the single-electrode fields the rest of the code reads: the total painted
        # fraction, the first electrode's intuitive design, the largest voltage
        area_fraction = sum(e.area_fraction for e in elecs)
        intuitive = elecs[0].intuitive
        voltage = max(e.voltage for e in elecs)
        multi = {"electrodes": elecs, "load_cases": cases}
    return targets, intuitive, area_fraction, voltage, multi


def _sections(raw: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Every section of the schema checked key by key (defaults filled in), with the
    relations between sections that ``Config`` no longer shows."""
    sec = {name: _section(raw, name) for name in _SECTIONS}
    if sec["breakdown"]["constraint"] and sec["tension"]["constraint"]:
        _fail(
            "tension.constraint",
            True,
            "is not supported together with breakdown.constraint = true (one state "
            "constraint at a time)",
        )
    top, mat = sec[""], sec["material"]
    if not isinstance(top["name"], str) or not _NAME_RE.match(top["name"]):
        _fail("name", top["name"], "must be 1-100 letters, digits, '.', '_', '+' or '-'")
    for key, model in MODEL_KEYS.items():
        if key in raw.get("material", {}) and mat["model"] != model:
            _fail(
                f"material.{key}",
                raw["material"][key],
                f"is only used with material.model = '{model}', not '{mat['model']}'",
            )
    return sec


def _constants(mat: dict[str, Any]) -> dict[str, float]:
    """The material constants in SI (Pa) of the ``[material]`` section."""
    constants = {
        "mu": mat["shear_modulus_kPa"] * 1e3,
        "kappa": mat["bulk_modulus_kPa"] * 1e3,
    }
    if mat["model"] == "gent":
        constants["jm"] = mat["gent_jm"]
    if mat["model"] == "mooney-rivlin":
        constants["mr_ratio"] = mat["mooney_rivlin_ratio"]
    return constants


def _given(raw: dict[str, Any], raw_targets: list | None, name: str) -> dict[str, Any]:
    """The values as the user wrote them, by dotted key (``check``'s messages show them);
    ``raw_targets``: the single electrode's ``[[targets]]``."""
    given: dict[str, Any] = {}
    for section in SCHEMA:
        if section and isinstance(raw.get(section), dict):
            given.update({f"{section}.{k}": v for k, v in raw[section].items()})
    if raw_targets is not None:
        given.update(
            {f"targets[{i}].{k}": v for i, t in enumerate(raw_targets) for k, v in t.items()}
        )
    given["name"] = name
    return given


def _dotted(overrides: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """The overrides by dotted keys: a table given as a dict is merged key by key into the
    file's (``{"optimization": {"max_iter": 5}}`` is ``{"optimization.max_iter": 5}``), as
    its keys would be in TOML; replacing the whole table silently reset the file's other
    keys of it to their defaults (case2's area fraction 0.65 to 0.45). An empty dict still
    replaces the table, and arrays (``"targets"``) replace the file's."""
    dotted: dict[str, Any] = {}
    for key, value in overrides.items():
        if isinstance(value, dict) and value:
            dotted.update(_dotted(value, f"{prefix}{key}."))
        else:
            dotted[f"{prefix}{key}"] = value
    return dotted


def load(case_or_path: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    """Load a built-in case (``schema.BUILTIN_CASES``) or a TOML file.

    Args:
        case_or_path: Built-in case name or TOML path.
        overrides: Values that replace the file's, by their TOML keys in people's units
            (``{"mesh.n": 30, "loading.voltage_kV": 5, "optimization.max_iter": 50}``;
            ``"targets"`` replaces the list of targets; a dict merges into the table it
            names, ``{"optimization": {"max_iter": 50}}``), validated like the file.

    Raises:
        ConfigError: for a missing or unreadable file, malformed TOML or a bad value.
    """
    name = str(case_or_path)
    if name in BUILTIN_CASES:
        text = resources.files("dea_fenicsx.cases").joinpath(f"{name}.toml").read_text()
        source = f"built-in case {name}"
    else:
        path = Path(name)
        if not path.is_file():
            what = "is a directory, not a file" if path.is_dir() else "not found"
            raise ConfigError(
                f"config file '{name}' {what} (give {', '.join(BUILTIN_CASES)} or a TOML path)"
            )
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise ConfigError(f"config file '{name}' cannot be read: {err}") from err
        source = str(path)
    base = None if name in BUILTIN_CASES else Path(name).parent
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: malformed TOML: {err}") from err
    overrides = _dotted(overrides or {})
    if levels.KEY in overrides and not {"mesh.n", "levelset.grid"} & set(overrides):
        # levels given over a file set its mesh and grid, as an overridden mesh.n would
        for section, key in (("mesh", "n"), ("levelset", "grid")):
            if isinstance(raw.get(section), dict):
                raw[section].pop(key, None)
    for key, value in overrides.items():
        *sections, name = str(key).split(".")
        table = raw
        for section in sections:
            table = table.setdefault(section, {})
            if not isinstance(table, dict):
                raise ConfigError(f"override '{key}': '{section}' is not a table")
        table[name] = value
    if overrides:
        source += f" with overrides {sorted(overrides)}"
    try:
        return from_dict(raw, base)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


def replace(cfg: Config, **changes: Any) -> Config:
    """A copy of ``cfg`` with some fields changed (SI values), checked again (``check``).

    Today's square follows a changed ``side`` or ``prestretch`` (its description is rebuilt
    from them); another membrane is kept unless ``membrane`` is given.
    """
    resized = {"side", "prestretch"} & set(changes)
    if resized and "membrane" not in changes and cfg.is_default_membrane:
        changes["membrane"] = None
    return check(dataclasses.replace(cfg, **changes))
