"""The files, records and pictures of a design with several electrodes
(``[[electrodes]]``), and its ``solve``; its ``optimize`` is the single electrode's run path
(``app.run``, with ``app.designs.SeveralElectrodes``).

The run folder holds what a single-electrode run holds, per electrode where it matters:

=========================  ================================================================
``levelsets.npz``          ``x``, ``y`` (m), ``phi`` (electrodes, ny, nx), ``names``
``history.csv``            the optimiser's columns plus ``area_<name>``,
                           ``multiplier_<name>`` and ``objective_<load case>_mm``
``result.json``            every load case's objective and targets, smoothed and sharp
                           (conforming mesh), for the optimised and the intuitive design
``pattern.png``            intuitive and optimised patterns, prestretched, one colour each
``deformed.png``           the actuated membrane of every load case
``fields_<case>.png``      the Fig. 8 maps of each load case's equilibrium, with
                           ``fields_<case>.xdmf`` (+ ``.h5``): the fields, ``chi_<name>``
``history.png``            the objective (total and per load case), each electrode's area
                           and multiplier, with a strip of patterns
``evolution.gif``, ``.mp4``  the patterns every 5 iterations (``snapshots.npz``: stacked)
``mask.svg``, ``mask.dxf``  one SVG group and one DXF layer per electrode; the gap between
                           electrodes read back from the DXF is in ``result.json``
=========================  ================================================================
"""

from __future__ import annotations

import csv
import io
import logging
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx import levelset
from dea_fenicsx.app import electrode_pictures, evolution, mask, maskfile, render, runlock
from dea_fenicsx.app.options import REPORT_PARTS, json_output
from dea_fenicsx.base import checkpoint
from dea_fenicsx.config import Config
from dea_fenicsx.optim.analysis import Problem, describe_springs, describe_target
from dea_fenicsx.optim.loadcases import LoadCaseSet
from dea_fenicsx.optim.optimizer import Optimizer

log = logging.getLogger(__name__)

LEVELSETS = "levelsets.npz"
#: What ``produce`` draws of a design (``report --only``), as for one electrode.
PARTS = REPORT_PARTS


def write_levelsets(path: Path, grid: levelset.Grid, phis, names) -> None:
    """The stacked level sets of several electrodes, atomically (call on one rank)."""
    checkpoint.write_npz(
        Path(path), x=grid.x, y=grid.y, phi=np.asarray(phis), names=np.array(list(names))
    )


def read_levelsets(path: Path, cfg: Config, grid: levelset.Grid) -> np.ndarray:
    """``levelsets.npz`` on ``grid`` (resampled if needed), checked against the electrodes.

    Raises:
        LevelSetFileError: missing, unreadable or damaged, or of other electrodes (the
            message names the file).
    """
    try:
        data = checkpoint.read_npz(Path(path))
    except FileNotFoundError:
        raise levelset.LevelSetFileError(f"{path}: level-set file does not exist") from None
    except checkpoint.ReadError as err:
        raise levelset.LevelSetFileError(str(err)) from err
    missing = [k for k in ("names", "x", "y", "phi") if k not in data]
    if missing:
        raise levelset.LevelSetFileError(f"{path}: incomplete, missing {missing}")
    names = [str(n) for n in data["names"]]
    wanted = [e.name for e in cfg.electrodes]
    if names != wanted:
        raise levelset.LevelSetFileError(
            f"{path}: electrodes {names}, the configuration has {wanted}"
        )
    phis = np.asarray(data["phi"], dtype=float)
    try:
        src = levelset.Grid(np.asarray(data["x"]), np.asarray(data["y"]))
    except ValueError as err:
        raise levelset.LevelSetFileError(f"{path}: not a level-set grid ({err})") from err
    if phis.shape != (len(names), *src.shape) or not np.all(np.isfinite(phis)):
        raise levelset.LevelSetFileError(
            f"{path}: 'phi' of shape {phis.shape} with finite values expected "
            f"{(len(names), *src.shape)}"
        )
    if phis.shape[1:] == grid.shape and src == grid:
        return phis
    return np.stack([levelset.resample(src, p, grid) for p in phis])


