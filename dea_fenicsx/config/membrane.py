"""The ``[membrane]`` table to the membrane description (``dea_fenicsx.geometry``).

Each geometry key belongs to one shape (``side_mm``: square, ``width_mm``/``height_mm``:
rectangle, ``radius_mm``: circle, ``outline_mm`` or ``dxf``: polygon); a bad outline, hole,
selector or prestretch is refused naming its key. The electrode's keep-out and keep-in
zones (``[[design.keep_out]]``, ``[[design.keep_in]]``) are read here too: they are
geometry of the same kind, checked against the membrane.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from dea_fenicsx import geometry
from dea_fenicsx.config.schema import ConfigError, _fail, _number, _show, _suggest
from dea_fenicsx.geometry import zones

#: The shape each geometry key belongs to.
SHAPE_KEYS = {
    "side_mm": ("square",),
    "width_mm": ("rectangle",),
    "height_mm": ("rectangle",),
    "radius_mm": ("circle",),
    "outline_mm": ("polygon",),
    "dxf": ("polygon",),
    "dxf_layer": ("polygon",),
}
_HOLE_KEYS = ("center_mm", "radius_mm", "outline_mm")


def _points_mm(key: str, value: Any, raw: Any) -> list[tuple[float, float]]:
    ok = isinstance(value, list) and all(
        isinstance(p, list) and len(p) == 2 and all(_number(v) and math.isfinite(v) for v in p)
        for p in value
    )
    if not ok:
        _fail(key, raw, "must be an array of [x, y] points (mm, finite numbers)")
    return [(p[0] * 1e-3, p[1] * 1e-3) for p in value]


def _ring_table(key: str, what: str, k: int, table: Any, tables: Any) -> dict:
    """One circle-or-polygon table of the array ``key`` (a hole, a zone) in SI: ``{"center",
    "radius"}`` or ``{"points"}`` (``geometry.hole_ring``'s and ``zones.make``'s input)."""
    if not isinstance(table, dict):
        _fail(
            key, tables, f"{what} {k} must be a table with center_mm and radius_mm, or outline_mm"
        )
    for name in table:
        if name not in _HOLE_KEYS:
            _fail(
                key,
                tables,
                f"{what} {k}: unknown key '{name}'{_suggest(name, _HOLE_KEYS)}; allowed: "
                + ", ".join(_HOLE_KEYS),
            )
    if "outline_mm" in table:
        if set(table) != {"outline_mm"}:
            _fail(key, tables, f"{what} {k} must have either outline_mm or center_mm and radius_mm")
        return {"points": _points_mm(key, table["outline_mm"], tables)}
    if set(table) != {"center_mm", "radius_mm"}:
        _fail(key, tables, f"{what} {k} must have center_mm and radius_mm (or outline_mm)")
    (center,) = _points_mm(key, [table["center_mm"]], tables)
    r = table["radius_mm"]
    if not (_number(r) and math.isfinite(r) and r > 0):
        _fail(key, tables, f"{what} {k}: radius_mm must be a positive number")
    return {"center": center, "radius": r * 1e-3}


def _owner(key: str, k: int, table: Any, tables: Any) -> tuple[Any, str]:
    """A keep-in table without its ``electrode`` key, and that key's value ("": none)."""
    if not isinstance(table, dict) or "electrode" not in table:
        return table, ""
    rest = {n: v for n, v in table.items() if n != "electrode"}
    owner = table["electrode"]
    if not isinstance(owner, str) or not owner:
        _fail(key, tables, f"keep-in zone {k}: electrode must name one of the [[electrodes]]")
    return rest, owner


def parse_zones(des: dict[str, Any], m: geometry.Membrane) -> tuple[zones.Zone, ...]:
    """The ``[[design.keep_out]]`` and ``[[design.keep_in]]`` zones of a checked
    ``[design]`` section, validated against the membrane ``m``.

    Raises:
        ConfigError: naming ``design.keep_out`` or ``design.keep_in``.
    """
    out: list[zones.Zone] = []
    for kind in zones.KINDS:
        key, tables = f"design.{kind}", des[kind]
        what = kind.replace("_", "-") + " zone"
        try:
            for k, t in enumerate(tables):
                t, owner = _owner(key, k, t, tables) if kind == "keep_in" else (t, "")
                zone = zones.make(kind, k, _ring_table(key, what, k, t, tables))
                out.append(dataclasses.replace(zone, electrode=owner))
        except geometry.GeometryError as err:
            raise ConfigError(f"config key '{key}' = {_show(tables)}: {err}") from None
    try:
        zones.check(m, tuple(out))
    except geometry.GeometryError as err:
        key = f"design.{err.part}"
        raise ConfigError(f"config key '{key}' = {_show(des[err.part])}: {err}") from None
    return tuple(out)


