"""Checks of the PETSc options of ``solver.petsc`` (and ``--petsc``): known names, types
and values with a did-you-mean; the state solver's own switches (``STATE_OPTIONS``),
which are read from the same options database.
"""

from __future__ import annotations

import math
import re
from typing import Any

from dea_fenicsx.config.schema import _IDENT_RE, ConfigError, _fail, _show, _suggest

# -- PETSc options ---------------------------------------------------------------------
# Known options: name -> (kind, lower bound or choices). Unknown names pass through to
# PETSc unless they are close to a known one (then they are a typo: did-you-mean).
_LINESEARCH = ("bt", "basic", "none", "l2", "cp", "nleqerr")
_MAT_SOLVERS = {
    "mumps": "mumps",
    "superlu": "superlu",
    "superlu_dist": "superlu_dist",
    "umfpack": "suitesparse",
    "cholmod": "suitesparse",
    "klu": "suitesparse",
    "mkl_pardiso": "mkl_pardiso",
    "strumpack": "strumpack",
    "pastix": "pastix",
    "petsc": None,
}
PETSC_OPTIONS: dict[str, tuple[str, Any]] = {
    **{
        k: ("int", lo)
        for k, lo in {
            "snes_max_it": 1,
            "snes_max_funcs": 1,
            "snes_max_fail": 0,
            "snes_max_linear_solve_fail": 0,
            "snes_lag_jacobian": -2,
            "snes_lag_preconditioner": -2,
            "snes_linesearch_max_it": 0,
            "snes_linesearch_order": 0,
            "snes_ngmres_m": 1,
            "snes_qn_m": 1,
            "ksp_max_it": 1,
            "ksp_gmres_restart": 1,
            "pc_factor_levels": 0,
            "pc_asm_overlap": 0,
            "pc_gasm_overlap": 0,
        }.items()
    },
    **{
        k: ("real", lo)
        for k, lo in {
            "snes_rtol": 0.0,
            "snes_atol": 0.0,
            "snes_stol": 0.0,
            "snes_trtol": 0.0,
            "snes_divergence_tolerance": None,
            "snes_linesearch_damping": 0.0,
            "snes_linesearch_minlambda": 0.0,
            "snes_linesearch_maxstep": 0.0,
            "snes_linesearch_alpha": 0.0,
            "snes_linesearch_rtol": 0.0,
            "snes_linesearch_atol": 0.0,
            "snes_linesearch_ltol": 0.0,
            "ksp_rtol": 0.0,
            "ksp_atol": 0.0,
            "ksp_dtol": 0.0,
            "pc_factor_shift_amount": 0.0,
        }.items()
    },
    **{
        k: ("bool", None)
        for k in (
            "snes_ksp_ew",
            "snes_force_iteration",
            "snes_mf",
            "snes_mf_operator",
            "snes_fd",
            "snes_fd_color",
            "ksp_initial_guess_nonzero",
        )
    },
    **{
        k: ("viewer", None)
        for k in (
            "snes_monitor",
            "snes_view",
            "snes_converged_reason",
            "snes_linesearch_monitor",
            "ksp_monitor",
            "ksp_monitor_true_residual",
            "ksp_view",
            "ksp_converged_reason",
        )
    },
    "snes_type": ("type", "SNES"),
    "ksp_type": ("type", "KSP"),
    "pc_type": ("type", "PC"),
    "snes_linesearch_type": ("choice", _LINESEARCH),
    "pc_factor_mat_solver_type": ("choice", tuple(_MAT_SOLVERS)),
    # the subdomain solver of several ranks (``dea_fenicsx.linalg.schur``, lower case to compare)
    "pc_python_type": ("choice", ("dea_fenicsx.linalg.schur.subdomaincholesky",)),
    "pc_factor_mat_ordering_type": (
        "choice",
        ("natural", "nd", "1wd", "rcm", "qmd", "rowlength", "wbm", "spectral", "amd"),
    ),
    "pc_factor_shift_type": ("choice", ("none", "nonzero", "positive_definite", "inblocks")),
    "ksp_norm_type": (
        "choice",
        ("default", "none", "preconditioned", "unpreconditioned", "natural"),
    ),
    "snes_error_if_not_converged": ("refused", None),
    "ksp_error_if_not_converged": ("refused", None),
}
_PETSC_FAMILIES = (
    (re.compile(r"^mat_mumps_icntl_\d+$"), "int"),
    (re.compile(r"^mat_mumps_cntl_\d+$"), "real"),
)
_INT_RE = re.compile(r"^[+-]?\d+$")
_BOOL_WORDS = ("true", "false", "yes", "no", "on", "off", "1", "0")


