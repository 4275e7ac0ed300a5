"""``optimization.levels``: coarse to fine, the configuration of each level.

A list of increasing mesh sizes ``n``; at each level the mesh has ``n`` elements per side
and the level-set grid ``2 n + 1`` nodes (today's default pair 40 / 81, the grid spacing
half the element size). The configuration itself is the finest level's (``mesh.n`` and
``levelset.grid`` follow the list, so the final solves, the sharp check and the files are
at the finest level); ``level_config`` gives a coarser level's, with a looser stop rule.

Imports: the standard library and the configuration's own modules only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from dea_fenicsx.config.schema import Config

KEY = "optimization.levels"
#: The coarsest level: its grid ``2 n + 1`` must have the 11 nodes ``levelset.grid`` needs.
MIN_LEVEL = 5
#: The finest: ``levelset.grid`` <= 4097.
MAX_LEVEL = 2048
MAX_LEVELS = 8
#: The shortest stop window of a coarse level.
MIN_WINDOW = 10

Fail = Callable[[str, Any, str], None]


def grid_of(n: int) -> int:
    """The level-set grid nodes per side of the level with mesh size ``n``."""
    return 2 * n + 1


def apply(cfg: Config, given: dict[str, Any], fail: Fail) -> Config:
    """Check ``optimization.levels`` and set ``mesh.n`` and ``levelset.grid`` to its finest
    level (``cfg`` unchanged when the list is empty).

    Args:
        cfg: The configuration (SI).
        given: The keys the user wrote (empty: a ``replace`` of a checked configuration,
            whose mesh and grid must still be the finest level's).
        fail: Raises the ``ConfigError`` naming a key (``validation.check``'s).
    """
    levels = cfg.optimization.get("levels", [])
    ints = isinstance(levels, list | tuple) and all(
        isinstance(n, int) and not isinstance(n, bool) for n in levels
    )
    if not ints or len(levels) > MAX_LEVELS:
        fail(KEY, levels, f"must be an array of at most {MAX_LEVELS} integer mesh sizes")
    if not levels:
        return cfg
    if any(not MIN_LEVEL <= n <= MAX_LEVEL for n in levels):
        fail(
            KEY,
            levels,
            f"every level must lie in [{MIN_LEVEL}, {MAX_LEVEL}] (its grid 2 n + 1 in "
            "[11, 4097] nodes per side)",
        )
    if any(b <= a for a, b in zip(levels, levels[1:], strict=False)):
        fail(KEY, levels, "must be strictly increasing (coarse to fine)")
    n = levels[-1]
    for key, finest in (("mesh.n", n), ("levelset.grid", grid_of(n))):
        # a file may say what the finest level sets (the pure-shear strip's mesh.n)
        if key in given and given[key] != finest:
            fail(
                KEY,
                levels,
                f"sets the mesh and grid of every level (the finest {n} / {grid_of(n)}): "
                f"leave {key} unset",
            )
    if not given and (cfg.mesh_n, cfg.grid_n) != (n, grid_of(n)):
        # a replace (the command line's --mesh or --grid) of a configuration with levels
        fail(
            KEY,
            levels,
            f"sets the mesh and grid of every level (the finest {n} / {grid_of(n)}): do not "
            f"also give the mesh ({cfg.mesh_n}) or grid ({cfg.grid_n}), e.g. --mesh or --grid",
        )
    return dataclasses.replace(cfg, mesh_n=n, grid_n=grid_of(n))


def level_config(cfg: Config, index: int) -> Config:
    """The configuration of level ``index`` of ``cfg``'s ``optimization.levels``.

    The finest level is ``cfg`` itself (the configured stop rule). A coarser one, ``k``
    levels below the finest, stops earlier: ``rel_tol`` times ``2^k`` and ``stop_window``
    divided by ``2^k`` (at least ``MIN_WINDOW``, at most the configured), ``min_iter``
    only at the first level (the later ones start from a settled design, as the finest
    does: ``optim.stopping.StopRule.carried``); it holds the
    area at f at the configured smoothing (no "at-most" or sharper phase: those are the
    finest level's), at least half its grid spacing. Not checked here (``validation``
    calls this): give the result to ``validation.replace``.
    """
    levels = cfg.optimization["levels"]
    if not 0 <= index < len(levels):
        raise IndexError(f"level {index} of {len(levels)}")
    if index == len(levels) - 1:
        return cfg
    opt = cfg.optimization
    below = len(levels) - 1 - index
    n = levels[index]
    grid = grid_of(n)
    coarse = {
        "levels": [],
        "rel_tol": min(opt["rel_tol"] * 2**below, 1.0),
        "stop_window": min(opt["stop_window"], max(MIN_WINDOW, opt["stop_window"] // 2**below)),
        "min_iter": opt["min_iter"] if index == 0 else 0,
        "area_constraint": "equal",
        "smoothing_continuation": 1.0,
    }
    smoothing = max(cfg.smoothing, 0.5 * cfg.side / (grid - 1))
    return dataclasses.replace(
        cfg,
        mesh_n=n,
        grid_n=grid,
        smoothing=smoothing,
        optimization={**opt, **coarse},
    )