def history_text(history: list[dict]) -> str:
    """``history.csv`` of several electrodes: the columns every row of the optimiser has (a
    coarse level resumed from a checkpoint of before the per-electrode multipliers has none,
    the finer levels have them: left out, so that no cell is empty)."""
    buf = io.StringIO()
    if history:
        names = [k for k in history[0] if all(k in r for r in history)]
        writer = csv.DictWriter(buf, fieldnames=names, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(history)
    return buf.getvalue()


def cold_record(opt: Optimizer, phis: np.ndarray, design: str) -> dict:
    """The record of a design from cold solves (no dependence on the path taken)."""
    cases = LoadCaseSet(opt.problem, opt.adjoint)
    t0 = time.perf_counter()
    info, _, _ = cases.solve(list(phis), gradient=False)
    return opt.objective.record(phis, design, info, time.perf_counter() - t0, cases)


def solve_electrodes(cfg: Config, phis=None, design: str = "intuitive", comm=MPI.COMM_WORLD):
    """Solve one design of several electrodes (default: the intuitive one) in every load
    case; returns the optimiser (its problem holds the last load case's state) and the
    record."""
    opt = Optimizer(Problem.build(cfg, comm))
    phis = opt.intuitive() if phis is None else np.asarray(phis)
    return opt, cold_record(opt, phis, design)


def cmd_solve(args, cfg: Config, comm) -> int:
    """``dea-fenicsx solve`` of a design of several electrodes: every load case."""
    if args.critical:
        from dea_fenicsx.config import ConfigError

        raise ConfigError("--critical: not supported with [[electrodes]] (several electrodes)")
    phis, name = None, "intuitive"
    if args.design != "intuitive":
        from dea_fenicsx.optim.analysis import design_grid

        phis = read_levelsets(args.design, cfg, design_grid(cfg))
        name = str(args.design)
    with runlock.logged(args.out, comm):
        opt, record = solve_electrodes(cfg, phis, name, comm)
        if args.out is not None:
            files = equilibria(opt, args.out, ("deformed", "fields"), f"{name} design")
            if comm.rank == 0:
                log.info("wrote to %s/: %s", args.out, " ".join(sum(files.values(), [])))
    if comm.rank == 0:
        if json_output(args, record):
            for case in record["load_cases"]:
                volts = ", ".join(f"{k} {v:g} kV" for k, v in case["voltages_kV"].items())
                head = f"{cfg.name} ({name}, load case {case['name']}: {volts})"
                for t in case["targets"]:
                    print(f"{head}: {describe_target(t)}")
                for line in describe_springs(case):
                    print(f"  {line}")
            fracs = ", ".join(f"{k} {v:.3f}" for k, v in record["area_fractions"].items())
            print(
                f"objective (weighted sum over load cases): {record['objective_mm']:.4f} mm; "
                f"area fractions {fracs}; level-set gap {record['min_gap_mm']:.3f} mm; "
                f"{record['snes_iterations']} Newton iterations, {record['wall_s']:.2f} s"
            )
    return 0


def produce(
    opt: Optimizer,
    out: Path,
    phis,
    intuitive_phis,
    parts: tuple[str, ...] = PARTS,
    masking: tuple[str, float] = ("prestretched", 0.0),
) -> tuple[float | None, dict[str, list[str]]]:
    """The ``parts`` (of ``PARTS``): ``pattern.png``, ``deformed.png`` (the load cases'
    equilibria), ``fields_<case>.png`` and ``.xdmf`` (each load case's maps),
    ``history.png`` and ``evolution.gif``/``.mp4`` (from the folder's ``history.csv`` and
    ``snapshots.npz``, ``app.evolution``) and the masks, in the configuration and with the
    minimum feature (mm) of ``masking`` (``report --reference``, ``--min-feature``).
    Collective; rank 0 writes.

    Returns:
        The smallest gap (mm) between electrodes in the DXF read back (None without the
        masks), and part -> files written.
    """
    cfg, grid, comm = opt.cfg, opt.grid, opt.problem.state.comm
    shown = intuitive = drawn = None  # the masks are collective: built where drawn
    if "pattern" in parts or "mask" in parts:
        pre_map = mask.prestretch_map(opt.problem.state)

        def masks_of(design, configuration: str = "prestretched", min_feature_mm: float = 0.0):
            mapping = pre_map if configuration == "prestretched" else None
            return mask.electrode_masks(grid, design, cfg, configuration, min_feature_mm, mapping)

        shown = masks_of(phis)  # prestretched, as designed: the pattern's
        intuitive = masks_of(intuitive_phis) if "pattern" in parts else None
        drawn = shown if masking == ("prestretched", 0.0) else masks_of(phis, *masking)
    opt.problem.set_levelsets(list(phis))
    files = equilibria(opt, out, parts, "optimized design")
    gap, times = None, {}
    if comm.rank == 0:
        if "pattern" in parts:
            lp = cfg.prestretch * 1e3
            electrode_pictures.pattern_png(
                [("intuitive", intuitive), ("optimized", shown)],
                np.array([t.point for t in cfg.targets]) * lp,
                np.array([t.direction for t in cfg.targets]),
                out / "pattern.png",
                f"{cfg.name}: electrode patterns (prestretched configuration)",
            )
            files["pattern"] = ["pattern.png"]
        evolution.history_and_animation(cfg, (grid, phis), out, out, parts, (files, times))
        if "mask" in parts:
            mask.write_electrodes_svg(drawn, out / "mask.svg")
            mask.write_electrodes_dxf(drawn, out / "mask.dxf")
            gap = maskfile.dxf_min_gap(out / "mask.dxf")
            files["mask"] = ["mask.svg", "mask.dxf"]
            # the drawn mask's own gap, measured: named apart from the summary's level-set
            # gap (a bound from the level sets), which it need not equal
            log.info("mask gap %.3f mm (between electrodes in mask.dxf, read back)", gap)
        for part, t in times.items():
            log.debug("report: %s in %.2f s", part, t)
        log.info("wrote to %s/: %s", out, " ".join(n for fs in files.values() for n in fs))
    return comm.bcast((gap, files), root=0)


def equilibria(
    opt: Optimizer, out: Path, parts: tuple[str, ...], design: str
) -> dict[str, list[str]]:
    """Of ``parts``, ``deformed.png`` (every load case's equilibrium) and each load case's
    ``fields_<case>.png`` and ``.xdmf`` of the design set on ``opt``'s problem, ``design``
    naming it in the titles (``produce``; ``solve --out``). Collective; rank 0 draws.

    Returns:
        Part -> files written (on rank 0; empty on the others).
    """
    cfg, state = opt.cfg, opt.problem.state
    cases = LoadCaseSet(opt.problem, opt.adjoint)
    points = [t.point for t in cfg.targets]
    panels, maps = [], []
    for k, case in enumerate(cfg.load_cases if {"deformed", "fields"} & set(parts) else ()):
        cases.solve_case(k)
        if "deformed" in parts:
            panels.append(electrode_pictures.gather_actuated(state, case, points))
        if "fields" in parts:
            maps.append(_case_fields(state, case, out, design))
    files: dict[str, list[str]] = {}
    if state.comm.rank == 0:
        if "deformed" in parts:
            names = [e.name for e in cfg.electrodes]
            electrode_pictures.deformed_png(
                panels, names, out / "deformed.png", f"{cfg.name}: {design}"
            )
            files["deformed"] = ["deformed.png"]
        for name, view, title in maps:
            render.fields_png(view, out / f"fields_{name}.png", title)
            files.setdefault("fields", []).extend(
                f"fields_{name}.{ext}" for ext in ("png", "xdmf", "h5")
            )
    return files


def _case_fields(state, case, out: Path, design: str) -> tuple:
    """``fields_<case>.xdmf`` of the load case solved last, and (rank 0) its view with the
    Fig. 8 maps and the title for ``fields_<case>.png`` (``design`` names the design).
    Collective."""
    from dea_fenicsx.app import post

    maps = post.field_maps(state)
    view = render.membrane_view(state, cell_fields=maps)
    post.write_xdmf(state, out / f"fields_{case.name}.xdmf", maps)
    names = [e.name for e in state.cfg.electrodes]
    volts = ", ".join(f"{n} {v / 1e3:g} kV" for n, v in zip(names, case.voltages, strict=True))
    return case.name, view, f"{state.cfg.name}, {design}, load case {case.name} ({volts})"
