"""The configuration's schema: the ``Config`` record, the table of every TOML key
(``config.keys``: type, default in the user's unit, range, help) and the checks of single
values with their messages (did-you-mean for unknown keys).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import dataclass, field
from typing import Any

from dea_fenicsx.config.keys import SCHEMA, Stretch
from dea_fenicsx.geometry import Body, Membrane, square

BUILTIN_CASES = ("case1", "case2", "case3", "positioner", "circle", "pure-shear", "plate")


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of range."""


@dataclass(frozen=True)
class Target:
    """A target point (m, reference configuration) and its unit target direction.

    With ``body`` (a body's name) the target is that body's mean displacement along
    ``direction`` (``point``: the body's centroid, where pictures draw it) or, with
    ``rotation``, its mean anticlockwise rotation (``direction`` (1, 0): the rotation is
    the first component of the target's displacement, ``state.targets``).
    """

    point: tuple[float, float]
    direction: tuple[float, float]
    body: str = ""
    rotation: bool = False


@dataclass(frozen=True)
class IntuitiveDesign:
    """The case's intuitive electrode, see ``cases.intuitive_levelset``."""

    kind: str  # "half-plane" | "outside-disk" | "full"
    point: tuple[float, float] = (0.0, 0.0)  # m
    normal: tuple[float, float] = (1.0, 0.0)  # electrode where (X - point) . normal < 0
    radius: float = 0.01  # m


@dataclass(frozen=True)
class Electrode:
    """One independently driven electrode (``[[electrodes]]``), SI units."""

    name: str
    voltage: float  # V, its voltage when a command solves "the" design (solve, sweep)
    area_fraction: float
    intuitive: IntuitiveDesign


@dataclass(frozen=True)
class LoadCase:
    """One load case (``[[load_cases]]``): a voltage per electrode (V, in the order of
    ``Config.electrodes``), its weight in the objective and the indices of its targets in
    ``Config.targets``."""

    name: str
    voltages: tuple[float, ...]
    weight: float
    targets: tuple[int, ...]


