"""The solver options of the commands that solve: ``--petsc KEY=VALUE`` (PETSc options
over the config's ``[solver.petsc]``, checked by PETSc: ``config.petsc``) and ``--solver
KEY=VALUE`` (the state solver's strategies over its ``[solver]`` keys), ``--force``, and
``solve --json``'s output.

Imports: argparse and ``dea_fenicsx.config`` only (no DOLFINx), so that the parser (and
``--help``) need not import the modules that draw; hence ``REPORT_PARTS`` here too.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

#: What ``report --only`` can draw of a run (``app.report``, ``app.electrodes``).
REPORT_PARTS = ("pattern", "deformed", "fields", "history", "animation", "mask")
#: The parts that show an equilibrium, which a design for a time (``[time]``) is not for.
EQUILIBRIUM_PARTS = ("deformed", "fields")


def parse_options(items: list[str] | None, flag: str = "--petsc") -> dict:
    """``KEY=VALUE`` strings (PETSc options without prefix or dash) as a dict."""
    from dea_fenicsx.config import ConfigError

    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip().lstrip("-")
        if not key:
            raise ConfigError(f"{flag} {item!r}: expected KEY=VALUE")
        out[key] = value if sep else ""
    return out


def petsc_arguments(parser: argparse.ArgumentParser) -> None:
    """``--petsc KEY=VALUE ...`` and ``--solver KEY=VALUE ...``."""
    parser.add_argument(
        "--petsc",
        nargs="+",
        metavar="KEY=VALUE",
        help="PETSc options without prefix over the config's [solver.petsc], checked by "
        "PETSc like it, e.g. pc_type=cholesky pc_factor_mat_solver_type=mumps",
    )
    parser.add_argument(
        "--solver",
        nargs="+",
        metavar="KEY=VALUE",
        help="the state solver's own strategies over the config's [solver] keys, e.g. "
        "warm_anderson=0 warm_atol=1e-10",
    )


def solver_options(parser: argparse.ArgumentParser) -> None:
    """``--petsc``, ``--solver`` and ``--force`` of a command that solves."""
    petsc_arguments(parser)
    parser.add_argument(
        "--force",
        action="store_true",
        help="run even if the estimated peak memory exceeds the memory available",
    )


def with_solver(cfg, items: list[str] | None):
    """``cfg`` with the ``--solver KEY=VALUE`` strategies over its ``[solver]`` keys.

    Raises:
        ConfigError: a malformed item, an unknown key or a bad value, naming ``--solver``.
    """
    from dea_fenicsx import config
    from dea_fenicsx.config.petsc import strategy_values

    if not items:
        return cfg
    try:
        values = strategy_values(parse_options(items, "--solver"), where="--solver ")
    except config.ConfigError as err:
        raise config.ConfigError(str(err).replace("config key '--solver ", "'--solver ")) from None
    return config.replace(cfg, strategies={**cfg.strategies, **values})


def with_petsc(cfg, items: list[str] | None, solver: list[str] | None = None):
    """``cfg`` with the ``--petsc`` options added to its ``solver.petsc`` table (and the
    ``--solver`` strategies over its ``[solver]`` keys, ``with_solver``).

    Raises:
        ConfigError: a malformed item or a value PETSc refuses, naming the ``--petsc``
            option (``config.check_petsc_options``; options PETSc does not use are
            reported when the state has set its solvers up).
    """
    from dea_fenicsx import config

    cfg = with_solver(cfg, solver)
    if not items:
        return cfg
    from dea_fenicsx.config import petsc_files

    # the user's own options: the files they name as typed, from the working directory
    options = petsc_files.as_typed(parse_options(items))
    try:
        # also moves the state's strategies given by their old names to their [solver] keys
        return config.replace(cfg, petsc_options={**cfg.petsc_options, **options})
    except config.ConfigError as err:
        # the config's wording names the table; here the option came from the command line
        text = str(err)
        for name in options:
            text = text.replace(f"config key 'solver.petsc.{name}'", f"'--petsc {name}'")
            text = text.replace(f"solver.petsc.{name}", f"--petsc {name}")
        raise config.ConfigError(text) from None


def json_output(args: argparse.Namespace, record: dict) -> bool:
    """``solve --json [FILE]``: the record as JSON on stdout (``-``) or in FILE (call on
    rank 0); returns whether the text lines are printed too (not with JSON on stdout)."""
    text = json.dumps(record, indent=2)
    if args.json == "-":
        print(text)
    elif args.json:
        Path(args.json).write_text(text + "\n")
    return args.json != "-"
