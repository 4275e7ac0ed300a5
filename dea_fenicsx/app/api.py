"""The Python API: a case loaded, a design solved, an optimisation run, in a few lines.

```python
from dea_fenicsx import load_config, optimize
cfg = load_config("case1", overrides={"mesh.n": 30, "optimization.max_iter": 50})
result = optimize(cfg, out="runs/case1", callback=lambda row, state, phi: print(row))
print(result.improvement_percent)
```

The functions do what the ``solve`` and ``optimize`` commands do (same records, same files)
and run unchanged under ``mpirun``; the keys of ``overrides`` are the TOML keys of a case
file, in its units (mm, kPa, kV).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mpi4py import MPI

from dea_fenicsx import config, levelset
from dea_fenicsx.config import Config
from dea_fenicsx.state import MembraneState

Callback = Callable[[dict, MembraneState, np.ndarray], None]


def load_config(case_or_path: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    """A built-in case (``config.BUILTIN_CASES``: ``case1``, ``case2``, ``case3``,
    ``positioner``, ``circle``, ``pure-shear``, ``plate``) or a TOML file, validated.

    Args:
        case_or_path: Case name or path of a TOML file.
        overrides: TOML keys and values that replace the file's, e.g. ``{"mesh.n": 30,
            "loading.voltage_kV": 5.0, "optimization.area_constraint": "at-most"}``.

    Raises:
        dea_fenicsx.config.ConfigError: a bad file, key or value (the message names it).
    """
    return config.load(case_or_path, overrides)


def _level_set(cfg: Config, design: np.ndarray | str | Path | None) -> np.ndarray | None:
    """The design's level set on the case's grid (None: the intuitive design)."""
    if design is None or isinstance(design, np.ndarray):
        return design
    from dea_fenicsx.optim.analysis import design_grid

    grid, phi = levelset.load_npz(design)
    return levelset.resample(grid, phi, design_grid(cfg))


def solve(
    cfg: Config,
    design: np.ndarray | str | Path | None = None,
    voltage_kV: float | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
    sharp: bool = False,
    mask: str | Path | None = None,
) -> dict:
    """Solve one design, as ``dea-fenicsx solve --json`` does.

    Args:
        cfg: The case.
        design: A level set on the case's grid, a ``levelset.npz`` file, or None for the
            intuitive design; with several electrodes the stacked level sets.
        voltage_kV: Voltage (default: the case's).
        comm: Communicator of the solve.
        sharp: Also the sharp value of the design's mask (``solve --sharp``).
        mask: Solve this mask DXF instead of a design (``solve --mask``).

    Returns:
        The record of ``solve --json``: ``targets``, ``objective_mm``,
        ``mean_displacement_mm``, ``area_fraction``, ``snes_iterations``, ...; with
        ``sharp`` also ``objective_sharp_mm``, ``mask_check``, ``conforming``,
        ``objective_levelset_sharp_mm``; with ``mask`` the record of ``solve --mask``.
    """
    from dea_fenicsx.base.logs import quiet_compilers
    from dea_fenicsx.optim.analysis import analyse

    quiet_compilers()
    name = "intuitive" if design is None else "design"
    if sharp or mask is not None:
        from dea_fenicsx.app import sharpsolve

        if voltage_kV is not None and cfg.electrodes:
            raise ValueError("voltage_kV: with [[electrodes]] the load cases give the voltages")
        if voltage_kV is not None:
            cfg = config.replace(cfg, voltage=voltage_kV * 1e3)
        if mask is not None:
            if sharp or design is not None:
                raise ValueError("mask: the mask is the design (not with sharp or design)")
            return sharpsolve.mask_record(cfg, Path(mask), comm)
        if cfg.electrodes:
            raise ValueError("sharp: one electrode only (the config has [[electrodes]])")
        return sharpsolve.sharp_record(cfg, _level_set(cfg, design), name, None, comm)
    if cfg.electrodes:
        from dea_fenicsx.app.electrodes import solve_electrodes

        if voltage_kV is not None:
            raise ValueError("voltage_kV: with [[electrodes]] the load cases give the voltages")
        return solve_electrodes(cfg, design, name, comm)[1]
    voltage = None if voltage_kV is None else voltage_kV * 1e3
    _, record = analyse(cfg, _level_set(cfg, design), name, voltage, comm)
    return record


@dataclass(frozen=True)
class OptimizeResult:
    """What ``optimize`` returns: the run's ``result.json`` and its design.

    Attributes:
        record: The ``result.json`` content (every key of the ``optimize`` command's).
        out: The run folder.
        grid: The level-set grid of the design.
        phi: The optimised level set (``levelset.npz``); with several electrodes their
            level sets stacked, ``(electrodes, ny, nx)`` (``levelsets.npz``).
    """

    record: dict
    out: Path
    grid: levelset.Grid
    phi: np.ndarray

    @property
    def improvement_percent(self) -> float | None:
        """Sharp-electrode improvement over the intuitive design (smoothed without verify)."""
        return self.record.get("improvement_percent")

    @property
    def objective_mm(self) -> float:
        """The optimiser's (smoothed-electrode) objective of the design (mm)."""
        return self.record["objective_mm"]

    @property
    def objective_sharp_mm(self) -> float | None:
        """The objective of the sharp electrode on a conforming mesh (mm)."""
        return self.record.get("objective_sharp_mm")

    @property
    def converged(self) -> bool:
        """Whether the optimisation met its stop rule."""
        return bool(self.record.get("converged"))

    @property
    def iterations(self) -> int:
        """Accepted iterations."""
        return int(self.record["iterations"])


def optimize(
    cfg: Config,
    out: str | Path,
    callback: Callback | None = None,
    resume: bool = False,
    max_iter: int | None = None,
    verify: bool = True,
    pictures: bool = True,
    quiet: bool = True,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> OptimizeResult:
    """Optimise the case's electrode, as ``dea-fenicsx optimize CASE --out OUT`` does.

    Args:
        cfg: The case.
        out: Run folder (``history.csv``, ``levelset.npz``, ``result.json``, pictures).
        callback: ``callback(row, state, phi)`` after every accepted iteration: its
            ``history.csv`` row, the solved ``MembraneState`` and the level set.
        resume: Continue from ``out/checkpoint.npz``.
        max_iter: Iteration cap (default: the case's ``optimization.max_iter``).
        verify: Solve the designs with a sharp electrode on a conforming mesh; the
            improvement is then the sharp one.
        pictures: Write the pictures, field maps and masks.
        quiet: No progress bar.
        comm: Communicator of the run.
    """
    from dea_fenicsx.app.designs import kind_of
    from dea_fenicsx.app.run import optimize_case
    from dea_fenicsx.base.logs import quiet_compilers

    quiet_compilers()
    out = Path(out)
    record = optimize_case(
        cfg,
        out,
        resume=resume,
        max_iter=max_iter,
        quiet=quiet,
        comm=comm,
        verify=verify,
        pictures=pictures,
        callback=callback,
    )
    comm.barrier()  # rank 0 wrote the design
    grid, phi = kind_of(cfg).read(cfg, out)
    return OptimizeResult(record=record, out=out, grid=grid, phi=phi)
