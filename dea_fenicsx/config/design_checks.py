"""The relations of the ``[design]`` keys with the membrane and the electrodes: the
keep-out and keep-in zones (``zones``), the minimum feature and the wiring
(``features``). Each rule takes the configuration and ``fail(key, value, message)``.
"""

from __future__ import annotations

import dataclasses

from dea_fenicsx.config.schema import Config, _r
from dea_fenicsx.geometry import GeometryError
from dea_fenicsx.geometry import zones as geometry_zones


def _zone_owners(cfg: Config, shown: list, fail) -> None:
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
    eps, area = cfg.smoothing, cfg.membrane.area
    for e in cfg.electrodes:
        own = tuple(z for z in keep_in if z.electrode == e.name)
        forced, _ = geometry_zones.areas(cfg.membrane, own, eps)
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


def zones(cfg: Config, fail) -> None:
    """The keep-out and keep-in zones: valid against the membrane (a replaced one too), and
    an area fraction they leave reachable."""
    if not cfg.zones:
        return
    shown = {
        k: [dataclasses.asdict(z.ring) for z in cfg.zones if z.kind == k]
        for k in geometry_zones.KINDS
    }
    try:
        geometry_zones.check(cfg.membrane, cfg.zones)
    except GeometryError as err:
        fail(f"design.{err.part}", shown[err.part], str(err))
    _zone_owners(cfg, shown["keep_in"], fail)
    forced, allowed = geometry_zones.areas(cfg.membrane, cfg.zones, cfg.smoothing)
    area, f = cfg.membrane.area, cfg.area_fraction
    key = "electrodes.area_fraction" if cfg.electrodes else "optimization.area_fraction"
    what = "the sum of electrodes' area_fraction" if cfg.electrodes else "the area fraction"
    margin = f"levelset.smoothing_mm = {_r(cfg.smoothing * 1e3):g} mm"
    if f * area > allowed * (1 - 1e-9):
        fail(
            key,
            _r(f),
            f"{what} must be below {allowed / area:.4g}: the free area (the membrane minus "
            f"its holes and the keep-out zones, the electrode {margin} clear of them) allows "
            "no more",
        )
    if f * area < forced * (1 + 1e-9):
        fail(
            key,
            _r(f),
            f"{what} must be above {forced / area:.4g}: the keep-in zones (covered with a "
            f"margin of {margin}) count towards it",
        )


def features(cfg: Config, fail) -> None:
    """A minimum feature that fits the membrane, terminals only with the wiring on."""
    x0, y0, x1, y1 = cfg.membrane.bounds
    if 2.0 * cfg.feature_radius >= min(x1 - x0, y1 - y0):
        lx, ly = cfg.stretches if cfg.feature_configuration == "prestretched" else (1.0, 1.0)
        size = min((x1 - x0) * lx, (y1 - y0) * ly) * 1e3
        fail(
            "design.min_feature_mm",
            _r(cfg.min_feature * 1e3),
            f"must be smaller than the membrane ({size:g} mm across, {cfg.feature_configuration})",
        )
    if 2.0 * cfg.feature_continuation * cfg.feature_radius >= min(x1 - x0, y1 - y0):
        fail(
            "design.feature_continuation",
            cfg.feature_continuation,
            f"times design.min_feature_mm = {_r(cfg.min_feature * 1e3)} must be smaller than "
            "the membrane (its first phase would open the electrode away)",
        )
    if cfg.feature_continuation > 1.0 and cfg.min_feature == 0.0:
        fail(
            "design.feature_continuation",
            cfg.feature_continuation,
            "needs design.min_feature_mm > 0 (it multiplies it)",
        )
    if cfg.terminals and not cfg.wiring:
        fail("design.terminals", list(cfg.terminals), "is only used with design.wiring = true")
