"""Several independently driven electrodes: ``[[electrodes]]`` and ``[[load_cases]]``.

A config without ``[[electrodes]]`` is the single electrode of ``[design]`` and
``optimization.area_fraction``, driven by ``loading.voltage_kV``. With them, each electrode
has its own name, voltage, area fraction and intuitive design, and each load case its own
voltage per electrode (kV, by electrode name, unlisted: 0), weight and targets
(``[[load_cases.targets]]``). Without ``[[load_cases]]`` there is one load case, every
electrode at its ``voltage_kV``, with the top-level ``[[targets]]``.
"""

from __future__ import annotations

import math
import re
from typing import Any

from dea_fenicsx.config.schema import (
    SCHEMA,
    ConfigError,
    Electrode,
    IntuitiveDesign,
    LoadCase,
    Target,
    _check_value,
    _fail,
    _suggest,
    _unit,
    _unknown,
    _vector,
    check_key,
)

MAX_ELECTRODES = 8
MAX_LOAD_CASES = 64
_ELECTRODE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,31}$")
# features of the single-electrode optimiser that the several-electrode one does not have
_SINGLE_ONLY = {
    "optimization.voltages_kV": ([], "a robust objective over voltages"),
    "optimization.stable_up_to_kV": (0.0, "a stability voltage"),
    "optimization.method": ("projected", "the augmented-Lagrangian method"),
    "optimization.area_constraint": ("equal", "an 'at-most' area constraint"),
    "optimization.starts": (1, "several starts"),
    "breakdown.constraint": (False, "the breakdown constraint"),
    "tension.constraint": (False, "the tension constraint"),
    # several electrodes start from their intuitive designs
    **{
        f"optimization.{key}": (SCHEMA["optimization"][key][1], "another initial design")
        for key in ("initial", "holes_x", "holes_y", "hole_radius_mm")
    },
}
# single-electrode keys that [[electrodes]] replaces
_PER_ELECTRODE = {
    "optimization.area_fraction": "area_fraction",
    "design.intuitive": "intuitive",
    "design.point_mm": "point_mm",
    "design.normal": "normal",
    "design.radius_mm": "radius_mm",
}


def parse_targets(raw_targets: Any, key: str, half: float) -> list[Target]:
    """``[[targets]]``-style tables (``key``: how the array is named in messages): a point
    (``point_mm``, ``direction``), a body's mean displacement (``body``, ``direction``) or
    its mean rotation (``body``, ``rotation = true``). A body target's point is the body's
    centroid, filled in with the bodies (``validation``)."""
    if not isinstance(raw_targets, list) or not raw_targets:
        _fail(
            key,
            raw_targets,
            f"must be a non-empty array of tables [[{key}]] with point_mm and direction",
        )
    if len(raw_targets) > 1000:
        _fail(key, raw_targets, f"must hold at most 1000 targets, not {len(raw_targets)}")
    return [_target(t, f"{key}[{i}]", key, half) for i, t in enumerate(raw_targets)]


def _target(t: Any, where: str, key: str, half: float) -> Target:
    """One target table (see ``parse_targets``)."""
    schema = SCHEMA["targets"]
    if not isinstance(t, dict):
        _fail(where, t, "must be a table with point_mm and direction")
    for name, value in t.items():
        if name not in schema:
            _unknown(f"{where}.{name}", value, f"in [[{key}]]", schema)
    body = _check_value(f"{where}.body", t.get("body", ""), str, None, schema["body"][3])
    rotation = _check_value(
        f"{where}.rotation", t.get("rotation", False), bool, None, schema["rotation"][3]
    )
    if body:
        if "point_mm" in t:
            _fail(f"{where}.point_mm", t["point_mm"], "must be absent in a body's target")
        if rotation:
            if "direction" in t:
                _fail(
                    f"{where}.direction",
                    t["direction"],
                    "must be absent in a rotation target (anticlockwise rotation counts)",
                )
            return Target(point=(0.0, 0.0), direction=(1.0, 0.0), body=body, rotation=True)
    elif rotation:
        _fail(f"{where}.rotation", True, "needs body: a rotation is a body's")
    required = ("direction",) if body else ("point_mm", "direction")
    for name in required:
        if name not in t:
            help = schema[name][3]
            raise ConfigError(f"config key '{where}.{name}' is required (missing): {help}")
    d = _unit(_vector(f"{where}.direction", t["direction"], nonzero=True))
    if body:
        return Target(point=(0.0, 0.0), direction=d, body=body)
    p = _vector(f"{where}.point_mm", t["point_mm"])
    if half is not None and max(abs(p[0]), abs(p[1])) * 1e-3 >= half:
        _fail(
            f"{where}.point_mm",
            t["point_mm"],
            f"must lie inside the membrane (-{half * 1e3:g}, {half * 1e3:g})^2 mm, "
            "not on the frame",
        )
    return Target(point=(p[0] * 1e-3, p[1] * 1e-3), direction=d)


