"""The rules that compare configuration keys, each stated once (``RELATIONS``), and how a
default follows the keys the user set.

A rule reads values by dotted key in the user's units (``values``). When it fails and some
of its keys are defaults, the numerical defaults among them (its ``followers``) move to the
nearest values that satisfy it: ``max_iter = 15`` alone brings the default ``min_iter`` down
to 15. A rule the user broke with keys they set, or one whose followers are material or
geometry data (never invented: ``membrane.thickness_mm`` does not shrink with the side), is
refused with a message naming each of its keys, its value and whether it is the default.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from dea_fenicsx.config.schema import SCHEMA, Config, ConfigError, _check_value, _show

Values = Mapping[str, Any]


@dataclass(frozen=True)
class Relation:
    """A rule between configuration keys.

    Attributes:
        name: Short name (tests walk the table by it).
        keys: Every key the rule reads that a message names; the first is the one it
            constrains.
        holds: Whether the values satisfy the rule.
        rule: The rule in words (with the values), for the message.
        followers: Keys whose default may follow the others (an empty tuple: data).
        follow: New values of the free followers (those left at their defaults) that
            satisfy the rule, or None when they cannot.
    """

    name: str
    keys: tuple[str, ...]
    holds: Callable[[Values], bool]
    rule: Callable[[Values], str]
    followers: tuple[str, ...] = ()
    follow: Callable[[Values, frozenset[str]], dict[str, Any] | None] | None = None


def _at_most(low: str, high: str, name: str) -> Relation:
    """``low <= high``: the one left at its default follows the other."""

    def follow(v: Values, free: frozenset[str]) -> dict[str, Any]:
        return {low: v[high]} if low in free else {high: v[low]}

    return Relation(
        name=name,
        keys=(low, high),
        holds=lambda v: v[low] <= v[high],
        rule=lambda v: f"must not exceed {high}",
        followers=(low, high),
        follow=follow,
    )


def half_grid_mm(v: Values) -> float:
    """Half a level-set grid spacing (mm)."""
    return 0.5 * v["membrane.side_mm"] / (v["levelset.grid"] - 1)


def _smoothing_holds(v: Values) -> bool:
    eps = v["levelset.smoothing_mm"]
    return half_grid_mm(v) * (1 - 1e-12) <= eps <= v["membrane.side_mm"] / 8


def _smoothing_follow(v: Values, free: frozenset[str]) -> dict[str, Any]:
    eps = min(max(v["levelset.smoothing_mm"], half_grid_mm(v)), v["membrane.side_mm"] / 8)
    return {"levelset.smoothing_mm": float(f"{eps:.12g}")}


def initial_radius_mm(v: Values) -> float:
    """Radius (mm) of the initial holes or disks (``optimization.hole_radius_mm``, 0: the
    radius that gives the area fraction, capped below touching)."""
    nx, ny = v["optimization.holes_x"], v["optimization.holes_y"]
    radius, side = v["optimization.hole_radius_mm"], v["membrane.side_mm"]
    if radius == 0.0:
        f = v["optimization.area_fraction"]
        covered = f if v["optimization.initial"] == "circles" else 1 - f
        radius = math.sqrt(covered * side**2 / (nx * ny * math.pi))
        radius = min(radius, 0.45 * side / max(nx, ny))
    return radius


_HOLES = ("optimization.holes_x", "optimization.holes_y")


def _fewer_holes(holds: Callable[[Values], bool]) -> Callable:
    """Follow: both hole counts (left at their defaults together) down to the largest equal
    count for which ``holds``; None if the user set one of them or none fits."""

    def follow(v: Values, free: frozenset[str]) -> dict[str, Any] | None:
        if not free.issuperset(_HOLES):
            return None
        for n in range(min(v[k] for k in _HOLES), 0, -1):
            if holds({**v, **dict.fromkeys(_HOLES, n)}):
                return dict.fromkeys(_HOLES, n)
        return None

    return follow


def _no_merge(v: Values) -> bool:
    radius = v["optimization.hole_radius_mm"]
    spacing = v["membrane.side_mm"] / max(v[k] for k in _HOLES)
    return radius == 0.0 or radius < 0.5 * spacing


def _wide_holes(v: Values) -> bool:
    grid_mm = 2 * half_grid_mm(v)
    return v["optimization.initial"] == "intuitive" or initial_radius_mm(v) >= grid_mm


def _gent_lock(v: Values) -> float:
    """I1 - 3 of the frame's prestretch (a number lambda_p or [lambda_x, lambda_y])."""
    lp = v["membrane.prestretch"]
    if not isinstance(lp, list | tuple):
        return 2 * lp**2 + lp**-4 - 3
    lx, ly = lp
    return lx**2 + ly**2 + (lx * ly) ** -2 - 3


