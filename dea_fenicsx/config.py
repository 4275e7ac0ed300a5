"""Run configuration: TOML schema, units and validation with clear messages.

People type millimetres, kilopascals and kilovolts; everything returned here is SI.
Every key is checked (type, range, relations) before a mesh is built, and an unknown key
is rejected with a did-you-mean.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from dea_fenicsx.forms import MATERIALS

BUILTIN_CASES = ("case1", "case2", "case3")


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of range."""


@dataclass(frozen=True)
class Target:
    """A target point (m, reference configuration) and its unit target direction."""

    point: tuple[float, float]
    direction: tuple[float, float]


@dataclass(frozen=True)
class IntuitiveDesign:
    """The case's intuitive electrode, see ``cases.intuitive_levelset``."""

    kind: str  # "half-plane" | "outside-disk" | "full"
    point: tuple[float, float] = (0.0, 0.0)  # m
    normal: tuple[float, float] = (1.0, 0.0)  # electrode where (X - point) . normal < 0
    radius: float = 0.01  # m


@dataclass(frozen=True)
class Config:
    """A validated run configuration, in SI units."""

    name: str
    side: float
    thickness: float
    prestretch: float
    material: str
    constants: dict[str, float]
    permittivity: float
    voltage: float
    voltage_steps: int
    prestretch_steps: int
    max_halvings: int
    targets: tuple[Target, ...]
    mesh_n: int
    cell_type: str
    structured: bool
    degree: int
    grid_n: int
    smoothing: float
    intuitive: IntuitiveDesign
    area_fraction: float
    optimization: dict[str, Any] = field(default_factory=dict)
    petsc_prefix: str = "dea_"
    petsc_options: dict[str, Any] = field(default_factory=dict)

    @property
    def half(self) -> float:
        """Half side of the square membrane (m)."""
        return self.side / 2


def _range(lo, hi, lo_open=False, hi_open=False):
    return (lo, hi, lo_open, hi_open)


# Schema: section -> key -> (type, default, check, help). ``None`` default means required.
SCHEMA: dict[str, dict[str, tuple]] = {
    "": {"name": (str, None, None, "case name")},
    "membrane": {
        "side_mm": (float, 40.0, _range(1.0, 1e4), "side of the square membrane (mm)"),
        "thickness_mm": (float, 1.0, _range(1e-3, 100.0), "reference thickness H (mm)"),
        "prestretch": (float, 3.0, _range(1.0, 10.0), "equibiaxial prestretch lambda_p (>= 1)"),
    },
    "material": {
        "model": (str, "neo-hookean", tuple(MATERIALS), "strain energy model"),
        "shear_modulus_kPa": (float, 45.0, _range(0.0, 1e7, lo_open=True), "mu (kPa)"),
        "bulk_modulus_kPa": (float, 2350.0, _range(0.0, 1e9, lo_open=True), "kappa (kPa)"),
        "permittivity": (float, 4.0e-11, _range(0.0, 1e-6, lo_open=True), "epsilon (F/m)"),
        "gent_jm": (float, 100.0, _range(0.0, 1e6, lo_open=True), "Gent locking Jm"),
        "mooney_rivlin_ratio": (float, 0.2, _range(0.0, 1.0, hi_open=True), "mu2 / mu"),
    },
    "loading": {
        "voltage_kV": (float, 6.0, _range(0.0, 100.0), "applied voltage (kV)"),
        "voltage_steps": (int, 4, _range(1, 1000), "voltage continuation steps"),
        "prestretch_steps": (int, 2, _range(1, 1000), "prestretch continuation steps"),
        "max_halvings": (int, 8, _range(0, 40), "step halvings before giving up"),
    },
    "targets": {
        "point_mm": (list, None, None, "target point (mm), inside the membrane"),
        "direction": (list, None, None, "target direction (non-zero 2-vector)"),
    },
    "mesh": {
        "n": (int, 40, _range(4, 4096), "elements per side"),
        "cell_type": (str, "triangle", ("triangle", "quadrilateral"), "cell type"),
        "structured": (bool, True, None, "structured mesh (else gmsh)"),
        "degree": (int, 1, _range(1, 3), "polynomial degree of u"),
    },
    "levelset": {
        "grid": (int, 81, _range(11, 4097), "grid nodes per side"),
        "smoothing_mm": (float, 0.5, _range(0.0, 10.0, lo_open=True), "Heaviside half width (mm)"),
    },
    "design": {
        "intuitive": (str, "half-plane", ("half-plane", "outside-disk", "full"), "intuitive kind"),
        "point_mm": (list, [0.0, 0.0], None, "half-plane point (mm)"),
        "normal": (list, [1.0, 0.0], None, "half-plane normal; electrode behind it"),
        "radius_mm": (float, 10.0, _range(0.0, 1e4, lo_open=True), "disk radius (mm)"),
    },
    "optimization": {
        "area_fraction": (float, 0.45, _range(0.0, 1.0, True, True), "area fraction f"),
        "max_iter": (int, 1000, _range(0, 100000), "maximum iterations"),
        "min_iter": (int, 150, _range(0, 100000), "iterations before the stop test"),
        "rel_tol": (float, 1e-3, _range(0.0, 1.0, lo_open=True), "relative change of J to stop"),
        "cfl": (float, 0.5, _range(0.0, 1.0, lo_open=True), "CFL number of the HJ update"),
        "substeps": (int, 5, _range(1, 1000), "HJ sub-steps per iteration"),
        "step_mm": (float, 0.5, _range(0.0, 10.0, lo_open=True), "max boundary move per iter (mm)"),
        "reinit_every": (int, 5, _range(1, 100000), "reinitialise every k iterations"),
        "lagrange_init": (float, 0.0, _range(-1e9, 1e9), "initial Lagrange multiplier"),
        "penalty_init": (float, 1.0, _range(0.0, 1e12), "initial penalty xi"),
        "penalty_growth": (float, 1.05, _range(1.0, 10.0), "penalty growth gamma (>= 1)"),
        "penalty_max": (float, 100.0, _range(0.0, 1e12), "cap of the penalty xi"),
        "holes_x": (int, 6, _range(0, 200), "initial holes per row"),
        "holes_y": (int, 6, _range(0, 200), "initial holes per column"),
        "initial": (str, "holes", ("holes", "circles"), "initial design: holes or disks"),
        "hole_radius_mm": (float, 0.0, _range(0.0, 1e3), "initial radius (mm); 0: area = f"),
        "max_rejections": (int, 8, _range(0, 1000), "rejected steps before stopping"),
        "reject_tol": (float, 0.05, _range(0.0, 10.0), "allowed relative rise of the Lagrangian"),
    },
    "solver": {
        "prefix": (str, "dea_", None, "PETSc options prefix"),
        "petsc": (dict, {}, None, "PETSc options (without prefix)"),
    },
}


