"""The command line's arguments: ``parser()`` and one builder per subcommand."""

from __future__ import annotations

import argparse
from pathlib import Path

from dea_fenicsx.app import sweep_electrodes
from dea_fenicsx.app.options import petsc_arguments, solver_options
from dea_fenicsx.config import BUILTIN_CASES, SCHEMA

CASE_HELP = f"a built-in case ({', '.join(BUILTIN_CASES)}) or a TOML config file"
EXAMPLES = {
    "solve": "dea-fenicsx solve case1 --voltage 6 --json\n"
    "  mpirun -n 2 dea-fenicsx solve my_case.toml --design run/levelset.npz --out run\n"
    "  dea-fenicsx solve case1 --sharp --design runs/case1/levelset.npz\n"
    "  dea-fenicsx solve case1 --mask runs/case1/mask.dxf --json",
    "optimize": "dea-fenicsx optimize case1 --out runs/case1\n"
    "  mpirun -n 2 dea-fenicsx optimize case2 --out runs/case2 --max-iter 300 --resume",
    "sweep": "dea-fenicsx sweep voltage runs/case1 --to 8 --steps 16\n"
    "  dea-fenicsx sweep area case1 --fractions 0.2:0.5:0.05 --out runs/area",
    "report": "dea-fenicsx report runs/case1",
    "bench": "dea-fenicsx bench --mesh 40 160 --iterations 10 --json bench.json",
}


class _RankZeroParser(argparse.ArgumentParser):
    """An argument parser whose usage, help and errors only rank 0 prints: under ``mpirun``
    every rank parses the same command line (each exits alike, with status 2 on an
    error), and each printed them."""

    def _print_message(self, message: str, file=None) -> None:
        from mpi4py import MPI

        if MPI.COMM_WORLD.rank == 0:
            super()._print_message(message, file)


