"""The rules of the keep-out and keep-in zones (``design.keep_out``, ``design.keep_in``)
against the membrane, the glued bodies (held like keep-out zones) and the area fractions:
a configuration's zones an electrode can meet, each refused naming its key."""

from __future__ import annotations

import dataclasses

from dea_fenicsx.config.schema import Config, _r
from dea_fenicsx.geometry import GeometryError, zones


def _check_owners(cfg: Config, shown: list, fail) -> None:
    """Several electrodes: each keep-in zone names one (``electrode``), which it leaves
    room for (its area fraction), apart from the other electrodes' zones by the gap; one
    electrode: none names one."""
    names = [e.name for e in cfg.electrodes]
    keep_in = [z for z in cfg.zones if z.kind == "keep_in"]
    for k, z in enumerate(keep_in):
        if names and z.electrode not in names:
            fail(
                "design.keep_in",
                shown,
                f"keep-in zone {k} must name its electrode (electrode = one of {names}), "
                f"not {z.electrode!r}",
            )
        if not names and z.electrode:
            fail(
                "design.keep_in",
                shown,
                f"keep-in zone {k}: electrode = {z.electrode!r} is only used with several "
                "[[electrodes]]",
            )
    eps, area = cfg.smoothing, cfg.membrane.area - sum(b.area for b in cfg.bodies)
    for e in cfg.electrodes:
        own = tuple(z for z in keep_in if z.electrode == e.name)
        forced, _ = zones.areas(cfg.membrane, own, eps)
        if forced > e.area_fraction * area:
            fail(
                "electrodes.area_fraction",
                e.area_fraction,
                f"electrode {e.name}'s must be above {forced / area:.4g}: its keep-in zones "
                f"(covered with a margin of levelset.smoothing_mm) count towards it",
            )
    apart = cfg.reference_gap + 2 * eps
    for i, a in enumerate(keep_in):
        for j, b in enumerate(keep_in[:i]):
            if a.electrode != b.electrode and a.ring.polygon.distance(b.ring.polygon) < apart:
                fail(
                    "design.keep_in",
                    shown,
                    f"keep-in zones {j} ({b.electrode}) and {i} ({a.electrode}) must be at "
                    f"least {apart * 1e3:.3g} mm apart (design.min_gap_mm in the reference "
                    "configuration and levelset.smoothing_mm around each)",
                )


def check(cfg: Config, fail) -> None:
    """The keep-out and keep-in zones: valid against the membrane (a replaced one too) and
    the glued bodies (held like keep-out zones, ``cases.excluded_zones``), and an area
    fraction they leave reachable."""
    if not (cfg.zones or cfg.bodies):
        return
    shown = {k: [dataclasses.asdict(z.ring) for z in cfg.zones if z.kind == k] for k in zones.KINDS}
    try:
        zones.check(cfg.membrane, cfg.zones)
    except GeometryError as err:
        fail(f"design.{err.part}", shown[err.part], str(err))
    for k, z in enumerate(z for z in cfg.zones if z.kind == "keep_in"):
        for b in cfg.bodies:
            if z.ring.polygon.intersects(b.ring.polygon):
                fail(
                    "design.keep_in",
                    shown["keep_in"],
                    f"keep-in zone {k} overlaps or touches body {b.name!r}: a glued body is "
                    "never electroded",
                )
    _check_owners(cfg, shown["keep_in"], fail)
    bodies = tuple(zones.Zone("keep_out", b.ring) for b in cfg.bodies)
    forced, allowed = zones.areas(cfg.membrane, cfg.zones + bodies, cfg.smoothing)
    # fractions are of the free membrane: the membrane less its bodies (``domain_area``)
    area, f = cfg.membrane.area - sum(b.area for b in cfg.bodies), cfg.area_fraction
    key = "electrodes.area_fraction" if cfg.electrodes else "optimization.area_fraction"
    what = "the sum of electrodes' area_fraction" if cfg.electrodes else "the area fraction"
    margin = f"levelset.smoothing_mm = {_r(cfg.smoothing * 1e3):g} mm"
    if f * area > allowed * (1 - 1e-9):
        fail(
            key,
            _r(f),
            f"{what} must be below {allowed / area:.4g}: the free area (the membrane minus "
            f"its holes, bodies and keep-out zones, the electrode {margin} clear of them) "
            "allows no more",
        )
    if f * area < forced * (1 + 1e-9):
        fail(
            key,
            _r(f),
            f"{what} must be above {forced / area:.4g}: the keep-in zones (covered with a "
            f"margin of {margin}) count towards it",
        )