def _selectors(value: Any) -> list:
    """``membrane.clamped`` with boxes in metres (``geometry.select``'s input)."""
    out = []
    if not isinstance(value, list):
        _fail("membrane.clamped", value, "must be an array of boundary part selectors")
    for sel in value:
        if isinstance(sel, dict):
            box = sel.get("box_mm")
            good = set(sel) == {"box_mm"} and isinstance(box, list) and len(box) == 4
            if not good or not all(_number(b) for b in box):
                _fail(
                    "membrane.clamped", value, "a box must be {box_mm = [xmin, ymin, xmax, ymax]}"
                )
            out.append({"box": [b * 1e-3 for b in box]})
        elif isinstance(sel, str) or (isinstance(sel, int) and not isinstance(sel, bool)):
            out.append(sel)
        else:
            _fail(
                "membrane.clamped",
                value,
                "must hold part names, polygon edge indices or {box_mm = [...]} tables",
            )
    return out


def _outline(mem: dict, given: dict, base: Path | None) -> tuple[str, Any]:
    """The key that describes the outline and the outline's constructor arguments."""
    shape = mem["shape"]
    if shape == "square":
        return "membrane.side_mm", ("square", mem["side_mm"] * 1e-3)
    if shape == "rectangle":
        return "membrane.width_mm", ("rectangle", mem["width_mm"] * 1e-3, mem["height_mm"] * 1e-3)
    if shape == "circle":
        return "membrane.radius_mm", ("circle", mem["radius_mm"] * 1e-3)
    has_points, has_dxf = "outline_mm" in given, bool(mem["dxf"])
    if has_points == has_dxf:
        _fail(
            "membrane.shape",
            "polygon",
            "must have exactly one of membrane.outline_mm and membrane.dxf (the outline)",
        )
    if has_dxf:
        path = Path(mem["dxf"])
        if base is not None and not path.is_absolute():
            path = base / path
        return "membrane.dxf", ("dxf", path, mem["dxf_layer"])
    return "membrane.outline_mm", (
        "polygon",
        _points_mm("membrane.outline_mm", given["outline_mm"], given["outline_mm"]),
    )


def parse(mem: dict[str, Any], given: dict[str, Any], base: Path | None = None):
    """The membrane description of a checked ``[membrane]`` section.

    Args:
        mem: The section with defaults filled in (``schema._section``).
        given: The keys the user wrote, as written.
        base: Folder of the config file (relative DXF paths), None: the working directory.

    Raises:
        ConfigError: naming the key of a geometry that is not a valid membrane.
    """
    for key, shapes in SHAPE_KEYS.items():
        if key in given and mem["shape"] not in shapes:
            _fail(
                f"membrane.{key}",
                given[key],
                f"is only used with membrane.shape = '{shapes[0]}', not '{mem['shape']}'",
            )
    holes = [
        _ring_table("membrane.holes", "hole", k, h, mem["holes"])
        for k, h in enumerate(mem["holes"])
    ]
    clamped = _selectors(mem["clamped"])
    prestretch = mem["prestretch"]
    key, (kind, *args) = _outline(mem, given, base)
    try:
        kw = {
            "holes": [geometry.hole_ring(h) for h in holes],
            "clamped": clamped,
            "prestretch": prestretch,
        }
        if kind == "dxf":
            if not args[0].is_file():
                raise geometry.GeometryError(f"the DXF file '{args[0]}' must exist", "dxf")
            return geometry.read_outline(args[0], args[1], **kw)
        return getattr(geometry, kind)(*args, **kw)
    except geometry.GeometryError as err:
        name = {"outline": key, "shape": "membrane.shape"}.get(err.part, f"membrane.{err.part}")
        short = name.split(".", 1)[1]
        value = given.get(short, mem.get(short))
        raise ConfigError(f"config key '{name}' = {_show(value)}: {err}") from None


def extent(m: geometry.Membrane) -> float:
    """``Config.side`` of a membrane (m): the larger side of its bounding box (the square's
    side), which the design grid spans about the origin."""
    x0, y0, x1, y1 = m.bounds
    return max(x1 - x0, y1 - y0)


def describe(m: geometry.Membrane) -> str:
    """The membrane in a few words for messages (mm)."""
    x0, y0, x1, y1 = (1e3 * b for b in m.bounds)
    if m.outline.is_circle:
        (cx, cy), r = m.outline.center, m.outline.radius * 1e3
        text = f"the circle of radius {r:g} mm about ({cx * 1e3:g}, {cy * 1e3:g}) mm"
    else:
        text = f"the {m.shape} in ({x0:g}, {x1:g}) x ({y0:g}, {y1:g}) mm"
    count = len(m.holes)
    return text + (f" with {count} hole{'s' if count > 1 else ''}" if count else "")