def _petsc_types(kind: str) -> list[str]:
    """Types of a PETSc object class that this PETSc build can create."""
    from petsc4py import PETSc

    cls = getattr(PETSc, kind)
    names = sorted(
        v for k, v in vars(cls.Type).items() if not k.startswith("_") and isinstance(v, str)
    )
    # a python PC only with this package's context (``pc_python_type``), no shell objects
    return [n for n in names if n != "shell" and (n != "python" or kind == "PC")]


def _petsc_type_ok(kind: str, name: str) -> bool:
    from petsc4py import PETSc

    obj = getattr(PETSc, kind)().create(PETSc.COMM_SELF)
    try:
        obj.setType(name)
        return True
    except PETSc.Error:
        return False
    finally:
        obj.destroy()


# PETSc viewer types, the first field of a viewer option's value (``ascii:monitor.txt``)
_VIEWERS = ("ascii", "binary", "draw", "socket", "hdf5", "vtk", "string", "glvis")


def _known_options() -> dict[str, tuple[str, Any]]:
    """``PETSC_OPTIONS`` plus the state solver's own switches (``STATE_OPTIONS``), which
    are read from the same options database."""
    extra = {}
    for name, default in STATE_OPTIONS.items():
        if isinstance(default, bool):
            extra[name] = ("bool", None)
        elif isinstance(default, int):
            extra[name] = ("int", 0)
        elif isinstance(default, float):
            extra[name] = ("real", 0.0)
    return {**PETSC_OPTIONS, **extra}


def _check_petsc_value(key: str, name: str, value: Any, known: dict | None = None) -> None:
    kind, arg = (known or PETSC_OPTIONS).get(name, (None, None))
    for pattern, family in _PETSC_FAMILIES:
        if pattern.match(name):
            kind, arg = family, None
    if not isinstance(value, str | int | float | bool):
        _fail(key, value, "must be a string, number or boolean (a PETSc option value)")
    if isinstance(value, float) and not math.isfinite(value):
        _fail(key, value, "must be finite")
    if kind == "int":
        ok = (isinstance(value, int) and not isinstance(value, bool)) or (
            isinstance(value, str) and _INT_RE.match(value.strip())
        )
        if not ok or (arg is not None and int(value) < arg):
            bound = f" >= {arg}" if arg is not None else ""
            _fail(key, value, f"must be an integer{bound} (PETSc option -{name})")
    elif kind == "real":
        try:
            number = float(value) if not isinstance(value, bool) else math.nan
        except ValueError:
            number = math.nan
        if not math.isfinite(number) or (arg is not None and number < arg):
            bound = f" >= {arg:g}" if arg is not None else ""
            _fail(key, value, f"must be a finite number{bound} (PETSc option -{name})")
    elif kind == "bool":
        ok = isinstance(value, bool) or (isinstance(value, str) and value.lower() in _BOOL_WORDS)
        if not ok:
            _fail(key, value, f"must be true or false (PETSc option -{name})")
    elif kind == "viewer":
        if not isinstance(value, bool | str):
            _fail(key, value, f"must be true, false or a PETSc viewer string (-{name})")
        if isinstance(value, str) and value.split(":")[0].lower() not in ("", *_VIEWERS):
            _fail(
                key,
                value,
                f"must be a PETSc viewer string 'type[:file[:format]]' with type one of "
                f"{list(_VIEWERS)}, or empty for standard output (-{name})",
            )
    elif kind in ("type", "choice"):
        choices = _petsc_types(arg) if kind == "type" else list(arg)
        text = value.lower() if isinstance(value, str) else value
        ok = text in choices and (kind == "choice" or _petsc_type_ok(arg, text))
        if ok and name == "pc_factor_mat_solver_type" and _MAT_SOLVERS[text] is not None:
            from petsc4py import PETSc

            if not PETSc.Sys.hasExternalPackage(_MAT_SOLVERS[text]):
                _fail(key, value, f"must be a solver of this PETSc build, which has no {text}")
        if not ok:
            _fail(key, value, f"must be one of {choices}{_suggest(str(value), choices)}")
    elif kind == "refused":
        _fail(
            key,
            value,
            "is not supported: divergence must come back to the solver, which halves the "
            "voltage step and keeps the last converged state",
        )