@dataclass(frozen=True)
class Config:
    """A validated run configuration, in SI units."""

    name: str
    side: float
    thickness: float
    prestretch: float  # lambda_p (equibiaxial); lambda_x of ``stretches`` otherwise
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
    diagonal: str
    grid_n: int
    smoothing: float
    intuitive: IntuitiveDesign
    area_fraction: float
    optimization: dict[str, Any] = field(default_factory=dict)
    petsc_prefix: str = "dea_"
    petsc_options: dict[str, Any] = field(default_factory=dict)
    backend: str = "auto"  # solver.backend (dea_fenicsx.linalg.backend)
    # the state solver's strategies, the [solver] keys of ``STRATEGY_KEYS``
    strategies: dict[str, Any] = field(
        default_factory=lambda: {k: SCHEMA["solver"][k][1] for k in STRATEGY_KEYS}
    )
    # [breakdown] in SI: field (V/m), exponent, safety (``dea_fenicsx.state.margins``)
    breakdown: dict[str, float] = field(
        default_factory=lambda: breakdown_si({k: v[1] for k, v in SCHEMA["breakdown"].items()})
    )
    # [tension] in SI: min_stress (Pa), constraint, aggregation (``state.margins``)
    tension: dict[str, Any] = field(
        default_factory=lambda: tension_si({k: v[1] for k, v in SCHEMA["tension"].items()})
    )
    # several electrodes (``config.electrodes``): empty for the single electrode of
    # ``intuitive`` and ``area_fraction``; then ``targets`` holds every load case's targets
    electrodes: tuple[Electrode, ...] = ()
    load_cases: tuple[LoadCase, ...] = ()
    min_gap: float = 1e-3  # m, between electrodes in the prestretched configuration
    # the fabricable design ([design]): the smallest width (m) and island or hole (m^2) in
    # ``feature_configuration``, held in the loop and checked on the mask (0: off), every
    # island wired at ``terminals`` (tables {"side": name} or {"box": (xmin, ymin, xmax,
    # ymax)} in m; empty: the clamped frame) when ``wiring``
    min_feature: float = 1e-3
    min_area: float = 10e-6
    feature_configuration: str = "prestretched"
    feature_continuation: float = 1.0  # the first phase's min_feature factor (1: none)
    wiring: bool = True
    terminals: tuple = ()
    # the non-equilibrium branches of a viscoelastic material (``forms.Branch``); empty:
    # hyperelastic
    branches: tuple = ()
    # the objective over the time response (``config.timeobjective``); None: equilibrium
    time: Any = None

    # the membrane's description (``dea_fenicsx.geometry``); None: the square of ``side``
    # clamped on its whole outline with the equibiaxial ``prestretch`` (today's membrane),
    # filled in by ``__post_init__``
    membrane: Membrane | None = None
    # the bodies glued to the membrane (``geometry.Body``, ``[[bodies]]``)
    bodies: tuple[Body, ...] = ()
    # the electrode's keep-out and keep-in zones (``geometry.zones.Zone``); empty: none
    zones: tuple = ()

    def __post_init__(self) -> None:
        if self.membrane is None:
            object.__setattr__(self, "membrane", square(self.side, prestretch=self.prestretch))

    @property
    def is_default_membrane(self) -> bool:
        """Whether the membrane is today's square of ``side`` and ``prestretch`` (clamped on
        its whole outline, equibiaxial): its run folders and checkpoints keep their layout."""
        return self.membrane == square(self.side, prestretch=self.prestretch)

    @property
    def homogeneous_prestretch(self) -> bool:
        """Whether the solved prestretch is the frame's ``diag(lambda_x, lambda_y) X``: every
        boundary part clamped and nothing glued (the homogeneous stretch then meets every
        boundary condition and equilibrium, and degree 1 holds it exactly)."""
        return all(p.clamped for p in self.membrane.parts) and not self.bodies

    def as_dict(self) -> dict:
        """The fields as plain data (``config.json``, checkpoint fingerprints); today's
        square is left out (its ``side`` and ``prestretch`` describe it), and so are empty
        ``zones``, so that run folders and checkpoints of the square keep their layout."""
        data = dataclasses.asdict(self)
        if self.is_default_membrane:
            del data["membrane"]
        # without bodies the layout of before them (no key, point targets as they were)
        if not self.bodies:
            del data["bodies"]
        for t in data["targets"]:
            if not t["body"]:
                del t["body"], t["rotation"]
        if not self.zones:  # the layout of a run without zones unchanged
            del data["zones"]
        return data

    @property
    def is_default_square(self) -> bool:
        """Today's square with nothing glued to it: its own mesh and grid builders."""
        return self.is_default_membrane and not self.bodies

    @property
    def stretches(self) -> tuple[float, float]:
        """The frame's prestretch ``(lambda_x, lambda_y)``: ``x = diag(lambda_x, lambda_y) X``
        on the clamped parts."""
        return self.membrane.prestretch

    @property
    def half(self) -> float:
        """Half side of the square membrane (m)."""
        return self.side / 2

    @property
    def gap_stretch(self) -> float:
        """The smallest stretch a gap between electrodes can have on the prestretched
        membrane: the framed membrane's prestretch is the homogeneous ``x = diag(lambda_x,
        lambda_y) X``, whose smaller stretch bounds how much a reference gap opens. A glued
        body barely stretches, and the membrane along its edge stretches as little along
        the edge (the plate case's mask gap was 0.81 mm of 1 mm there with the frame's
        bound): with bodies the bound is 1."""
        lowest = min(self.stretches)
        return min(lowest, 1.0) if self.bodies else lowest

    @property
    def reference_gap(self) -> float:
        """``min_gap`` in the reference configuration of the design grid (m), opened by at
        least ``gap_stretch`` on the prestretched membrane."""
        return self.min_gap / self.gap_stretch

    @property
    def feature_radius(self) -> float:
        """Half ``min_feature`` in the reference configuration of the design grid (m), the
        radius of the opening and closing: mapped back by the smaller stretch like the gap
        (a width in any direction holds in the prestretched configuration)."""
        scale = min(self.stretches) if self.feature_configuration == "prestretched" else 1.0
        return 0.5 * self.min_feature / scale

    @property
    def reference_min_area(self) -> float:
        """``min_area`` in the reference configuration (m^2): the frame's homogeneous
        prestretch scales areas by ``lambda_x lambda_y``."""
        lx, ly = self.stretches
        return self.min_area / (lx * ly if self.feature_configuration == "prestretched" else 1.0)

    def feature_limits(self, configuration: str) -> tuple[float, float]:
        """``min_feature`` (m) and ``min_area`` (m^2) in ``configuration`` (a mask's), the
        limits the loop holds: as given in ``feature_configuration``, else mapped like the
        loop maps them (widths by the smaller stretch, areas by ``lambda_x lambda_y``)."""
        if configuration == self.feature_configuration:
            return self.min_feature, self.min_area
        if configuration == "reference":
            return 2.0 * self.feature_radius, self.reference_min_area
        lx, ly = self.stretches
        return 2.0 * self.feature_radius * min(lx, ly), self.reference_min_area * lx * ly


