"""Built-in cases and their intuitive electrode designs as signed distance functions."""

from __future__ import annotations

import numpy as np

from dea_fenicsx.config import Config


def intuitive_levelset(cfg: Config, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Signed distance (m, positive inside the electrode) of the case's intuitive design.

    ``half-plane``: electrode where ``(X - p) . n < 0`` (Cases I and II);
    ``outside-disk``: electrode outside the disk ``|X - p| < r`` (Case III);
    ``full``: the whole membrane.

    Args:
        cfg: Validated configuration (``cfg.intuitive`` describes the design).
        X: x coordinates (m) where phi is wanted, any shape.
        Y: y coordinates (m), same shape.
    """
    d = cfg.intuitive
    px, py = d.point
    if d.kind == "half-plane":
        nx, ny = d.normal
        return -((X - px) * nx + (Y - py) * ny)
    if d.kind == "outside-disk":
        return np.hypot(X - px, Y - py) - d.radius
    # full electrode: distance to the frame, positive inside D
    return cfg.half - np.maximum(np.abs(X), np.abs(Y))