def _edits(a: str, b: str) -> int:
    """Levenshtein distance of two strings."""
    row = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        prev, row[0] = row[0], i
        for j, cb in enumerate(b, 1):
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (ca != cb))
    return row[-1]


def check_petsc_options(prefix: str, options: dict[str, Any]) -> None:
    """Validate PETSc option names (typos, prefixes, dashes) and the values of known ones.

    Raises:
        ConfigError: naming ``solver.prefix`` or ``solver.petsc.<option>``.
    """
    if not isinstance(prefix, str) or not (prefix == "" or _IDENT_RE.match(prefix)):
        _fail("solver.prefix", prefix, "must be a PETSc options prefix: letters, digits, '_'")
    table = _known_options() if options else PETSC_OPTIONS
    known = list(table)
    for name, value in options.items():
        key = f"solver.petsc.{name}"
        if not isinstance(name, str) or not _IDENT_RE.match(name):
            hint = " without the leading '-'" if str(name).startswith("-") else ""
            _fail(
                key, value, f"the option name must be letters, digits and '_'{hint}, e.g. snes_rtol"
            )
        if prefix and name.startswith(prefix) and name[len(prefix) :] in PETSC_OPTIONS:
            _fail(
                key,
                value,
                f"must be written without the prefix '{prefix}' (solver.prefix adds it): "
                f"{name[len(prefix) :]}",
            )
        # a nonlinear preconditioner's options are the SNES options under ``npc_``
        sub = "npc_" if name.startswith("npc_snes_") else ""
        name = name[len(sub) :]
        known_name = name in table or any(p.match(name) for p, _ in _PETSC_FAMILIES)
        if not known_name:
            # a near miss of a known option is a typo (PETSc would silently ignore it)
            near = [k for k in known if len(name) >= 6 and _edits(name, k) <= 2]
            best = min(near, key=lambda k: _edits(name, k)) if near else None
            hint = f" (did you mean '{sub}{best}'?)" if best else ""
            hint = hint or _suggest(name, known, cutoff=0.88)
            if hint:
                raise ConfigError(f"unknown PETSc option '{key}' = {_show(value)}{hint}")
        _check_petsc_value(key, name, value, table)


