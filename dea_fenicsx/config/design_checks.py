"""The relations of the ``[design]`` fabrication keys with the membrane: the minimum
feature and the wiring (``features``; the zones' rules are ``config.zonerules``). A rule
takes the configuration and ``fail(key, value, message)``.
"""

from __future__ import annotations

from dea_fenicsx.config.schema import Config, _r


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