def _table(entry: Any, where: str, section: str) -> dict[str, Any]:
    """One array entry checked against ``SCHEMA[section]``, defaults filled in."""
    schema = SCHEMA[section]
    if not isinstance(entry, dict):
        _fail(where, entry, f"must be a table [[{section}]] with keys {', '.join(schema)}")
    out = {}
    for name, value in entry.items():
        if name == "targets" and section == "load_cases":
            continue
        if name not in schema:
            _unknown(f"{where}.{name}", value, f"in [[{section}]]", schema)
        typ, _, check, help = schema[name]
        out[name] = _check_value(f"{where}.{name}", value, typ, check, help)
    for name, (_, default, _, help) in schema.items():
        if name not in out:
            if default is None:
                raise ConfigError(f"config key '{where}.{name}' is required (missing): {help}")
            out[name] = default
    return out


def _electrode(entry: Any, i: int, half: float) -> Electrode:
    where = f"electrodes[{i}]"
    e = _table(entry, where, "electrodes")
    if not _ELECTRODE_NAME.match(e["name"]):
        _fail(
            f"{where}.name",
            e["name"],
            "must be 1-32 letters, digits, '_' or '-', "
            "starting with a letter (it names a DXF layer)",
        )
    point = _vector(f"{where}.point_mm", e["point_mm"])
    reach = max(abs(point[0]), abs(point[1])) * 1e-3
    if e["intuitive"] == "half-plane" and reach >= half:
        _fail(
            f"{where}.point_mm",
            e["point_mm"],
            f"must lie inside the membrane (-{half * 1e3:g}, {half * 1e3:g})^2 mm, else the "
            "intuitive half-plane electrode is empty or covers everything",
        )
    if e["intuitive"] == "outside-disk":
        far = max(
            math.hypot(point[0] * 1e-3 - sx * half, point[1] * 1e-3 - sy * half)
            for sx in (-1, 1)
            for sy in (-1, 1)
        )
        if reach > half:
            _fail(
                f"{where}.point_mm",
                e["point_mm"],
                f"the disk centre must lie in the membrane [-{half * 1e3:g}, {half * 1e3:g}]^2 mm",
            )
        if e["radius_mm"] * 1e-3 >= far:
            _fail(
                f"{where}.radius_mm",
                e["radius_mm"],
                f"must be below {far * 1e3:g} mm, else the disk covers the membrane and the "
                "intuitive electrode is empty",
            )
    intuitive = IntuitiveDesign(
        kind=e["intuitive"],
        point=(point[0] * 1e-3, point[1] * 1e-3),
        normal=_unit(_vector(f"{where}.normal", e["normal"], nonzero=True)),
        radius=e["radius_mm"] * 1e-3,
    )
    return Electrode(e["name"], e["voltage_kV"] * 1e3, e["area_fraction"], intuitive)


def _load_case(entry: Any, i: int, names: list[str], half: float, offset: int):
    where = f"load_cases[{i}]"
    c = _table(entry, where, "load_cases")
    if not _ELECTRODE_NAME.match(c["name"]):
        _fail(
            f"{where}.name",
            c["name"],
            "must be 1-32 letters, digits, '_' or '-', starting with a letter",
        )
    kv = c["voltages_kV"]
    for name, value in kv.items():
        if name not in names:
            _fail(
                f"{where}.voltages_kV",
                kv,
                f"must name electrodes of [[electrodes]] ({', '.join(names)}), not "
                f"'{name}'{_suggest(name, names)}",
            )
        try:
            check_key("electrodes.voltage_kV", value)
        except ConfigError as err:
            allowed = str(err).split(": ", 1)[1]
            _fail(f"{where}.voltages_kV", kv, f"'{name}': {allowed}")
    targets = parse_targets(entry.get("targets"), f"load_cases[{i}].targets", half)
    voltages = tuple(float(kv.get(name, 0.0)) * 1e3 for name in names)
    indices = tuple(range(offset, offset + len(targets)))
    return LoadCase(c["name"], voltages, c["weight"], indices), targets