# Options of the state solver (``dea_fenicsx.state``) read from the PETSc options database
# under the prefix (they can be set in the ``solver.petsc`` table like the PETSc ones; they
# live here so that the config checks them without importing the state):
# - ``predictor`` (bool): before a warm-started solve, one chord step with the last factorised
#   tangent, ``w <- w - K^-1 R(w)`` (the linear predictor ``dw = -K^-1 dR/dd . delta_d`` plus
#   the nonlinear design terms, at the cost of one residual and one back-substitution);
# - ``adjoint_reuse_rtol`` (float): if the last factorised tangent was assembled at the
#   current design and voltage, at a state within this relative (max-norm) distance of the
#   solution (the Newton step of the warm solve), the adjoint is solved by GMRES on the
#   tangent assembled at the solution, preconditioned by that factorisation (a matrix
#   assembly and ~6 back-substitutions at 40 x 40); otherwise, or if GMRES does not
#   converge, the tangent at the solution is factorised; 0 always refactorises. On fine
#   meshes the chord steps after the Newton step move the state further than 1e-2 and the
#   adjoint refactorises: GMRES would need ~16 back-substitutions at 160 x 160, the same time.
# - ``condense`` (bool): for degree 1 (lambda3 in DG0, whose tangent block is diagonal) the
#   linear solves eliminate lambda3 exactly (``CondensedPC``): the ``ksp_*``/``pc_*`` options
#   then configure the solver of the displacement Schur complement, half the size.
# - ``lag_rtol`` (float): a Newton step whose iterate is within this relative distance of the
#   last factorised tangent (same design and voltage) reuses it, i.e. is a chord step (no
#   assembly, no factorisation; contraction ~1e-3 per step after a first Newton step at a
#   new design). A warm-started solve is then one factorisation plus two or three chord
#   steps; 0 always uses the current tangent.
# - ``warm_atol`` (float, N): absolute residual tolerance of warm-started solves (each design
#   of the optimisation loop, the steps of a sweep) in place of ``snes_atol``: at 1e-7 N the
#   objective is converged to ~1e-8 relative, and the Newton step from ~1e-7 to ~1e-12 N
#   that ``snes_atol`` would add changes nothing the optimiser can see. Cold solves (the
#   prestretch, the voltage continuation of a first solve) keep ``snes_atol``; a config or
#   command line that sets ``snes_atol`` gets it for warm solves too.
# - ``warm_full_steps`` (bool): warm-started solves take full Newton and chord steps (line
#   search "basic"): they start within the quadratic basin, and the energy line search
#   costs a second residual per step (docs/decisions.md). A failed warm solve
#   falls back to the voltage continuation with the configured line search; a config that
#   sets any ``snes_linesearch_*`` option keeps its line search for warm solves too.
# - ``warm_anderson`` (memory, an integer >= 0): warm-started solves take one Newton step
#   (tangent assembled and factorised at the predicted state) and then chord steps with that
#   factorisation, accelerated by Anderson mixing of the last ``warm_anderson`` steps
#   (``_anderson_solve``), up to ``snes_max_it`` steps, to ``warm_atol``. The slow error of
#   a new design is local (where the electrode edge moves, near the targets), where Newton
#   contracts only 3-30 x per step on fine meshes and a plain chord step 2 x; Anderson
#   mixing takes 7-9 chord steps (a residual and a back-substitution each, 1/10 of a
#   factorisation at 160 x 160) where Newton needed three factorisations. 0: the warm
#   solve is a Newton solve with ``lag_rtol`` chord steps (``warm_snes``).
# - ``warm_krylov`` (bool): the step after each Newton step of ``warm_anderson`` is a Newton
#   step too if the factorisation was assembled within ``adjoint_reuse_rtol`` of its iterate
#   (the rule of the adjoint's GMRES): the tangent assembled there, solved by GMRES
#   preconditioned by the factorisation (``_newton_krylov_step``: an assembly and ~2
#   back-substitutions at 40 x 40, no factorisation); the chord steps follow. The first
#   chord step after a Newton step contracts the residual 1.2-20 x, this step 20-60 x: fewer
#   steps per warm solve for a little more time per iteration (docs/decisions.md). On fine
#   meshes the Newton step moves the state further (GMRES
#   would take 4-7 iterations at 160 x 160) and the chord steps follow it directly.
STATE_OPTIONS = {
    "predictor": True,
    "warm_anderson": 5,
    "warm_krylov": True,
    "adjoint_reuse_rtol": 1e-2,
    "condense": True,
    "lag_rtol": 1e-2,
    "warm_atol": 1e-7,
    "warm_full_steps": True,
}
