"""Command line front end: ``dea-fenicsx solve ...``.

Bad input (config, files) exits with status 2 and one message naming the problem;
``--debug`` shows the traceback. Only rank 0 prints and writes shared files.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from mpi4py import MPI

from dea_fenicsx.app import memory, runlock, sweep_electrodes
from dea_fenicsx.app.options import json_output, with_petsc
from dea_fenicsx.app.parser import parser as _parser

#: The flags that override a config key: flag, schema key, ``Config`` field, SI factor.
_OVERRIDES = (
    ("--mesh", "mesh.n", "mesh_n", 1),
    ("--grid", "levelset.grid", "grid_n", 1),
    ("--area-fraction", "optimization.area_fraction", "area_fraction", 1),
    ("--voltage", "loading.voltage_kV", "voltage", 1e3),
    ("--starts", "optimization.starts", "optimization", 1),
)

log = logging.getLogger(__name__)


def _config(args):
    from dea_fenicsx import config

    changes = {}
    opt = {}
    overrides = {}
    for flag, key, field, scale in _OVERRIDES:
        value = getattr(args, flag.lstrip("-").replace("-", "_"), None)
        if value is None:
            continue
        config.check_key(key, value, flag)
        if key == "levelset.grid":
            # loaded with the file: the defaults that depend on the grid follow it
            overrides[key] = value
        elif field == "optimization":
            opt[key.split(".")[1]] = value
        else:
            changes[field] = value * scale
    if getattr(args, "area_constraint", None) is not None:
        opt["area_constraint"] = args.area_constraint
    if getattr(args, "levels", None) is not None:
        overrides["optimization.levels"] = args.levels
    cfg = config.load(args.case, overrides=overrides or None)
    for flag, given in (("--mesh", "mesh_n" in changes), ("--grid", "levelset.grid" in overrides)):
        if cfg.optimization["levels"] and given:
            value = getattr(args, flag.lstrip("-"))
            raise config.ConfigError(
                f"config key 'optimization.levels' = {cfg.optimization['levels']}: sets the "
                f"mesh and grid (mesh.n, levelset.grid) of every level: do not also give "
                f"{flag} {value}"
            )
    if opt:
        changes["optimization"] = {**cfg.optimization, **opt}
    step = getattr(args, "critical_step", None)
    top = config.max_voltage_kV()
    if step is not None and not 0.02 <= step <= top:
        raise config.ConfigError(f"--critical-step {step}: must lie in [0.02, {top:g}] kV")
    cfg = config.replace(cfg, **changes) if changes else cfg
    return with_petsc(cfg, getattr(args, "petsc", None), getattr(args, "solver", None))


def _design(args, cfg):
    """The grid level set named by ``--design`` (None: the intuitive design)."""
    from dea_fenicsx import levelset
    from dea_fenicsx.app.report import membrane_extent
    from dea_fenicsx.optim.analysis import design_grid

    if args.design == "intuitive":
        return None, "intuitive"
    grid_file, phi = levelset.load_npz(args.design, cover=membrane_extent(cfg))
    grid = design_grid(cfg)
    if phi.shape != grid.shape or not (
        abs(grid_file.x[0] - grid.x[0]) < 1e-12 and abs(grid_file.x[-1] - grid.x[-1]) < 1e-12
    ):
        phi = levelset.resample(grid_file, phi, grid)
    return phi, str(args.design)


def _electrode_designs(args, cfg):
    """The stacked level sets named by ``--design`` (None: the intuitive designs)."""
    from dea_fenicsx.app.electrodes import read_levelsets
    from dea_fenicsx.optim.analysis import design_grid

    if args.design == "intuitive":
        return None, "intuitive"
    return read_levelsets(args.design, cfg, design_grid(cfg)), str(args.design)


def _wrote(out: Path | None, names: list[str], comm) -> None:
    """Log the files a ``solve --out`` wrote (the console, and ``run.log``), as ``optimize``
    and ``report`` do."""
    if out is not None and comm.rank == 0:
        log.info("wrote to %s/: %s", out, " ".join(names))


def _solve_history(args, cfg, comm) -> int:
    """``solve --history``: the time response of one design (``app.timeresponse``)."""
    from dea_fenicsx.app import timeresponse

    timeresponse.check_arguments(args, cfg)
    if cfg.electrodes:
        phi, name = _electrode_designs(args, cfg)
    else:
        phi, name = _design(args, cfg)
    with runlock.logged(args.out, comm):
        record, _ = timeresponse.run(args, cfg, phi, name, comm)
    fields = ["fields.xdmf", "fields.h5"] if args.fields_at is not None else []
    _wrote(args.out, ["history.csv", "history.png", *fields], comm)
    if comm.rank == 0 and json_output(args, record):
        for i, t in enumerate(cfg.targets):
            disp = record["displacements_mm"][i]
            print(
                f"{cfg.name} ({name}, {' '.join(args.history)}): target {i} at "
                f"{[round(float(c) * 1e3, 6) for c in t.point]} mm along "
                f"{[float(c) for c in t.direction]}: {disp[-1]:.4f} mm at "
                f"t = {record['times_s'][-1]:g} s (max {max(disp, key=abs):.4f} mm)"
            )
    return 0


def _solve_sharp(args, cfg, comm) -> int:
    """``solve --sharp`` / ``solve --mask``: the sharp value (``app.sharpsolve``)."""
    from dea_fenicsx.app import sharpsolve

    sharpsolve.check_arguments(args, cfg)
    if args.mask is not None:
        record = sharpsolve.mask_record(cfg, args.mask, comm)
    else:
        phi, name = _design(args, cfg)
        with runlock.logged(args.out, comm):
            record = sharpsolve.sharp_record(cfg, phi, name, args.out, comm)
        _wrote(args.out, ["mask.dxf"], comm)
    if comm.rank == 0 and json_output(args, record):
        print("\n".join(sharpsolve.describe(record)))
    return 0


def cmd_solve(args) -> int:
    """``solve``: one design, one voltage."""
    from dea_fenicsx.config import petsc_files

    comm = MPI.COMM_WORLD
    cfg = petsc_files.placed(_config(args), args.out)  # the config's PETSc files there
    memory.check(cfg, "solve", args.force, comm)
    # after the check: it loads gmsh and DOLFINx
    from dea_fenicsx.optim.analysis import analyse, describe_springs, describe_target

    if args.sharp or args.mask is not None:
        return _solve_sharp(args, cfg, comm)
    if args.history is not None:
        return _solve_history(args, cfg, comm)
    if cfg.electrodes:
        from dea_fenicsx.app import electrodes

        return electrodes.cmd_solve(args, cfg, comm)
    phi, name = _design(args, cfg)
    with runlock.logged(args.out, comm):
        problem, record = analyse(cfg, phi, name, comm=comm)
        if args.out is not None:
            from dea_fenicsx.app import post, render

            post.write_xdmf(problem.state, args.out / "state.xdmf")
            title = (
                f"{cfg.name} {name}: {record['objective_mm']:.3f} mm at {record['voltage_kV']} kV"
            )
            render.deformed_membrane_png(problem.state, args.out / "deformed.png", title)
            _wrote(args.out, ["state.xdmf", "state.h5", "deformed.png"], comm)
        if args.critical:
            from dea_fenicsx.state import stability

            record.update(stability.summary(problem.state, args.critical_step * 1e3))
    if comm.rank == 0:
        if json_output(args, record):
            for t in record["targets"]:
                print(f"{cfg.name} ({name}, {record['voltage_kV']:g} kV): {describe_target(t)}")
            for line in describe_springs(record):
                print(line)
            print(
                f"objective (sum of directional displacements): {record['objective_mm']:.4f} mm;"
                f" area fraction {record['area_fraction']:.3f}; {record['dofs']} dofs, "
                f"{record['snes_iterations']} Newton iterations, {record['wall_s']:.2f} s"
            )
            if args.critical:
                print(stability.describe(record))
    return 0


def cmd_optimize(args) -> int:
    """``optimize``: the whole design loop, then the comparison and the verification."""
    cfg = _config(args)
    memory.check(cfg, "optimize", args.force)
    from dea_fenicsx.app.run import optimize_case  # after the check: it loads gmsh and DOLFINx

    optimize_case(
        cfg,
        args.out if args.out is not None else Path("runs") / cfg.name,
        resume=args.resume,
        max_iter=args.max_iter,
        quiet=args.quiet,
        verify=not args.no_verify,
        pictures=not args.no_report,
        log=True,
    )
    return 0


def cmd_bench(args) -> int:
    """``bench``: seconds per optimisation iteration at each mesh size, as JSON."""
    from dea_fenicsx.app import bench
    from dea_fenicsx.config import check_key

    for n in args.mesh:
        check_key("mesh.n", n, "--mesh")
    if args.grid is not None:
        check_key("levelset.grid", args.grid, "--grid")
    from dea_fenicsx.config import ConfigError

    if args.iterations < 1:
        raise ConfigError(f"--iterations {args.iterations}: must be at least 1")
    if args.warmup < 0:
        raise ConfigError(f"--warmup {args.warmup}: must be at least 0")
    bench.check_modes(args)
    if args.time_steps:
        from dea_fenicsx.app import benchtime

        return benchtime.main(args)
    return bench.main(args)


COMMANDS = {"solve": cmd_solve, "optimize": cmd_optimize, "bench": cmd_bench}


def cmd_report(args) -> int:
    """``report``: pictures, fields, animation and masks of a run folder."""
    from dea_fenicsx.app.report import cmd_report as run

    return run(args)


def cmd_sweep(args) -> int:
    """``sweep voltage`` / ``sweep area``."""
    from dea_fenicsx.app import sweep

    run = {"voltage": sweep.cmd_sweep_voltage, "area": sweep.cmd_sweep_area}
    run = sweep_electrodes.command(args, run)
    try:
        return run(args)
    except NotImplementedError as err:
        if MPI.COMM_WORLD.rank == 0:
            print(f"dea-fenicsx: error: {err}", file=sys.stderr)
        return 2


COMMANDS.update(report=cmd_report, sweep=cmd_sweep)


def _expected() -> tuple[type[BaseException], ...]:
    """Bad input or a solver failure: one message, exit status 2 (``--debug``: traceback)."""
    from dea_fenicsx.levelset import LevelSetFileError
    from dea_fenicsx.linalg.clib import CBuildError  # solver.backend = "fast" without the C helpers
    from dea_fenicsx.optim import CheckpointError
    from dea_fenicsx.state import SolverDivergedError

    return (
        LevelSetFileError,
        SolverDivergedError,
        CheckpointError,
        OSError,
        runlock.RunFolderBusy,
        CBuildError,
    )


def _petsc_error() -> type[BaseException]:
    from petsc4py import PETSc

    return PETSc.Error


def _error(args, err: BaseException) -> int:
    """Print ``err`` on rank 0 (re-raise it with ``--debug``); exit status 2."""
    from dea_fenicsx.base.checkpoint import WriteError

    if args.debug:
        raise err
    comm = MPI.COMM_WORLD
    if comm.rank == 0:
        print(f"dea-fenicsx: error: {err}", file=sys.stderr, flush=True)
    if isinstance(err, WriteError) and comm.size > 1:
        # only rank 0 writes, so only it knows: the others wait for it in a collective
        # call, and would wait for ever
        comm.Abort(2)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dea-fenicsx`` console script."""
    logging.getLogger().setLevel(logging.WARNING)
    args = _parser().parse_args(argv)
    from dea_fenicsx.base import logs

    logs.configure(
        verbose=getattr(args, "verbose", False),
        quiet=getattr(args, "quiet", False),
        argv=sys.argv[1:] if argv is None else list(argv),
    )
    from dea_fenicsx.app.interrupt import Interrupted
    from dea_fenicsx.config import ConfigError

    try:
        return COMMANDS[args.command](args)
    except ConfigError as err:
        # matched before the other errors, whose modules load gmsh and DOLFINx: a refused
        # input or memory estimate comes back at once
        return _error(args, err)
    except _expected() as err:
        return _error(args, err)
    except _petsc_error() as err:  # e.g. a preconditioner that cannot factor the tangent
        if args.debug:
            raise
        from dea_fenicsx.config.petsc import petsc_reason

        if MPI.COMM_WORLD.rank == 0:
            print(
                f"dea-fenicsx: error: PETSc failed with error code {err.ierr} "
                f"({petsc_reason(err)}); check the [solver.petsc] options of the config "
                "(--debug shows PETSc's traceback)",
                file=sys.stderr,
            )
        return 2
    except Interrupted as err:  # optimize, sweep: their files are written (app.interrupt)
        from dea_fenicsx.app.interrupt import status_note

        if MPI.COMM_WORLD.rank == 0:
            print(f"dea-fenicsx: {err}{status_note()}", file=sys.stderr)
        return err.status
    except KeyboardInterrupt:  # a command that saves nothing on the way out
        if args.debug:
            raise
        if MPI.COMM_WORLD.rank == 0:
            print("dea-fenicsx: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
