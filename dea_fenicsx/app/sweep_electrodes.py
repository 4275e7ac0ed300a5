r"""Sweeps of a run with several electrodes: the workspace of an end point over the voltage
grid of two electrodes, and one electrode's voltage with the others held.

``sweep workspace RUN_DIR --steps N``: for the optimised and the intuitive design (sharp
electrodes on a mesh conforming to them, ``--smoothed``: the optimiser's own), the
end point's voltage-induced displacement :math:`u(p) - u_{pre}(p)` at every
:math:`(V_a, V_b)` of the :math:`(N+1)^2` grid over :math:`[0, V]^2` (``--to``, default each
electrode's largest load-case voltage), the other electrodes at 0. The *workspace* is the
set of positions reached; its area is that of the image of the grid's boundary (the
shoelace formula; the map is one-to-one on these grids). The states are continued along
the grid in a serpentine, each from its neighbour.

``sweep voltage RUN_DIR --electrode A``: electrode A from 0 to ``--to`` kV in ``--steps``
steps, the others at ``--hold NAME=KV`` (default 0), the end point's displacement of both
designs.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx.app import runlock
from dea_fenicsx.base import checkpoint, logs
from dea_fenicsx.config import Config, ConfigError, max_voltage_kV, petsc_files

# the state, the optimiser and the pictures (DOLFINx, matplotlib) are imported where they
# are used: the command line imports this module for its parsers

WORKSPACE_CSV = "sweep_workspace.csv"
WORKSPACE_PNG = "sweep_workspace.png"
WORKSPACE_JSON = "sweep_workspace.json"
ELECTRODE_CSV = "sweep_voltage_{}.csv"
#: ``sweep workspace --help``: the module's first paragraph as a terminal reads it.
WORKSPACE_HELP = (
    "For the optimised and the intuitive design (sharp electrodes on a mesh conforming to "
    "them; --smoothed: the optimiser's own), the end point's voltage-induced displacement "
    "u(p) - u_pre(p) at every (V_a, V_b) of the (N + 1) x (N + 1) grid over [0, V] x [0, V] "
    "(N: --steps; V: --to, default each electrode's largest load-case voltage), the other "
    "electrodes at 0. The workspace is the set of positions reached; its area is that of "
    "the image of the grid's boundary (the shoelace formula). The states are continued "
    "along the grid in a serpentine, each from its neighbour."
)


def end_point(cfg: Config, point_mm=None) -> int:
    """Index in ``cfg.targets`` of the end point: ``point_mm`` if given (a target point),
    else the first load case's first target."""
    if point_mm is None:
        return cfg.load_cases[0].targets[0]
    for i, t in enumerate(cfg.targets):
        if np.allclose(np.array(t.point) * 1e3, point_mm, atol=1e-9):
            return i
    known = sorted({tuple(round(c * 1e3, 6) for c in t.point) for t in cfg.targets})
    raise ConfigError(f"--point {list(point_mm)}: must be a target point, one of {known} mm")


def shoelace(ring: np.ndarray) -> float:
    """Area enclosed by a closed polygon ``(k, 2)`` (last point joined to the first)."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def boundary(pos: np.ndarray) -> np.ndarray:
    """The image of the voltage grid's boundary, counter-clockwise in (V_a, V_b)."""
    return np.vstack([pos[:, 0], pos[-1, 1:], pos[-2::-1, -1], pos[0, -2:0:-1]])


def _solve(state, voltages) -> None:
    from dea_fenicsx.state import SolverDivergedError

    volts = state.set_electrode_voltages(voltages)
    try:
        state.solve(volts)  # from the neighbour's state, else ramped
    except SolverDivergedError:
        state.solve(volts, warm=False)