def _fail(key: str, value: Any, allowed: str) -> None:
    raise ConfigError(f"config key '{key}' = {value!r}: {allowed}")


def _suggest(name: str, known) -> str:
    close = difflib.get_close_matches(name, list(known), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _check_value(key: str, value: Any, typ, check) -> Any:
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            _fail(key, value, "must be a number")
        value = float(value)
        if not math.isfinite(value):
            _fail(key, value, "must be finite")
    elif typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(key, value, "must be an integer")
    elif typ is bool:
        if not isinstance(value, bool):
            _fail(key, value, "must be true or false")
    elif not isinstance(value, typ):
        _fail(key, value, f"must be a {typ.__name__}")
    if isinstance(check, tuple) and check and isinstance(check[0], str):
        if value not in check:
            _fail(key, value, f"must be one of {list(check)}{_suggest(str(value), check)}")
    elif isinstance(check, tuple):
        lo, hi, lo_open, hi_open = check
        bad = value < lo or value > hi or (lo_open and value == lo) or (hi_open and value == hi)
        if bad:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            _fail(key, value, f"must lie in {left}{lo:g}, {hi:g}{right}")
    return value


def _section(raw: dict, section: str) -> dict[str, Any]:
    schema = SCHEMA[section]
    data = raw if section == "" else raw.get(section, {})
    where = section + "." if section else ""
    if not isinstance(data, dict):
        _fail(section, data, "must be a table")
    out = {}
    for key, value in data.items():
        if section == "" and key in SCHEMA:
            continue
        if key not in schema:
            known = schema if section else list(schema) + list(SCHEMA)
            raise ConfigError(f"unknown config key '{where}{key}'{_suggest(key, known)}")
        typ, _, check, _ = schema[key]
        out[key] = _check_value(where + key, value, typ, check)
    for key, (_, default, _, _) in schema.items():
        if key not in out:
            if default is None:
                raise ConfigError(f"config key '{where}{key}' is required")
            out[key] = default
    return out


def _vector(key: str, value: Any, nonzero: bool = False) -> tuple[float, float]:
    ok = isinstance(value, list | tuple) and len(value) == 2
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not ok or not all(math.isfinite(v) for v in value):
        _fail(key, value, "must be a list of two finite numbers")
    if nonzero and math.hypot(*value) == 0.0:
        _fail(key, value, "must be a non-zero vector")
    return float(value[0]), float(value[1])


def _unit(v: tuple[float, float]) -> tuple[float, float]:
    n = math.hypot(*v)
    return v[0] / n, v[1] / n


def from_dict(raw: dict[str, Any]) -> Config:
    """Validate a raw (TOML) dictionary and convert it to SI.

    Raises:
        ConfigError: naming the offending key, its value and what is allowed.
    """
    if not isinstance(raw, dict):
        raise ConfigError("config must be a TOML table")
    top = _section(raw, "")
    mem = _section(raw, "membrane")
    mat = _section(raw, "material")
    load = _section(raw, "loading")
    mesh = _section(raw, "mesh")
    ls = _section(raw, "levelset")
    des = _section(raw, "design")
    opt = _section(raw, "optimization")
    sol = _section(raw, "solver")
    half = mem["side_mm"] / 2

    raw_targets = raw.get("targets")
    if not isinstance(raw_targets, list) or not raw_targets:
        raise ConfigError("config key 'targets' must be a non-empty array of tables [[targets]]")
    targets = []
    for i, t in enumerate(raw_targets):
        if not isinstance(t, dict):
            _fail(f"targets[{i}]", t, "must be a table with point_mm and direction")
        for key in t:
            if key not in SCHEMA["targets"]:
                known = SCHEMA["targets"]
                raise ConfigError(f"unknown config key 'targets[{i}].{key}'{_suggest(key, known)}")
        for key in SCHEMA["targets"]:
            if key not in t:
                raise ConfigError(f"config key 'targets[{i}].{key}' is required")
        p = _vector(f"targets[{i}].point_mm", t["point_mm"])
        if max(abs(p[0]), abs(p[1])) >= half:
            inside = f"must lie inside (-{half:g}, {half:g})^2 mm"
            _fail(f"targets[{i}].point_mm", t["point_mm"], inside)
        d = _unit(_vector(f"targets[{i}].direction", t["direction"], nonzero=True))
        targets.append(Target(point=(p[0] * 1e-3, p[1] * 1e-3), direction=d))

    dpoint = _vector("design.point_mm", des["point_mm"])
    dnormal = _unit(_vector("design.normal", des["normal"], nonzero=True))
    intuitive = IntuitiveDesign(
        kind=des["intuitive"],
        point=(dpoint[0] * 1e-3, dpoint[1] * 1e-3),
        normal=dnormal,
        radius=des["radius_mm"] * 1e-3,
    )
    if opt["min_iter"] > opt["max_iter"]:
        _fail("optimization.min_iter", opt["min_iter"], "must not exceed optimization.max_iter")
    grid_h = mem["side_mm"] / (ls["grid"] - 1)
    if ls["smoothing_mm"] < 0.5 * grid_h:
        _fail(
            "levelset.smoothing_mm",
            ls["smoothing_mm"],
            f"must be at least half a grid spacing ({0.5 * grid_h:g} mm) to resolve the interface",
        )
    if mesh["degree"] > 1 and mesh["cell_type"] == "quadrilateral" and not mesh["structured"]:
        _fail("mesh.degree", mesh["degree"], "gmsh quadrilateral meshes support degree 1 only")
    for key, value in sol["petsc"].items():
        if not isinstance(value, str | int | float | bool):
            _fail(f"solver.petsc.{key}", value, "must be a string, number or boolean")

    constants = {
        "mu": mat["shear_modulus_kPa"] * 1e3,
        "kappa": mat["bulk_modulus_kPa"] * 1e3,
    }
    if mat["model"] == "gent":
        constants["jm"] = mat["gent_jm"]
    if mat["model"] == "mooney-rivlin":
        constants["mr_ratio"] = mat["mooney_rivlin_ratio"]
    area_fraction = opt.pop("area_fraction")
    return Config(
        name=top["name"],
        side=mem["side_mm"] * 1e-3,
        thickness=mem["thickness_mm"] * 1e-3,
        prestretch=mem["prestretch"],
        material=mat["model"],
        constants=constants,
        permittivity=mat["permittivity"],
        voltage=load["voltage_kV"] * 1e3,
        voltage_steps=load["voltage_steps"],
        prestretch_steps=load["prestretch_steps"],
        max_halvings=load["max_halvings"],
        targets=tuple(targets),
        mesh_n=mesh["n"],
        cell_type=mesh["cell_type"],
        structured=mesh["structured"],
        degree=mesh["degree"],
        grid_n=ls["grid"],
        smoothing=ls["smoothing_mm"] * 1e-3,
        intuitive=intuitive,
        area_fraction=area_fraction,
        optimization=opt,
        petsc_prefix=sol["prefix"],
        petsc_options=dict(sol["petsc"]),
    )


def load(case_or_path: str | Path) -> Config:
    """Load a built-in case (``case1``, ``case2``, ``case3``) or a TOML file."""
    name = str(case_or_path)
    if name in BUILTIN_CASES:
        text = resources.files("dea_fenicsx.cases").joinpath(f"{name}.toml").read_text()
        source = f"built-in case {name}"
    else:
        path = Path(name)
        if not path.is_file():
            raise ConfigError(
                f"config file '{name}' not found (give case1, case2, case3 or a TOML path)"
            )
        text = path.read_text()
        source = str(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: malformed TOML: {err}") from err
    return from_dict(raw)


def replace(cfg: Config, **changes: Any) -> Config:
    """A copy of ``cfg`` with some fields changed (SI values)."""
    return dataclasses.replace(cfg, **changes)