def parser() -> argparse.ArgumentParser:
    """The command line's argument parser: every subcommand and its options."""
    p = _RankZeroParser(
        prog="dea-fenicsx",
        description="Electrode design of dielectric elastomer actuators on FEniCSx.",
        epilog="example: " + EXAMPLES["solve"],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    from dea_fenicsx import __version__

    p.add_argument("--version", action="version", version=f"dea-fenicsx {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for add in (_solve_parser, _optimize_parser, _report_parser, _sweep_parsers, _bench_parser):
        add(sub)
    return p


def _solve_parser(sub) -> None:
    """``solve``: one design at one voltage."""
    s = sub.add_parser(
        "solve",
        help="voltage-induced displacement of one electrode design",
        description="Solve the prestretched membrane at the design voltage for one electrode "
        "design and report the voltage-induced displacement of the target points (mm).",
        epilog="examples:\n  " + EXAMPLES["solve"],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument("case", help=CASE_HELP)
    s.add_argument(
        "--design",
        default="intuitive",
        help="'intuitive' (the case's intuitive design) or a levelset.npz file",
    )
    s.add_argument(
        "--sharp",
        action="store_true",
        help="also the sharp value: the design's mask (prestretched) written, read back, "
        "meshed conforming and solved, as optimize scores it (objective_sharp_mm, "
        "mask_check; mask.dxf in --out), and its level-set contour on a conforming mesh",
    )
    s.add_argument(
        "--mask",
        type=Path,
        metavar="DXF",
        help="solve a mask DXF (ELECTRODE, HOLES and FRAME layers, or ELECTRODE_<name> and "
        "HOLES_<name> per electrode; e.g. a run's mask.dxf) on a mesh of the membrane "
        "conforming to its polygons: objective_sharp_mm and mask_check",
    )
    s.add_argument("--voltage", type=float, metavar="KV", help="voltage (kV)")
    s.add_argument("--mesh", type=int, metavar="N", help="elements per side")
    s.add_argument(
        "--json",
        nargs="?",
        const="-",
        metavar="FILE",
        help="write the result as JSON to FILE (stdout without FILE)",
    )
    s.add_argument("--out", type=Path, metavar="DIR", help="write XDMF fields and a PNG to DIR")
    s.add_argument(
        "--critical",
        action="store_true",
        help="also continue in voltage from the design voltage to the end of the equilibrium "
        "branch: critical_voltage_kV (to 0.01 kV), limit_point and the smallest tangent "
        "eigenvalue along the path",
    )
    s.add_argument(
        "--critical-step", type=float, default=0.5, metavar="KV", help="its step (kV, 0.5)"
    )
    s.add_argument(
        "--history",
        metavar="SPEC",
        action="append",
        help="a viscoelastic material in time under a voltage history: step:KV, "
        "ramp:KV:RISE_S, sine:KV:FREQ_HZ or a CSV of (t in s, kV); with [[electrodes]] "
        "NAME=SPEC, once per electrode driven; writes each target's displacement against "
        "time (history.csv, history.png in --out)",
    )
    s.add_argument("--until", type=float, default=10.0, metavar="S", help="end time (s, 10)")
    s.add_argument("--dt", type=float, default=0.1, metavar="S", help="time step (s, 0.1)")
    s.add_argument(
        "--hold",
        type=float,
        default=None,
        metavar="S",
        help="with --history: the prestretch held this long before t = 0 (s; default: fully "
        "relaxed)",
    )
    s.add_argument(
        "--fields-at",
        metavar="T,...",
        help="with --history and --out: the fields at these times (s, the nearest step) in "
        "fields.xdmf, a time series",
    )
    solver_options(s)
    _comfort(s)


def _optimize_parser(sub) -> None:
    """``optimize``: the design loop of a case."""
    o = sub.add_parser(
        "optimize",
        help="optimise the electrode pattern of a case",
        description="Level-set topology optimisation of the electrode pattern: maximise the "
        "voltage-induced directional displacement of the targets at a fixed area fraction. "
        "Writes history.csv, levelset.npz, result.json and checkpoint.npz to DIR.",
        epilog="examples:\n  " + EXAMPLES["optimize"],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    o.add_argument("case", help=CASE_HELP)
    o.add_argument("--out", type=Path, metavar="DIR", help="run folder (default runs/CASE)")
    o.add_argument("--max-iter", type=int, metavar="N", help="maximum iterations")
    o.add_argument("--mesh", type=int, metavar="N", help="elements per side")
    o.add_argument("--grid", type=int, metavar="N", help="level-set grid nodes per side")
    o.add_argument(
        "--levels",
        type=int,
        nargs="+",
        metavar="N",
        help="coarse to fine: increasing mesh sizes (optimization.levels; grid 2 N + 1 each, "
        "not with --mesh or --grid)",
    )
    o.add_argument("--area-fraction", type=float, metavar="F", help="electrode area fraction")
    o.add_argument("--voltage", type=float, metavar="KV", help="voltage (kV)")
    o.add_argument(
        "--resume",
        action="store_true",
        help="continue from DIR/checkpoint.npz (from DIR/checkpoint.prev.npz if it is damaged)",
    )
    o.add_argument(
        "--starts",
        type=int,
        metavar="K",
        help="initial designs tried (default optimization.starts): the holes lattice, the "
        "same-area intuitive design, the holes lattice with a coarse first phase "
        "(design.feature_continuation = 8), other hole lattices; the best sharp design is "
        "kept (checkpoints in DIR/starts/<i>)",
    )
    o.add_argument(
        "--area-constraint",
        choices=SCHEMA["optimization"]["area_constraint"][2],
        help="area = f or area <= f (default optimization.area_constraint)",
    )
    o.add_argument(
        "--no-report",
        action="store_true",
        help="skip pictures, field maps, animation and masks (make them later with report)",
    )
    o.add_argument(
        "--no-verify", action="store_true", help="skip the conforming-mesh check of the result"
    )
    solver_options(o)
    _comfort(o)


def _bench_parser(sub) -> None:
    """``bench``: seconds per optimisation iteration, or the quality benchmark."""
    b = sub.add_parser(
        "bench",
        help="time the optimisation iteration (JSON)",
        description="Run optimisation iterations of a case (default case1) at each mesh size "
        "after an untimed warm-up and print JSON: cells, dofs, median and minimum seconds per "
        "iteration and its median split (state solve with mean SNES iterations, adjoint, "
        "gradient/projection, level-set update, I/O), and the MPI size. Works under mpirun.",
        epilog="examples:\n  " + EXAMPLES["bench"],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    b.add_argument(
        "--mesh",
        type=int,
        nargs="+",
        default=[40],
        metavar="N",
        help="elements per side, one benchmark each (default 40)",
    )
    b.add_argument("--grid", type=int, metavar="N", help="level-set grid nodes per side")
    b.add_argument(
        "--iterations",
        type=int,
        default=10,
        metavar="K",
        help="timed iterations per mesh (default 10)",
    )
    b.add_argument(
        "--warmup",
        type=int,
        default=2,
        metavar="W",
        help="untimed iterations before them (default 2)",
    )
    b.add_argument("--case", default="case1", help=CASE_HELP)
    b.add_argument(
        "--time-steps",
        type=int,
        nargs="+",
        metavar="N",
        help="instead: a viscoelastic Case I's march (4 kV step, to 1 s) in N steps and its "
        "adjoint, against Case I's iteration at --mesh",
    )
    b.add_argument(
        "--startup",
        action="store_true",
        help="also time 'dea-fenicsx solve CASE' in a fresh process (serial)",
    )
    b.add_argument(
        "--diagonal",
        choices=SCHEMA["mesh"]["diagonal"][2],
        help="triangle diagonals of the mesh (default: the case's mesh.diagonal; "
        "'right' is two triangles per square)",
    )
    petsc_arguments(b)
    _quality_arguments(b)
    b.add_argument("--json", metavar="FILE", help="also write the JSON to FILE")


def _quality_arguments(b: argparse.ArgumentParser) -> None:
    """``bench --quality`` and its settings."""
    b.add_argument(
        "--quality",
        action="store_true",
        help="instead of timing: optimise Cases I-III and generated cases in both area modes "
        "and compare with the intuitive designs, sharp electrodes on conforming meshes",
    )
    b.add_argument(
        "--cases",
        nargs="*",
        metavar="CASE",
        help="--quality: built-in cases or TOML files (default case1 case2 case3)",
    )
    b.add_argument(
        "--generated",
        type=int,
        metavar="N",
        help="--quality: seeded random cases (1-4 targets, f in [0.3, 0.6]; default 6)",
    )
    b.add_argument("--seed", type=int, help="--quality: first seed (default 0)")
    b.add_argument(
        "--modes",
        nargs="+",
        choices=SCHEMA["optimization"]["area_constraint"][2],
        help="--quality: area-constraint modes (default both)",
    )


def _comfort(parser: argparse.ArgumentParser) -> None:
    """``--quiet`` and ``--verbose`` of a subcommand (console only; run.log gets everything)."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="no progress bar, warnings only")
    g.add_argument(
        "-v", "--verbose", action="store_true", help="more detail (files written, timings)"
    )


def _report_parser(sub) -> None:
    """``report``: the pictures, fields and masks of a run folder (``app.report``)."""
    from dea_fenicsx.app.options import REPORT_PARTS as PARTS

    fmt = argparse.RawDescriptionHelpFormatter
    r = sub.add_parser(
        "report",
        help="regenerate pictures, field maps, animation and masks of a run folder",
        description="Regenerate everything 'optimize' draws, from the files of a run folder "
        "(levelset.npz, history.csv, snapshots.npz, config.json): pattern.png (reference and "
        "prestretched configuration), deformed.png (optimised vs intuitive at the design "
        "voltage), fields.png + fields.xdmf (strain, stress, true field maps), history.png, "
        "evolution.gif + evolution.mp4, mask.svg + mask.dxf (mm); with several electrodes "
        "fields_<load case>.png + .xdmf per load case.",
        epilog="examples:\n  " + EXAMPLES["report"] + "\n  dea-fenicsx report runs/case1 "
        "--only mask --min-feature 0.5\n  dea-fenicsx report runs/case1 --only mask --reference",
        formatter_class=fmt,
    )
    r.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder of 'optimize'")
    r.add_argument("--only", nargs="+", choices=PARTS, metavar="PART", help=f"any of {PARTS}")
    r.add_argument(
        "--reference",
        action="store_true",
        help="mask in the reference configuration "
        "(default: prestretched, where the electrode is painted)",
    )
    r.add_argument(
        "--min-feature",
        type=float,
        default=0.0,
        metavar="MM",
        help="mask: remove electrode parts and gaps narrower than MM (mask configuration)",
    )
    r.add_argument("--config", metavar="CASE", help="case or TOML (default RUN_DIR/config.json)")
    solver_options(r)
    _comfort(r)


def _sweep_parsers(sub) -> None:
    """``sweep voltage|area`` (``app.sweep``; with several electrodes ``app.sweep_electrodes``)."""
    fmt = argparse.RawDescriptionHelpFormatter
    w = sub.add_parser(
        "sweep",
        help="voltage sweep of a run, or one optimisation per area fraction",
        description="Parameter sweeps: 'sweep voltage' (Fig. 10) and 'sweep area' (Fig. 5).",
        epilog="examples:\n  " + EXAMPLES["sweep"],
        formatter_class=fmt,
    )
    ws = w.add_subparsers(dest="sweep_command", required=True)
    v = ws.add_parser(
        "voltage",
        help="directional displacement and improvement alpha from 0 to --to kV",
        description="Solve the optimised design of RUN_DIR and its intuitive counterpart at "
        "N+1 voltages from 0 to KV; stop a design cleanly at its last converged voltage when "
        "the membrane loses stability, then continue it to the end of its branch (critical "
        "voltage to 0.01 kV). Writes sweep_voltage.csv (voltage_kV, optimized_mm, intuitive_mm, "
        "alpha_percent, optimized_min_eigenvalue, intuitive_min_eigenvalue: the smallest "
        "tangent eigenvalue, N/m^3), sweep_voltage.png and sweep_voltage.json.",
        epilog="example:\n  dea-fenicsx sweep voltage runs/case1 --to 8 --steps 16",
        formatter_class=fmt,
    )
    v.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder of 'optimize'")
    v.add_argument("--to", type=float, default=8.0, metavar="KV", help="last voltage (default 8)")
    v.add_argument("--steps", type=int, default=16, metavar="N", help="voltage steps (default 16)")
    v.add_argument("--out", type=Path, metavar="DIR", help="output folder (default RUN_DIR)")
    v.add_argument("--config", metavar="CASE", help="case or TOML (default RUN_DIR/config.json)")
    solver_options(v)
    _comfort(v)
    sweep_electrodes.add_parsers(ws, v, solver_options, _comfort)
    a = ws.add_parser(
        "area",
        help="one optimisation per area fraction (Fig. 5)",
        description="Optimise CASE once per area fraction and tabulate/plot the objective.",
        epilog="example:\n  dea-fenicsx sweep area case1 --fractions 0.2:0.5:0.05 --out runs/area",
        formatter_class=fmt,
    )
    a.add_argument("case", help=CASE_HELP)
    a.add_argument(
        "--fractions",
        default="0.2:0.5:0.05",
        metavar="A:B:STEP",
        help="area fractions, start:stop:step (inclusive) or a comma list",
    )
    a.add_argument("--out", type=Path, metavar="DIR", help="output folder")
    a.add_argument("--max-iter", type=int, metavar="N", help="maximum iterations per run")
    a.add_argument("--mesh", type=int, metavar="N", help="elements per side")
    a.add_argument(
        "--resume", action="store_true", help="continue each fraction's run from its checkpoint"
    )
    solver_options(a)
    _comfort(a)