def workspace(state, pair: tuple[int, int], to: tuple[float, float], steps: int, point: int):
    """End-point displacements (mm) of the design in ``state`` on the voltage grid, shape
    ``(N+1, N+1, 2)`` indexed ``[i, j]`` for ``(V_a[i], V_b[j])``. Collective."""
    n = len(state.cfg.electrodes)
    va, vb = (np.linspace(0.0, v, steps + 1) for v in to)
    pos = np.zeros((steps + 1, steps + 1, 2))
    for i in range(steps + 1):
        cols = range(steps + 1) if i % 2 == 0 else range(steps, -1, -1)
        for j in cols:
            volts = [0.0] * n
            volts[pair[0]], volts[pair[1]] = va[i], vb[j]
            _solve(state, volts)
            pos[i, j] = state.target_displacements()[point] * 1e3
    return pos


def design_state(opt, phis, sharp: bool):
    """The state to sweep a design in: sharp electrodes on a conforming mesh, else the
    optimiser's smoothed electrodes on its mesh. Collective."""
    if sharp:
        from dea_fenicsx.optim.verify import conforming_electrodes

        return conforming_electrodes(opt.cfg, opt.grid, phis, comm=opt.problem.state.comm)
    opt.problem.set_levelsets(list(phis))
    return opt.problem.state


def _folder(args):
    from dea_fenicsx.app import electrodes
    from dea_fenicsx.app.options import with_petsc
    from dea_fenicsx.app.report import read_config
    from dea_fenicsx.optim.analysis import Problem
    from dea_fenicsx.optim.optimizer import Optimizer

    run_dir = Path(args.run_dir)
    if not (run_dir / electrodes.LEVELSETS).is_file():
        raise FileNotFoundError(
            f"{run_dir / electrodes.LEVELSETS}: no design of several electrodes here (run "
            "'dea-fenicsx optimize' with a config that has [[electrodes]])"
        )
    # the config's PETSc files go to the output folder, as the single electrode's sweep's;
    # PETSc opens them as the problem is built, before the command locks the folder
    out = Path(args.out or run_dir)
    if MPI.COMM_WORLD.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    cfg = read_config(run_dir, args.config)
    cfg = with_petsc(petsc_files.placed(cfg, out), args.petsc, args.solver)
    if not cfg.electrodes:
        raise ConfigError(f"{run_dir}: its configuration has no [[electrodes]]")
    opt = Optimizer(Problem.build(cfg, MPI.COMM_WORLD))
    designs = {
        "optimized": electrodes.read_levelsets(run_dir / electrodes.LEVELSETS, cfg, opt.grid),
        "intuitive": opt.intuitive(),
    }
    return run_dir, cfg, opt, designs


def _index(cfg: Config, name: str, what: str) -> int:
    names = [e.name for e in cfg.electrodes]
    if name not in names:
        raise ConfigError(f"{what} {name}: must name an electrode, one of {', '.join(names)}")
    return names.index(name)


def held_voltages(cfg: Config, swept: int, items: list[str]) -> list[float]:
    """The electrodes' voltages (V) of ``sweep voltage --electrode``: ``--hold NAME=KV``
    ``items`` (kV), 0 for the others; the swept electrode (index ``swept``) at 0 here.

    Raises:
        ConfigError: an item not NAME=KV, a voltage out of range, an unknown name, the swept
            electrode or a name held twice (which value it ran at would be a guess).
    """
    held = [0.0] * len(cfg.electrodes)
    seen = set()
    for item in items:
        name, _, value = item.partition("=")
        try:
            kv = float(value)
        except ValueError:
            raise ConfigError(f"--hold {item}: must be NAME=KV") from None
        if not 0 <= kv <= max_voltage_kV():
            raise ConfigError(
                f"--hold {item}: the voltage must lie in [0, {max_voltage_kV():g}] kV"
            )
        i = _index(cfg, name, "--hold")
        if i == swept:
            raise ConfigError(f"--hold {item}: {name} is the swept electrode (--electrode)")
        if i in seen:
            raise ConfigError(f"--hold {item}: {name} is held twice")
        seen.add(i)
        held[i] = kv * 1e3
    return held