def _stretch_text(v: Values) -> str:
    lp = v["membrane.prestretch"]
    return f"[{lp[0]:g}, {lp[1]:g}]" if isinstance(lp, list | tuple) else f"{lp:g}"


def _disk_far_mm(v: Values) -> float:
    """The farthest corner of the membrane's bounding box from the disk's centre (mm)."""
    x0, y0, x1, y1 = v["membrane.bounds_mm"]
    x, y = v["design.point_mm"]
    return max(math.hypot(x - cx, y - cy) for cx in (x0, x1) for cy in (y0, y1))


#: The relation of the initial lattice to the level-set grid: with ``optimization.levels``
#: the coarsest level's alone (it alone starts from the lattice).
LATTICE = frozenset({"holes-width"})

#: Every rule that compares configuration keys.
RELATIONS: tuple[Relation, ...] = (
    _at_most("optimization.min_iter", "optimization.max_iter", "iterations"),
    _at_most("optimization.penalty_init", "optimization.penalty_max", "penalty"),
    Relation(
        name="smoothing",
        keys=("levelset.smoothing_mm", "levelset.grid", "membrane.side_mm"),
        holds=_smoothing_holds,
        rule=lambda v: (
            f"must be at least half a grid spacing ({half_grid_mm(v):g} "
            f"mm) to resolve the interface and at most membrane.side_mm / 8 "
            f"({v['membrane.side_mm'] / 8:g} mm)"
        ),
        followers=("levelset.smoothing_mm",),
        follow=_smoothing_follow,
    ),
    Relation(
        name="holes-merge",
        keys=("optimization.hole_radius_mm", *_HOLES, "membrane.side_mm"),
        holds=_no_merge,
        rule=lambda v: (
            "must be below half the hole spacing "
            f"({0.5 * v['membrane.side_mm'] / max(v[k] for k in _HOLES):g} mm), else the "
            "initial holes merge"
        ),
        followers=_HOLES,
        follow=_fewer_holes(_no_merge),
    ),
    Relation(
        name="holes-width",
        keys=(*_HOLES, "optimization.hole_radius_mm", "levelset.grid"),
        holds=_wide_holes,
        rule=lambda v: (
            f"must give initial holes at least one level-set grid spacing ({2 * half_grid_mm(v):g} "
            f"mm) wide, not {initial_radius_mm(v):g} mm: use fewer holes, "
            "larger ones or a finer levelset.grid"
        ),
        followers=_HOLES,
        follow=_fewer_holes(_wide_holes),
    ),
    Relation(
        name="thin-membrane",
        keys=("membrane.thickness_mm", "membrane.side_mm"),
        holds=lambda v: v["membrane.thickness_mm"] < v["membrane.side_mm"],
        rule=lambda v: "must be smaller than membrane.side_mm (a thin membrane)",
    ),
    Relation(
        name="gent-lock",
        keys=("material.gent_jm", "membrane.prestretch"),
        holds=lambda v: v["material.model"] != "gent" or v["material.gent_jm"] > _gent_lock(v),
        rule=lambda v: (
            f"must exceed I1 - 3 = {_gent_lock(v):.4g} of the prestretch "
            f"{_stretch_text(v)} (the Gent chains lock before the frame is reached)"
        ),
    ),
    Relation(
        name="disk-radius",
        keys=("design.radius_mm", "membrane.side_mm", "design.point_mm"),
        holds=lambda v: (
            v["design.intuitive"] != "outside-disk" or v["design.radius_mm"] < _disk_far_mm(v)
        ),
        rule=lambda v: (
            f"must be below {_disk_far_mm(v):g} mm, else the disk covers the "
            "membrane and the intuitive electrode is empty"
        ),
    ),
)