def _unique(items: list, key: str) -> None:
    seen = set()
    for i, item in enumerate(items):
        if item.name in seen:
            _fail(f"{key}[{i}].name", item.name, f"must be unique among [[{key}]]")
        seen.add(item.name)


def parse(raw: dict[str, Any], half: float):
    """The electrodes, load cases and targets of a raw config with ``[[electrodes]]``.

    Returns:
        ``(electrodes, load_cases, targets)``, or ``None`` without ``[[electrodes]]``.

    Raises:
        ConfigError: naming the key, its value and what is allowed.
    """
    if "electrodes" not in raw:
        if "load_cases" in raw:
            _fail(
                "load_cases",
                raw["load_cases"],
                "must come with [[electrodes]] tables "
                "(without them there is one electrode, driven by loading.voltage_kV)",
            )
        return None
    raw_e = raw["electrodes"]
    if not isinstance(raw_e, list) or not 1 <= len(raw_e) <= MAX_ELECTRODES:
        _fail(
            "electrodes",
            raw_e,
            f"must be an array of 1 to {MAX_ELECTRODES} tables "
            "[[electrodes]] with name and area_fraction",
        )
    electrodes = [_electrode(e, i, half) for i, e in enumerate(raw_e)]
    _unique(electrodes, "electrodes")
    total = sum(e.area_fraction for e in electrodes)
    if total >= 1.0:
        _fail(
            "electrodes",
            [e.area_fraction for e in electrodes],
            f"area fractions must sum to less than 1 (they sum to {total:g})",
        )
    for key, name in _PER_ELECTRODE.items():
        section, _, field = key.partition(".")
        if field in (raw.get(section) or {}):
            _fail(
                key,
                raw[section][field],
                f"is not used with [[electrodes]]: set electrodes[i].{name} per electrode",
            )
    names = [e.name for e in electrodes]
    if "load_cases" not in raw:
        targets = parse_targets(raw.get("targets"), "targets", half)
        voltages = tuple(e.voltage for e in electrodes)
        cases = [LoadCase("all", voltages, 1.0, tuple(range(len(targets))))]
        return _checked(raw, electrodes, cases, targets)
    if "targets" in raw:
        _fail(
            "targets",
            raw["targets"],
            "must not be given with [[load_cases]]: each load "
            "case has its own [[load_cases.targets]]",
        )
    raw_c = raw["load_cases"]
    if not isinstance(raw_c, list) or not 1 <= len(raw_c) <= MAX_LOAD_CASES:
        _fail(
            "load_cases",
            raw_c,
            f"must be an array of 1 to {MAX_LOAD_CASES} tables "
            "[[load_cases]] with name, voltages_kV and [[load_cases.targets]]",
        )
    cases, targets = [], []
    for i, entry in enumerate(raw_c):
        case, its = _load_case(entry, i, names, half, len(targets))
        cases.append(case)
        targets += its
    _unique(cases, "load_cases")
    if sum(c.weight for c in cases) == 0.0:
        _fail("load_cases", [c.weight for c in cases], "weights must not all be 0")
    return _checked(raw, electrodes, cases, targets)


def _checked(raw: dict[str, Any], electrodes, cases, targets):
    """The parsed tables, after the check of the single-electrode-only features (one
    electrode in one load case is the single-electrode path itself: no check)."""
    if len(electrodes) == 1 and len(cases) == 1:
        return tuple(electrodes), tuple(cases), tuple(targets)
    if "voltage_kV" in (raw.get("loading") or {}):
        _fail(
            "loading.voltage_kV",
            raw["loading"]["voltage_kV"],
            "is not used with several [[electrodes]]: set electrodes[i].voltage_kV, or the "
            "load cases' voltages_kV",
        )
    for key, (default, what) in _SINGLE_ONLY.items():
        section, _, field = key.partition(".")
        value = (raw.get(section) or {}).get(field, default)
        if value != default:
            _fail(key, value, f"{what} is not supported with [[electrodes]] (must be {default!r})")
    return tuple(electrodes), tuple(cases), tuple(targets)
