"""The ``[[bodies]]`` tables to ``geometry.Body`` records (SI), and the checks that tie
bodies to the membrane and the targets, each refusal naming its key."""

from __future__ import annotations

import math
from typing import Any

from dea_fenicsx import geometry
from dea_fenicsx.config.schema import _IDENT_RE as _NAME
from dea_fenicsx.config.schema import (
    SCHEMA,
    ConfigError,
    Target,
    _check_value,
    _fail,
    _number,
    _show,
    _unit,
    _unknown,
    _vector,
)

#: The default shear modulus of a body, relative to the membrane's: a glued plate.
DEFAULT_STIFFNESS_RATIO = 1000.0
MAX_BODIES = 16


def _ring(entry: dict, where: str) -> geometry.Ring:
    """A body's circle (``center_mm``, ``radius_mm``) or polygon (``outline_mm``)."""
    circle = "center_mm" in entry or "radius_mm" in entry
    if circle == ("outline_mm" in entry):
        _fail(where, entry, "must have either center_mm and radius_mm, or outline_mm")
    if circle:
        if not ("center_mm" in entry and "radius_mm" in entry):
            missing = "radius_mm" if "center_mm" in entry else "center_mm"
            raise ConfigError(f"config key '{where}.{missing}' is required (missing)")
        cx, cy = _vector(f"{where}.center_mm", entry["center_mm"])
        typ, _, rule, help = SCHEMA["bodies"]["radius_mm"]
        r = _check_value(f"{where}.radius_mm", entry["radius_mm"], typ, rule, help)
        return geometry.Ring(center=(cx * 1e-3, cy * 1e-3), radius=r * 1e-3)
    points = entry["outline_mm"]
    ok = isinstance(points, list) and all(
        isinstance(p, list) and len(p) == 2 and all(_number(v) and math.isfinite(v) for v in p)
        for p in points
    )
    if not ok:
        _fail(f"{where}.outline_mm", points, "must be an array of [x, y] points (mm)")
    try:
        return geometry.membrane.ring_of_points(
            [(x * 1e-3, y * 1e-3) for x, y in points], "a body's outline"
        )
    except geometry.GeometryError as err:
        raise ConfigError(f"config key '{where}.outline_mm' = {_show(points)}: {err}") from None


def _body(entry: Any, i: int, mu: float) -> geometry.Body:
    where = f"bodies[{i}]"
    schema = SCHEMA["bodies"]
    if not isinstance(entry, dict):
        _fail(where, entry, "must be a table [[bodies]] with name and a circle or an outline")
    for name, value in entry.items():
        if name not in schema:
            _unknown(f"{where}.{name}", value, "in [[bodies]]", schema)
    if "name" not in entry:
        raise ConfigError(f"config key '{where}.name' is required (missing): body name")
    name = _check_value(f"{where}.name", entry["name"], str, None)
    if not _NAME.match(name):
        _fail(f"{where}.name", name, "must be a letter then letters, digits or '_'")
    ring = _ring(entry, where)
    values = {}
    for key in ("shear_modulus_kPa", "spring_N_per_mm"):
        typ, default, rule, help = schema[key]
        values[key] = (
            _check_value(f"{where}.{key}", entry[key], typ, rule, help) if key in entry else default
        )
    shear = values["shear_modulus_kPa"] * 1e3 or DEFAULT_STIFFNESS_RATIO * mu
    direction = None
    if "direction" in entry:
        if "spring_N_per_mm" not in entry:
            _fail(
                f"{where}.direction", entry["direction"], "is the spring's: needs spring_N_per_mm"
            )
        direction = _unit(_vector(f"{where}.direction", entry["direction"], nonzero=True))
    force = _vector(f"{where}.force_N", entry.get("force_N", [0.0, 0.0]))
    return geometry.Body(
        name=name,
        ring=ring,
        shear_modulus=shear,
        spring=values["spring_N_per_mm"] * 1e3,
        direction=direction,
        force=force,
    )


def parse(raw_bodies: Any, membrane: geometry.Membrane, mu: float) -> tuple[geometry.Body, ...]:
    """The ``[[bodies]]`` array (absent: none), checked against the membrane.

    Raises:
        ConfigError: naming the key of the first body at fault.
    """
    if raw_bodies is None:
        return ()
    if not isinstance(raw_bodies, list) or len(raw_bodies) > MAX_BODIES:
        _fail("bodies", raw_bodies, f"must be an array of at most {MAX_BODIES} tables [[bodies]]")
    bodies = tuple(_body(b, i, mu) for i, b in enumerate(raw_bodies))
    try:
        geometry.check_bodies(membrane, bodies)
    except geometry.GeometryError as err:
        i = int(err.part.split("[")[1].split("]")[0])
        key = (
            err.part
            if "." in err.part
            else f"{err.part}." + ("outline_mm" if "outline_mm" in raw_bodies[i] else "center_mm")
        )
        value = raw_bodies[i].get(key.rsplit(".", 1)[1])
        _fail(key, value, str(err))
    return bodies


def resolve_targets(targets: list[Target], bodies: tuple[geometry.Body, ...]) -> list[Target]:
    """Body targets with their body's centroid as their point; an unknown body refused
    naming ``targets[i].body``."""
    by_name = {b.name: b for b in bodies}
    out = []
    for i, t in enumerate(targets):
        if t.body:
            if t.body not in by_name:
                known = ", ".join(sorted(by_name)) or "none: no [[bodies]]"
                _fail(f"targets[{i}].body", t.body, f"must name a body of [[bodies]] ({known})")
            t = Target(by_name[t.body].centroid, t.direction, t.body, t.rotation)
        out.append(t)
    return out


def check_placed(cfg, fail) -> None:
    """The bodies still inside the membrane (a configuration read back, or a membrane
    changed by ``replace``)."""
    try:
        geometry.check_bodies(cfg.membrane, cfg.bodies)
    except geometry.GeometryError as err:
        fail(err.part, cfg.bodies[int(err.part.split("[")[1].split("]")[0])].name, str(err))


def check_targets(targets, bodies, fail) -> None:
    """No point target in or on a body (its displacement is the body's); every body
    target names a body (a configuration read back or changed by ``replace``)."""
    names = {b.name for b in bodies}
    points = [t.point for t in targets]
    inside = geometry.body_at(bodies, points) if bodies else [-1] * len(points)
    for i, t in enumerate(targets):
        if t.body and t.body not in names:
            fail(f"targets[{i}].body", t.body, "must name a body of [[bodies]]")
        if not t.body and inside[i] >= 0:
            b = bodies[inside[i]]
            fail(
                f"targets[{i}].point_mm",
                [round(p * 1e3, 9) for p in t.point],
                f"must not lie in body {b.name!r}: a target on a body is [[targets]] body = "
                f"{b.name!r} with a direction",
            )