def values(cfg: Config) -> dict[str, Any]:
    """The keys the relations read, from a configuration, in the user's units."""

    def r(x: float) -> float:  # without the round-off of the unit conversion
        return float(f"{x:.12g}")

    return {
        "membrane.side_mm": r(cfg.side * 1e3),
        "membrane.thickness_mm": r(cfg.thickness * 1e3),
        # lambda_p, or [lambda_x, lambda_y] when the frame's stretches differ
        "membrane.prestretch": (
            cfg.prestretch if len(set(cfg.stretches)) == 1 else list(cfg.stretches)
        ),
        "membrane.bounds_mm": [r(b * 1e3) for b in cfg.membrane.bounds],
        "material.model": cfg.material,
        "material.gent_jm": cfg.constants.get("jm", SCHEMA["material"]["gent_jm"][1]),
        "levelset.grid": cfg.grid_n,
        "levelset.smoothing_mm": r(cfg.smoothing * 1e3),
        "design.intuitive": cfg.intuitive.kind,
        "design.point_mm": [r(p * 1e3) for p in cfg.intuitive.point],
        "design.radius_mm": r(cfg.intuitive.radius * 1e3),
        **{f"optimization.{k}": v[1] for k, v in SCHEMA["optimization"].items()},
        **{f"optimization.{k}": v for k, v in cfg.optimization.items()},
        # several electrodes start from their intuitive designs, never the holes
        **({"optimization.initial": "intuitive"} if cfg.electrodes else {}),
        "optimization.area_fraction": cfg.area_fraction,
    }


def _in_range(key: str, value: Any) -> bool:
    section, _, name = key.partition(".")
    typ, _, check, _ = SCHEMA[section][name]
    try:
        _check_value(key, value, typ, check)
    except ConfigError:
        return False
    return True


def _refuse(rel: Relation, v: Values, given: Values | None, note: str = "") -> None:
    def shown(key: str) -> str:
        if given is None:
            return f"'{key}' = {_show(v[key])}"
        if key in given:
            return f"'{key}' = {_show(given[key])}"
        return f"'{key}' = {_show(v[key])} (default)"

    first, *rest = rel.keys
    others = ", ".join(shown(k) for k in rest)
    raise ConfigError(f"config key {shown(first)}: {rel.rule(v)} (with {others}){note}")


def resolve(
    v: dict[str, Any], given: Values | None, skip: frozenset[str] = frozenset()
) -> dict[str, Any]:
    """Check every relation; defaults that break one follow the keys the user set.

    Args:
        v: Values by dotted key (``values``), updated in place with the followed defaults.
        given: The values the user set, by dotted key, as written (None: every key is the
            user's, nothing follows).
        skip: The names of relations not checked here (``LATTICE`` with
            ``optimization.levels``: held on the coarsest level, the one the lattice is).

    Returns:
        The followed defaults, by key.

    Raises:
        ConfigError: a relation the followers cannot satisfy, naming each of its keys.
    """
    moved: dict[str, Any] = {}
    for rel in RELATIONS:
        if rel.name in skip or rel.holds(v):
            continue
        free = frozenset(k for k in rel.followers if given is not None and k not in given)
        set_by_user = given is not None and any(k in given for k in rel.keys)
        new = rel.follow(v, free) if free and set_by_user and rel.follow else None
        if new is None:
            _refuse(rel, v, given)
        bad = [k for k, x in new.items() if not _in_range(k, x)]
        if bad:
            note = f"; the default of {bad[0]} would have to be {_show(new[bad[0]])}, outside "
            _refuse(rel, v, given, note + "its allowed range")
        if not rel.holds({**v, **new}):
            _refuse(rel, v, given)
        v.update(new)
        moved.update(new)
    return moved