#: The [solver] keys that are the state solver's strategies (``Config.strategies``).
STRATEGY_KEYS = tuple(k for k in SCHEMA["solver"] if k not in ("backend", "prefix", "petsc"))


#: Keys of [material] that only make sense with one model (a silent no-op otherwise).
MODEL_KEYS = {"gent_jm": "gent", "mooney_rivlin_ratio": "mooney-rivlin"}
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]{0,99}$")
_IDENT_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_TYPE_NAMES = {
    float: "a number",
    int: "an integer",
    bool: "true or false",
    str: "a string",
    list: "an array",
    dict: "a table",
}


def _r(x: float) -> float:
    """A value converted back to the user's unit, without the round-off of the conversion."""
    return float(f"{x:.12g}")


def tension_si(section: dict[str, Any]) -> dict[str, Any]:
    """The ``[tension]`` keys in SI (``Config.tension``)."""
    return {
        "min_stress": section["min_stress_kPa"] * 1e3,
        "constraint": section["constraint"],
        "aggregation": section["aggregation"],
    }


def breakdown_si(section: dict[str, Any]) -> dict[str, float]:
    """The ``[breakdown]`` keys in SI (``Config.breakdown``)."""
    return {
        "field": section["field_MV_per_m"] * 1e6,
        "exponent": section["exponent"],
        "safety": section["safety"],
        "constraint": section["constraint"],
        "aggregation": section["aggregation"],
    }


def _show(value: Any) -> str:
    """The value as written in a message (long values shortened), its booleans as TOML
    writes them (``true``, not Python's ``True``)."""
    text = _written(value)
    return text if len(text) <= 200 else text[:197] + "..."