def _csv(header: list[str], rows: list[list]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()


def cmd_sweep_workspace(args) -> int:
    """``sweep workspace``: end-point workspace over two electrodes' voltage grid."""
    from dea_fenicsx.app import electrode_pictures

    comm = MPI.COMM_WORLD
    if args.steps < 1:
        raise ConfigError(f"--steps {args.steps}: must be at least 1")
    run_dir, cfg, opt, designs = _folder(args)
    out = Path(args.out or run_dir)
    names = [e.name for e in cfg.electrodes]
    chosen = args.electrodes.split(",") if args.electrodes else names[:2]
    if len(chosen) != 2 or len(set(chosen)) != 2:
        raise ConfigError(
            f"--electrodes {args.electrodes}: must name two electrodes of {', '.join(names)}"
        )
    pair = tuple(_index(cfg, c, "--electrodes") for c in chosen)
    top = [max(c.voltages[k] for c in cfg.load_cases) / 1e3 for k in pair]
    to = [args.to if args.to is not None else t for t in top]
    if not all(0 < v <= max_voltage_kV() for v in to):
        raise ConfigError(f"--to {args.to}: the voltages must lie in (0, {max_voltage_kV():g}] kV")
    point = end_point(cfg, args.point)
    with runlock.hold(out, comm):
        logs.log_to(out, comm)
        result = {"electrodes": chosen, "to_kV": to, "steps": args.steps}
        result["electrode_model"] = "smoothed" if args.smoothed else "sharp"
        rows = []
        curves = []
        for label, phis in designs.items():
            state = design_state(opt, phis, not args.smoothed)
            pos = workspace(state, pair, (to[0] * 1e3, to[1] * 1e3), args.steps, point)
            area = shoelace(boundary(pos))
            result[f"{label}_area_mm2"] = area
            curves.append((label, pos, area))
            va, vb = (np.linspace(0.0, v, args.steps + 1) for v in to)
            rows += [
                [label, va[i], vb[j], *pos[i, j]]
                for i in range(args.steps + 1)
                for j in range(args.steps + 1)
            ]
        ref = result["intuitive_area_mm2"]
        result["improvement_percent"] = 100 * (result["optimized_area_mm2"] - ref) / ref
        result["end_point_mm"] = [c * 1e3 for c in cfg.targets[point].point]
        if comm.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
            header = ["design", f"V_{chosen[0]}_kV", f"V_{chosen[1]}_kV", "ux_mm", "uy_mm"]
            checkpoint.write_text(out / WORKSPACE_CSV, _csv(header, rows))
            checkpoint.write_json(out / WORKSPACE_JSON, result)
            electrode_pictures.workspace_png(
                curves,
                out / WORKSPACE_PNG,
                f"{cfg.name}: workspace of the end point, {chosen[0]} and {chosen[1]} "
                f"at 0-{max(to):g} kV",
            )
            if not args.quiet:
                print(
                    f"{cfg.name}: workspace area intuitive {ref:.3f} mm^2, optimized "
                    f"{result['optimized_area_mm2']:.3f} mm^2 "
                    f"({result['improvement_percent']:+.1f} %)"
                )
                print(f"files in {out}/: {WORKSPACE_CSV} {WORKSPACE_PNG} {WORKSPACE_JSON}")
    return 0


def cmd_sweep_electrode(args) -> int:
    """``sweep voltage --electrode NAME`` of a run with several electrodes."""
    from dea_fenicsx.state import SolverDivergedError

    comm = MPI.COMM_WORLD
    run_dir, cfg, opt, designs = _folder(args)
    out = Path(args.out or run_dir)
    k = _index(cfg, args.electrode, "--electrode")
    held = held_voltages(cfg, k, args.hold or [])
    if args.steps < 1:
        raise ConfigError(f"--steps {args.steps}: must be at least 1")
    if not 0 < args.to <= max_voltage_kV():
        raise ConfigError(f"--to {args.to}: must lie in (0, {max_voltage_kV():g}] kV")
    point = end_point(cfg, getattr(args, "point", None))
    volts = np.linspace(0.0, args.to, args.steps + 1)
    table = {}
    with runlock.hold(out, comm):
        logs.log_to(out, comm)
        for label, phis in designs.items():
            state = design_state(opt, phis, not args.smoothed)
            reached = []
            for v in volts:
                voltages = list(held)
                voltages[k] = v * 1e3
                try:
                    _solve(state, voltages)
                except SolverDivergedError:  # the branch ended: the rest stays empty
                    break
                reached.append(state.target_displacements()[point] * 1e3)
            table[label] = reached
        # the held electrodes' voltages in every row: the file is named by the swept one
        # alone, and another --hold writes the same file
        others = [(e.name, held[i] * 1e-3) for i, e in enumerate(cfg.electrodes) if i != k]
        rows = []
        for i, v in enumerate(volts):
            cells = [v, *(kv for _, kv in others)]
            for label in designs:
                r = table[label]
                cells += list(r[i]) if i < len(r) else ["", ""]
            rows.append(cells)
        if comm.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
            header = ["voltage_kV"] + [f"V_{name}_kV" for name, _ in others]
            header += [f"{d}_{c}_mm" for d in designs for c in ("ux", "uy")]
            path = out / ELECTRODE_CSV.format(args.electrode)
            checkpoint.write_text(path, _csv(header, rows))
            if not args.quiet:
                print(f"files in {out}/: {path.name}")
    return 0


def add_parsers(sweeps, voltage, solver_options, comfort) -> None:
    """``sweep workspace`` under ``sweeps`` and the several-electrode options of
    ``sweep voltage`` (the parser ``voltage``)."""
    voltage.add_argument(
        "--electrode", metavar="NAME", help="several electrodes: sweep this one's voltage"
    )
    voltage.add_argument(
        "--hold", nargs="*", metavar="NAME=KV", help="with --electrode: the others' voltages (0)"
    )
    voltage.add_argument(
        "--smoothed",
        action="store_true",
        help="with --electrode: the optimiser's smoothed electrodes, not sharp ones",
    )
    w = sweeps.add_parser(
        "workspace",
        help="end-point workspace over the voltage grid of two electrodes",
        description=WORKSPACE_HELP,
        epilog="example:\n  dea-fenicsx sweep workspace runs/positioner --steps 6",
    )
    w.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder of 'optimize'")
    w.add_argument("--steps", type=int, default=6, metavar="N", help="grid steps (default 6)")
    w.add_argument("--to", type=float, metavar="KV", help="largest voltage (default: cases')")
    w.add_argument("--electrodes", metavar="A,B", help="the two electrodes (default: first two)")
    w.add_argument(
        "--point", type=float, nargs=2, metavar=("X", "Y"), help="end point (mm): a target"
    )
    w.add_argument(
        "--smoothed",
        action="store_true",
        help="the optimiser's smoothed electrodes on its mesh (default: sharp, conforming mesh)",
    )
    w.add_argument("--out", type=Path, metavar="DIR", help="output folder (default RUN_DIR)")
    w.add_argument("--config", metavar="CASE", help="case or TOML (default RUN_DIR/config.json)")
    solver_options(w)
    comfort(w)


def command(args, single: dict):
    """The function that runs ``sweep`` (``single``: the single-electrode sweeps by name)."""
    if args.sweep_command == "workspace":
        return cmd_sweep_workspace
    if args.sweep_command != "voltage":
        return single[args.sweep_command]
    if args.electrode:
        return cmd_sweep_electrode
    # without --electrode they would be ignored: the user would read a sweep they did not ask
    for flag, given in (("--hold", args.hold is not None), ("--smoothed", args.smoothed)):
        if given:
            raise ConfigError(f"sweep voltage {flag}: only with --electrode NAME")
    if (Path(args.run_dir) / "levelsets.npz").is_file():
        raise ConfigError(
            f"{args.run_dir} holds a design of several electrodes: sweep one electrode's "
            "voltage with --electrode NAME (the others at --hold NAME=KV, default 0)"
        )
    return single["voltage"]
