"""Everything a researcher looks at, from a run folder: ``dea-fenicsx report DIR``.

``produce`` is called at the end of ``optimize`` and by ``report``; it writes to the run
folder (rank 0; the solves and field computations are collective):

============================  ==========================================================
``config.json``               the resolved configuration (SI), so the run can be re-read
``pattern.png``               electrode pattern, reference and prestretched configuration
``deformed.png``              actuated membranes at the design voltage, optimised and
                              intuitive side by side on one colour scale (Fig. 4-7 e/f)
``fields.png``, ``fields.xdmf``  Fig. 8 maps of the optimised design; XDMF (+ .h5) with
                              u, u_induced, lambda3, chi and the maps, for ParaView
``history.png``               objective, area fraction, Lagrange multiplier vs iteration,
                              with a strip of patterns (Fig. 4-7 d)
``evolution.gif`` (``.mp4``)  the pattern over the iterations (videos S1-S3)
``mask.svg``, ``mask.dxf``    fabrication mask, closed polylines in mm
============================  ==========================================================
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from mpi4py import MPI

from dea_fenicsx import geometry, levelset
from dea_fenicsx.app import evolution, mask, memory, post, render, runlock
from dea_fenicsx.app.options import EQUILIBRIUM_PARTS, REPORT_PARTS
from dea_fenicsx.base import checkpoint
from dea_fenicsx.config import Config, ConfigError, IntuitiveDesign, Target, petsc_files
from dea_fenicsx.config.schema import Electrode, LoadCase
from dea_fenicsx.config.timeobjective import TimeObjective
from dea_fenicsx.forms import Branch
from dea_fenicsx.geometry import zones
from dea_fenicsx.state import SolverDivergedError

if TYPE_CHECKING:
    from dea_fenicsx.optim.analysis import Problem

log = logging.getLogger(__name__)

PARTS = REPORT_PARTS
CONFIG_FILE = "config.json"
MASKS = ["mask.svg", "mask.dxf"]


# --------------------------------------------------------------------------------------
# The run folder
# --------------------------------------------------------------------------------------


def config_to_dict(cfg: Config) -> dict:
    """The configuration as a JSON-able dictionary (SI units, ``Config`` field names)."""
    return cfg.as_dict()


def _intuitive(i: dict) -> IntuitiveDesign:
    return IntuitiveDesign(
        kind=i["kind"], point=tuple(i["point"]), normal=tuple(i["normal"]), radius=i["radius"]
    )


def config_from_dict(raw: dict) -> Config:
    """Inverse of ``config_to_dict`` (checked again: the state's strategies in the
    ``petsc_options`` of a run folder older than the ``[solver]`` keys move to them)."""
    from dea_fenicsx import config as config_mod

    names = {f.name for f in dataclasses.fields(Config)}
    d = {k: v for k, v in raw.items() if k in names}
    try:
        d["targets"] = tuple(
            Target(
                point=tuple(t["point"]),
                direction=tuple(t["direction"]),
                body=t.get("body", ""),
                rotation=t.get("rotation", False),
            )
            for t in d["targets"]
        )
        d["bodies"] = tuple(geometry.body_from_dict(b) for b in d.get("bodies", ()))
        d["intuitive"] = _intuitive(d["intuitive"])
        d["electrodes"] = tuple(
            Electrode(e["name"], e["voltage"], e["area_fraction"], _intuitive(e["intuitive"]))
            for e in d.get("electrodes", ())
        )
        if "membrane" in d:
            d["membrane"] = geometry.from_dict(d["membrane"])
        d["zones"] = tuple(zones.from_dict(z) for z in d.get("zones", ()))
        # JSON keeps a viscoelastic material's branches as lists
        d["branches"] = tuple(Branch(*b) for b in d.get("branches", ()))
        # JSON keeps the terminals as a list of tables, a box as a list
        d["terminals"] = tuple(
            {k: tuple(v) if k == "box" else v for k, v in t.items()} for t in d.get("terminals", ())
        )
        if d.get("time") is not None:
            d["time"] = TimeObjective.from_dict(d["time"])
        d["load_cases"] = tuple(
            LoadCase(c["name"], tuple(c["voltages"]), c["weight"], tuple(c["targets"]))
            for c in d.get("load_cases", ())
        )
        return config_mod.check(Config(**d))
    except geometry.GeometryError as err:
        raise ConfigError(f"{CONFIG_FILE}: the membrane is not valid ({err})") from err
    except (KeyError, TypeError) as err:
        raise ConfigError(f"{CONFIG_FILE}: incomplete or malformed ({err})") from err


def _warn_if_not_the_runs(run_dir: Path, config: str, given: Config) -> None:
    """A warning when ``config`` differs from the configuration the folder was run with
    (its ``config.json``, where readable), naming the keys: what is drawn from the run's
    design and history is then drawn for another case (another case's area target over
    this run's history, its masks over the run's), which may be meant, or not."""
    from dea_fenicsx.optim.history import config_differences, config_fingerprint

    try:
        ran = config_from_dict(json.loads((run_dir / CONFIG_FILE).read_text()))
    except (OSError, json.JSONDecodeError, ConfigError):
        return  # no run configuration to hold it against
    differ = config_differences(config_fingerprint(ran), config_fingerprint(given))
    if differ:
        shown = "; ".join(differ[:6]) + ("; ..." if len(differ) > 6 else "")
        log.warning(
            "warning: --config %s is not the configuration %s was run with (the run's -> "
            "this one's: %s); what is drawn uses it",
            config,
            run_dir,
            shown,
        )


def read_config(run_dir: Path, config: str | None = None) -> Config:
    """The configuration of a run folder.

    ``config`` (a case name or TOML file) wins, with a warning where it is not the
    folder's ``config.json``; otherwise ``config.json``; otherwise the built-in case named
    in ``result.json``.
    """
    from dea_fenicsx import config as config_mod

    run_dir = Path(run_dir)
    if config is not None:
        given = config_mod.load(config)
        _warn_if_not_the_runs(run_dir, config, given)
        return given
    if (run_dir / CONFIG_FILE).is_file():
        try:
            raw = json.loads((run_dir / CONFIG_FILE).read_text())
        except json.JSONDecodeError as err:
            raise ConfigError(f"{run_dir / CONFIG_FILE}: not JSON ({err})") from err
        return config_from_dict(raw)
    result = run_dir / "result.json"
    if result.is_file():
        try:
            case = json.loads(result.read_text()).get("case")
        except (json.JSONDecodeError, AttributeError) as err:
            raise ConfigError(
                f"{run_dir} has no {CONFIG_FILE} and {result} is damaged ({err}): give the "
                "configuration with --config"
            ) from err
        if case in config_mod.BUILTIN_CASES:
            log.warning("%s has no %s: using built-in %s", run_dir, CONFIG_FILE, case)
            return config_mod.load(case)
    raise ConfigError(
        f"cannot tell the configuration of {run_dir}: no {CONFIG_FILE}; pass --config CASE_OR_TOML"
    )


def membrane_extent(cfg: Config) -> tuple[float, float, float, float]:
    """``(xmin, xmax, ymin, ymax)`` (m) of the membrane, which a design grid must cover."""
    if cfg.is_default_membrane:
        return (-cfg.half, cfg.half, -cfg.half, cfg.half)
    x0, y0, x1, y1 = cfg.membrane.bounds
    return (x0, x1, y0, y1)


def read_design(run_dir: Path, cfg: Config | None = None) -> tuple[levelset.Grid, np.ndarray]:
    """``levelset.npz`` of a run folder; with ``cfg`` its grid must cover the membrane."""
    path = Path(run_dir) / "levelset.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no design in this folder (run 'dea-fenicsx optimize')")
    return levelset.load_npz(path, cover=None if cfg is None else membrane_extent(cfg))


def on_grid(grid_from: levelset.Grid, phi: np.ndarray, grid_to: levelset.Grid) -> np.ndarray:
    """``phi`` on ``grid_to`` (resampled unless the grids agree)."""
    if phi.shape == grid_to.shape and grid_from == grid_to:
        return phi
    return levelset.resample(grid_from, phi, grid_to)


# --------------------------------------------------------------------------------------
# Producing the pictures
# --------------------------------------------------------------------------------------


def _solve(problem, phi, name: str) -> tuple[str, float]:
    """Cold solve at the design voltage; on divergence keep the last converged state."""
    try:
        problem.solve(phi, warm=False)
        note = ""
    except SolverDivergedError as err:
        note = f" (diverged; shown at {err.voltage_reached / 1e3:.3g} kV)"
        log.warning("%s design: %s", name, err)
    volts = problem.state.voltage / 1e3
    j = -problem.state.objective() * 1e3
    return f"{name}: J = {j:.3f} mm at {volts:.3g} kV{note}", j


def produce(
    problem,
    out: Path,
    phi: np.ndarray | None = None,
    parts: tuple[str, ...] | None = None,
    mask_configuration: str = "prestretched",
    min_feature_mm: float = 0.0,
    run_dir: Path | None = None,
) -> dict[str, list[str]]:
    """Write the pictures, fields, animation and masks of a design to ``out``.

    Collective: call on all ranks; rank 0 writes.

    Args:
        problem: A built ``analysis.Problem`` of the run's configuration.
        out: Folder for the files.
        phi: The design on ``problem.grid``; default: ``run_dir/levelset.npz``.
        parts: Subset of ``PARTS`` (default all).
        mask_configuration: ``"prestretched"`` or ``"reference"`` for ``mask.svg/.dxf``.
        min_feature_mm: Minimum feature size of the mask (mm, mask configuration).
        run_dir: Folder with ``history.csv`` and ``snapshots.npz`` (default ``out``).

    Returns:
        part -> list of files written (names relative to ``out``).
    """
    comm: MPI.Comm = problem.state.comm
    out = Path(out)
    run_dir = Path(run_dir) if run_dir is not None else out
    parts = tuple(PARTS if parts is None else parts)
    unknown = set(parts) - set(PARTS)
    if unknown:
        raise ValueError(f"unknown report parts {sorted(unknown)}; choose from {PARTS}")
    cfg = problem.cfg
    grid = problem.grid
    if phi is None:
        g, p = read_design(run_dir, cfg)
        phi = on_grid(g, p, grid)
    rank0 = comm.rank == 0
    if rank0:
        out.mkdir(parents=True, exist_ok=True)
        checkpoint.write_json(out / CONFIG_FILE, config_to_dict(cfg))
    files: dict[str, list[str]] = {}
    times: dict[str, float] = {}
    log_to = (files, times)  # part -> files written, step -> seconds
    pre_map = mask.prestretch_map(problem.state)  # collective

    if "pattern" in parts or "mask" in parts:
        masking = (mask_configuration, min_feature_mm, pre_map)
        _pattern_and_mask(problem, phi, out, parts, masking, log_to)
    if "deformed" in parts or "fields" in parts:
        _deformed_and_fields(problem, phi, out, parts, log_to)
    if rank0 and ("history" in parts or "animation" in parts):
        run_design = _run_design(cfg, (grid, phi), run_dir)
        evolution.history_and_animation(cfg, run_design, run_dir, out, parts, log_to)
    comm.barrier()
    files = comm.bcast(files, root=0)
    for part, t in times.items():
        log.debug("report: %s in %.2f s", part, t)
    if rank0:
        names = [n for fs in files.values() for n in fs]
        log.info("wrote to %s/: %s", out, " ".join(names))
    return files


def _pattern_and_mask(
    problem: Problem, phi: np.ndarray, out: Path, parts: tuple, masking: tuple, log_to: tuple
) -> None:
    """``pattern.png`` and ``mask.svg``/``.dxf``; ``masking``: the mask's configuration, its
    minimum feature (mm) and the prestretch map; ``log_to``: the files written and the
    times, filled in."""
    files, times = log_to
    mask_configuration, min_feature_mm, pre_map = masking
    cfg, grid, comm = problem.cfg, problem.grid, problem.state.comm
    rank0 = comm.rank == 0
    directions = np.array([t.direction for t in cfg.targets])
    t0 = time.perf_counter()
    m_ref = mask.electrode_mask(grid, phi, cfg, "reference")
    m_pre = mask.electrode_mask(grid, phi, cfg, "prestretched", mapping=pre_map)
    if "pattern" in parts and rank0:
        title = f"{cfg.name}: electrode pattern"
        render.pattern_png([m_ref, m_pre], directions, out / "pattern.png", title)
        files["pattern"] = ["pattern.png"]
    if "mask" in parts:
        if mask_configuration == "reference":
            m = mask.electrode_mask(grid, phi, cfg, "reference", min_feature_mm)
        elif min_feature_mm > 0:
            m = mask.electrode_mask(grid, phi, cfg, "prestretched", min_feature_mm, mapping=pre_map)
        else:
            m = m_pre
        if rank0:
            mask.write_masks(m, out)
            files["mask"] = ["mask.svg", "mask.dxf"]
            log.debug(
                "mask (%s configuration, min feature %g mm): %d outlines, %d holes, area %.2f mm^2",
                m.configuration,
                min_feature_mm,
                len(m.outers),
                len(m.holes),
                m.area_mm2,
            )
    times["pattern+mask"] = time.perf_counter() - t0


def _deformed_and_fields(
    problem: Problem, phi: np.ndarray, out: Path, parts: tuple, log_to: tuple
) -> None:
    """``deformed.png`` (optimised against intuitive) and ``fields.png``/``.xdmf``."""
    files, times = log_to
    cfg, rank0 = problem.cfg, problem.state.comm.rank == 0
    t0 = time.perf_counter()
    title_int, j_int = _solve(problem, problem.intuitive(), "intuitive")
    view_int = render.membrane_view(problem.state, title_int) if "deformed" in parts else None
    title_opt, j_opt = _solve(problem, phi, "optimized")
    if j_int:
        title_int += f"  (alpha = {100 * (j_opt - j_int) / abs(j_int):+.1f} %)"
        if view_int is not None:
            view_int.title = title_int
    maps = post.field_maps(problem.state) if "fields" in parts else {}
    view_opt = render.membrane_view(problem.state, title_opt, cell_fields=maps)
    times["solves"] = time.perf_counter() - t0
    if "fields" in parts:
        post.write_xdmf(problem.state, out / "fields.xdmf", maps)
        files["fields"] = ["fields.png", "fields.xdmf", "fields.h5"]
    if rank0:
        t0 = time.perf_counter()
        if "deformed" in parts:
            render.comparison_png([view_opt, view_int], out / "deformed.png")
            files["deformed"] = ["deformed.png"]
        times["deformed.png"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if "fields" in parts:
            volts = problem.state.voltage / 1e3
            render.fields_png(
                view_opt, out / "fields.png", f"{cfg.name}, optimized design at {volts:g} kV"
            )
        times["fields.png"] = time.perf_counter() - t0


def _run_design(cfg: Config, design: tuple, run_dir: Path) -> tuple:
    """The grid and level set the history's pictures draw: the run folder's
    ``levelset.npz`` where it has one (its own grid), else ``design``."""
    grid, phi = design
    if not (run_dir / "levelset.npz").is_file():
        return design
    g_run, phi_run = read_design(run_dir, cfg)
    if g_run == grid:  # the design grid's own nodes: its membrane region drawn too
        g_run = grid
    return g_run, phi_run


def report(
    run_dir: Path,
    config: str | None = None,
    parts: tuple[str, ...] | None = None,
    mask_configuration: str = "prestretched",
    min_feature_mm: float = 0.0,
    mesh_n: int | None = None,
    comm: MPI.Comm = MPI.COMM_WORLD,
    petsc: list[str] | None = None,
    force: bool = False,
    solver: list[str] | None = None,
) -> dict[str, list[str]]:
    """Regenerate the pictures, fields, animation and masks of an existing run folder.

    ``petsc``: ``KEY=VALUE`` PETSc options over the configuration's, ``solver`` its
    strategies (``app.options.with_petsc``);
    ``force``: build the problem even if its memory estimate does not fit (``memory``).
    """
    from dea_fenicsx.app.options import with_petsc
    from dea_fenicsx.optim.analysis import Problem

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run folder")
    # a config file's PETSc files go to the run folder, the command line's where typed
    cfg = with_petsc(petsc_files.placed(read_config(run_dir, config), run_dir), petsc, solver)
    if mesh_n is not None:
        cfg = dataclasses.replace(cfg, mesh_n=mesh_n)
    memory.check(cfg, "optimize", force, comm)  # the pictures of optimize: its calibration
    # a whole report of a design for a time draws its response.png too, as optimize does
    response = parts is None and cfg.time is not None
    parts = _time_design_parts(cfg, parts, comm)
    if cfg.electrodes:
        parts = tuple(PARTS if parts is None else parts)
        masking = (mask_configuration, min_feature_mm)
        return _report_electrodes(cfg, run_dir, parts, masking, comm, response)
    grid, phi = read_design(run_dir, cfg)
    problem = Problem.build(cfg, comm)
    phi = on_grid(grid, phi, problem.grid)
    files = produce(
        problem,
        run_dir,
        phi,
        parts=parts,
        mask_configuration=mask_configuration,
        min_feature_mm=min_feature_mm,
    )
    if response:
        from dea_fenicsx.app.timeresponse import marched_responses
        from dea_fenicsx.optim.timeobjective import TimeResponseObjective

        marched = TimeResponseObjective(problem)
        marched_responses(marched, run_dir, phi, problem.intuitive(), cfg, comm)
        files["response"] = ["response.png"]
    return files


def _time_design_parts(cfg: Config, parts: tuple | None, comm: MPI.Comm) -> tuple | None:
    """``parts`` without ``EQUILIBRIUM_PARTS`` for a design for a time, as ``optimize``
    draws it (a warning where they were asked for); ``parts`` itself otherwise.

    Raises:
        ConfigError: ``--only`` asked for equilibrium parts alone (nothing left to draw).
    """
    if cfg.time is None:
        return parts
    asked = [p for p in parts or () if p in EQUILIBRIUM_PARTS]
    kept = tuple(p for p in (PARTS if parts is None else parts) if p not in EQUILIBRIUM_PARTS)
    names = " nor ".join("deformed.png" if p == "deformed" else "field maps" for p in asked)
    why = (
        f"a design for a time ([time]): no {names} (they show an equilibrium; response.png "
        "shows its march)"
    )
    if not kept:
        others = ", ".join(p for p in PARTS if p not in EQUILIBRIUM_PARTS)
        raise ConfigError(f"report --only {' '.join(parts or ())}: {why}; ask for {others}")
    if asked and comm.rank == 0:
        log.warning("%s", why)
    return kept


def _report_electrodes(
    cfg: Config, run_dir: Path, parts: tuple, masking: tuple, comm: MPI.Comm, response: bool
) -> dict:
    """``report`` of a run with several electrodes: the ``parts`` of ``PARTS`` with the
    masks' configuration and minimum feature ``masking`` (``app.electrodes.produce``; the
    field maps one set per load case), and with ``response`` the time response."""
    from dea_fenicsx.app import electrodes
    from dea_fenicsx.optim.analysis import Problem, design_grid
    from dea_fenicsx.optim.optimizer import Optimizer

    if set(parts) <= {"history", "animation"}:
        # the course pictures read the folder's files only: no problem built, no solve
        grid = design_grid(cfg)
        phis = electrodes.read_levelsets(run_dir / electrodes.LEVELSETS, cfg, grid)
        files: dict[str, list[str]] = {}
        if comm.rank == 0:
            evolution.history_and_animation(cfg, (grid, phis), run_dir, run_dir, parts, (files, {}))
            log.info("wrote to %s/: %s", run_dir, " ".join(n for fs in files.values() for n in fs))
        return comm.bcast(files, root=0)
    # the pictures solve what they draw (each load case, the prestretch for the masks):
    # no solve of the intuitive design first
    opt = Optimizer(Problem.build(cfg, comm))
    phis = electrodes.read_levelsets(run_dir / electrodes.LEVELSETS, cfg, opt.grid)
    files = electrodes.produce(opt, run_dir, phis, opt.intuitive(), parts, masking)[1]
    if response:  # a design for a time: its load cases marched, as optimize draws them
        from dea_fenicsx.app.timeresponse import marched_case_responses

        marched_case_responses(opt.objective, run_dir, phis, opt.intuitive(), cfg, comm)
        files["response"] = ["response.png"]
    return files


def cmd_report(args) -> int:
    """``report``: regenerate everything (or ``--only`` some parts) in a run folder."""
    from dea_fenicsx.base import logs

    comm = MPI.COMM_WORLD
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run folder")
    if args.min_feature < 0:
        raise ConfigError(f"--min-feature {args.min_feature}: must be >= 0 mm")
    if args.only and "mask" not in args.only:  # else the option is dropped unseen
        for given, flag in (
            (args.min_feature > 0, "--min-feature"),
            (args.reference, "--reference"),
        ):
            if given:
                raise ConfigError(
                    f"{flag} shapes the mask, which --only {' '.join(args.only)} does not "
                    "draw: add 'mask' to --only"
                )
    with runlock.hold(run_dir, comm):
        logs.log_to(run_dir, comm)
        report(
            run_dir,
            config=args.config,
            parts=tuple(args.only) if args.only else None,
            mask_configuration="reference" if args.reference else "prestretched",
            min_feature_mm=args.min_feature,
            comm=comm,
            petsc=args.petsc,
            force=args.force,
            solver=args.solver,
        )  # the files written are logged ("wrote to DIR/: ...", not with --quiet)
    return 0