def _written(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_written(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k!r}: {_written(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _fail(key: str, value: Any, allowed: str) -> None:
    raise ConfigError(f"config key '{key}' = {_show(value)}: {allowed}")


def _suggest(name: str, known, cutoff: float = 0.6) -> str:
    close = difflib.get_close_matches(str(name), [str(k) for k in known], n=1, cutoff=cutoff)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_value(key: str, value: Any, typ, check, help: str = "") -> Any:
    about = f" ({help})" if help else ""
    given = value
    if typ is Stretch:
        if isinstance(value, list) and len(value) == 2:
            try:
                return [_check_value(key, v, float, check, help) for v in value]
            except ConfigError as err:  # show the whole array
                _fail(key, value, str(err).split(": ", 1)[1])
        if not _number(value):
            _fail(key, value, f"must be a number or an array of two numbers{about}")
        typ = float
    if typ is float:
        if not _number(value):
            _fail(key, value, f"must be a number{about}")
        value = float(value)
        if not math.isfinite(value):
            _fail(key, given, f"must be a finite number{about}")
    elif typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(key, value, f"must be an integer{about}")
    elif typ is bool:
        if not isinstance(value, bool):
            _fail(key, value, f"must be true or false{about}")
    elif not isinstance(value, typ):
        _fail(key, value, f"must be {_TYPE_NAMES.get(typ, typ.__name__)}{about}")
    if isinstance(check, tuple) and check and isinstance(check[0], str):
        if value not in check:
            _fail(key, value, f"must be one of {list(check)}{_suggest(value, check)}")
    elif isinstance(check, tuple):
        lo, hi, lo_open, hi_open = check
        bad = value < lo or value > hi or (lo_open and value == lo) or (hi_open and value == hi)
        if bad:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            _fail(key, given, f"must lie in {left}{lo:g}, {hi:g}{right}{about}")
    return value


def max_voltage_kV() -> float:  # noqa: N802 - kV
    """The largest voltage (kV) a key or a flag takes: ``loading.voltage_kV``'s bound."""
    return SCHEMA["loading"]["voltage_kV"][2][1]


def check_key(key: str, value: Any, label: str | None = None) -> Any:
    """Check one value, in the user's unit, against the schema's rule for a dotted key.

    The one statement of a key's type and range: the TOML sections, the relations of a
    replaced configuration and the command-line flags that override a key all check here.

    Args:
        key: Dotted schema key, e.g. ``"mesh.n"``.
        value: The value as given.
        label: Name shown instead of the config key (a command-line flag, ``"--mesh"``).

    Returns:
        The checked value (a float for a float key).

    Raises:
        ConfigError: naming the key (or the label), the value and the allowed range.
    """
    section, name = key.rsplit(".", 1) if "." in key else ("", key)
    typ, _, rule, help = SCHEMA[section][name]
    try:
        return _check_value(key, value, typ, rule, help)
    except ConfigError as err:
        if label is None:
            raise
        raise ConfigError(f"{label} {_show(value)}: {str(err).split(': ', 1)[1]}") from None


def _unknown(key: str, value: Any, where: str, known) -> None:
    known = [str(k) for k in known if k]
    raise ConfigError(
        f"unknown config key '{key}' = {_show(value)}{_suggest(key.split('.')[-1], known)}; "
        f"allowed {where}: {', '.join(known)}"
    )


def _section(raw: dict, section: str) -> dict[str, Any]:
    schema = SCHEMA[section]
    data = raw if section == "" else raw.get(section, {})
    where = section + "." if section else ""
    if not isinstance(data, dict):
        _fail(section, data, f"must be a table [{section}] with keys {', '.join(schema)}")
    out = {}
    for key, value in data.items():
        if section == "" and key in SCHEMA and key != "":
            continue
        if key not in schema:
            if section:
                _unknown(f"{where}{key}", value, f"in [{section}]", schema)
            # the sections by their TOML names ([[load_cases.targets]] is inside load_cases)
            sections = [k for k in SCHEMA if k and "." not in k]
            _unknown(str(key), value, "at the top level", list(schema) + sections)
        typ, _, check, help = schema[key]
        out[key] = _check_value(where + key, value, typ, check, help)
    for key, (typ, default, _, help) in schema.items():
        if key not in out:
            if default is None:
                raise ConfigError(
                    f"config key '{where}{key}' is required (missing): "
                    f"{help}, {_TYPE_NAMES.get(typ, typ.__name__)}"
                )
            out[key] = default
    return out


def _vector(key: str, value: Any, nonzero: bool = False) -> tuple[float, float]:
    ok = isinstance(value, list | tuple) and len(value) == 2 and all(_number(v) for v in value)
    if not ok or not all(math.isfinite(v) for v in value):
        _fail(key, value, "must be an array of two finite numbers")
    if nonzero and max(abs(value[0]), abs(value[1])) == 0.0:
        _fail(key, value, "must be a non-zero vector (a direction)")
    return float(value[0]), float(value[1])


def _unit(v: tuple[float, float]) -> tuple[float, float]:
    m = max(abs(v[0]), abs(v[1]))  # scale first: no overflow or underflow in hypot
    x, y = v[0] / m, v[1] / m
    n = math.hypot(x, y)
    return x / n, y / n
