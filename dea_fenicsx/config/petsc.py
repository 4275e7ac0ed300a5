"""The PETSc options of ``solver.petsc`` (and ``--petsc``), checked by asking PETSc.

No list of PETSc's option names is kept here. ``check_petsc_options`` (at validation,
before a mesh is built) checks the form of each option (name, prefix, a scalar value) and
lets PETSc read the values: it puts them under a scratch prefix and calls
``setFromOptions`` of a throw-away SNES (with its line search, KSP and PC), so that a value
PETSc refuses (``snes_rtol = "abc"``, ``ksp_type = "nonsense"``) is reported naming the
option, with PETSc's reason. ``OptionsAudit`` (used by the state) then asks PETSc, once the
solvers have been set up and the first tangent factorised, which of the user's options
PETSc never read (``PetscOptionsLeftGet``): a misspelt name or an option of another solver
type is reported with a did-you-mean among the names PETSc itself lists for the
configured solvers (its ``-help`` output, captured at the file-descriptor level).

The state solver's own strategies are typed ``[solver]`` keys (``STRATEGIES``); given in the
PETSc table under their old names (before issue 17), they are moved to those keys with a
warning (``split_strategies``).

Imports: the standard library and ``config.schema``; petsc4py only inside the functions.
"""

from __future__ import annotations

import contextlib
import ctypes
import difflib
import functools
import io
import itertools
import logging
import math
import os
import re
import sys
import tempfile
from typing import Any

from dea_fenicsx.config import petsc_files
from dea_fenicsx.config.schema import (
    _IDENT_RE,
    SCHEMA,
    STRATEGY_KEYS,
    ConfigError,
    _check_value,
    _fail,
    _show,
)

# the state solver's own switches: typed keys of [solver] (config/schema.py)
STRATEGIES = STRATEGY_KEYS
# PETSc would raise on a failed solve; the state must see it to halve the voltage step
REFUSED = ("snes_error_if_not_converged", "ksp_error_if_not_converged")
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")
_scratch = itertools.count()


# -- form of the options and the old names of the strategies ----------------------------
def strategy_values(items: dict[str, Any], where: str = "solver.") -> dict[str, Any]:
    """``[solver]`` strategy keys with their values typed (command-line strings in PETSc's
    spellings: ``true``/``false``/``1``/``0``, numbers) and checked against the schema.

    Raises:
        ConfigError: naming ``<where><key>``: an unknown key or a bad value.
    """
    out = {}
    for name, value in items.items():
        if name not in STRATEGIES:
            close = difflib.get_close_matches(str(name), STRATEGIES, n=1, cutoff=0.6)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(
                f"unknown config key '{where}{name}' = {_show(value)}{hint}; allowed: "
                + ", ".join(STRATEGIES)
            )
        typ, _, check, help = SCHEMA["solver"][name]
        text = value.strip().lower() if isinstance(value, str) else value
        if isinstance(text, str):  # a command-line value: PETSc's spellings
            try:
                if typ is bool and text in _TRUE + _FALSE:
                    value = text in _TRUE
                elif typ is int:
                    value = int(text)
                elif typ is float:
                    value = float(text)
            except ValueError:
                pass
        out[name] = _check_value(f"{where}{name}", value, typ, check, help)
    return out


def split_strategies(options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(PETSc options, [solver] strategy keys)``: a strategy given under its old name in
    ``solver.petsc`` (or ``--petsc``) moves to its ``[solver]`` key, typed and checked like
    it, with a deprecation warning."""
    rest = {k: v for k, v in options.items() if k not in STRATEGIES}
    old = {k: v for k, v in options.items() if k in STRATEGIES}
    for name in old:
        logging.getLogger(__name__).warning(
            "solver.petsc.%s (or --petsc %s=...) is deprecated: it is the [solver] key %s "
            "(--solver %s=...), the state's own strategy, not a PETSc option",
            name,
            name,
            name,
            name,
        )
    return rest, strategy_values(old, where="solver.petsc.")


def check_petsc_options(prefix: str, options: dict[str, Any]) -> None:
    """Check the form of the PETSc options and let PETSc read their values.

    Raises:
        ConfigError: naming ``solver.prefix`` or ``solver.petsc.<option>``.
    """
    if not isinstance(prefix, str) or not (prefix == "" or _IDENT_RE.match(prefix)):
        _fail("solver.prefix", prefix, "must be a PETSc options prefix: letters, digits, '_'")
    for name, value in options.items():
        key = f"solver.petsc.{name}"
        if not isinstance(name, str) or not _IDENT_RE.match(name):
            hint = " without the leading '-'" if str(name).startswith("-") else ""
            _fail(
                key, value, f"the option name must be letters, digits and '_'{hint}, e.g. snes_rtol"
            )
        if prefix and name.startswith(prefix) and len(name) > len(prefix):
            _fail(
                key,
                value,
                f"must be written without the prefix '{prefix}' (solver.prefix adds it): "
                f"{name[len(prefix) :]}",
            )
        if not isinstance(value, str | int | float | bool):
            _fail(key, value, "must be a string, number or boolean (a PETSc option value)")
        if isinstance(value, float) and not math.isfinite(value):
            _fail(key, value, "must be finite")
        if name in REFUSED or name.endswith(tuple("_" + r for r in REFUSED)):
            _fail(
                key,
                value,
                "is not supported: divergence must come back to the solver, which halves the "
                "voltage step and keeps the last converged state",
            )
    if options:
        bad = blame(options)
        if bad is not None:
            raise refused(*bad)


# -- asking PETSc -------------------------------------------------------------------------
def _text(value: Any) -> str:
    """An option value as PETSc reads it (booleans as true/false)."""
    return str(value).lower() if isinstance(value, bool) else str(value)


def _probe_safe(options: dict[str, Any]) -> dict[str, Any]:
    """The options a scratch object may read: without Python types (which would import
    and instantiate a class, the state's own PCs) and their settings."""
    return {
        k: v
        for k, v in options.items()
        if not (k.endswith("python_type") or (k.endswith("_type") and _text(v) == "python"))
    }


def _identity(PETSc):
    """A 2 x 2 identity matrix on this rank, for a factorisation of the probe."""
    mat = PETSc.Mat().createAIJ([2, 2], nnz=1, comm=PETSc.COMM_SELF)
    for i in range(2):
        mat.setValue(i, i, 1.0)
    mat.assemble()
    return mat


def _probe(options: dict[str, Any], setup: bool = False, extra: dict | None = None) -> str:
    """Let PETSc read ``options`` (without prefix) on a scratch SNES, its line search, KSP
    and PC (``setup``: also factorise a 2 x 2 identity with that PC). Returns the scratch
    prefix used; raises ``PETSc.Error``. ``extra``: database entries (e.g. ``help``)."""
    with tempfile.TemporaryDirectory() as folder:  # the files a viewer option opens
        return _probe_in(petsc_files.scratch(_probe_safe(options), folder), setup, extra)


def _probe_in(options: dict[str, Any], setup: bool, extra: dict | None) -> str:
    """``_probe`` with the options' files in a scratch folder."""
    from petsc4py import PETSc

    prefix = f"deaprobe{next(_scratch)}_"
    opts = PETSc.Options()
    entries = {prefix + k: _text(v) for k, v in options.items()}
    # (``help``: not if the process was started with it, whose entry stays)
    entries.update({k: v for k, v in (extra or {}).items() if not opts.hasName(k)})
    for name, value in entries.items():
        opts[name] = value
    snes = PETSc.SNES().create(PETSc.COMM_SELF)
    mat = None
    try:
        snes.setOptionsPrefix(prefix)
        snes.setFromOptions()
        ksp = snes.getKSP()
        ksp.setFromOptions()
        if setup and ksp.getPC().getType() in ("lu", "cholesky", "ilu", "icc"):
            mat = _identity(PETSc)
            ksp.setOperators(mat)
            ksp.setUp()
        return prefix
    finally:
        snes.destroy()
        if mat is not None:
            mat.destroy()
        for name in entries:
            opts.delValue(name)


def blame(
    options: dict[str, Any], context: dict[str, Any] | None = None, setup: bool = False
) -> tuple[str, Any, str] | None:
    """The option whose value PETSc refuses, ``(name, value, PETSc's reason)``, or None.

    ``context``: the other options in force (the state's defaults), not blamed; each
    option is tried alone over them, then the options in turn (a value read only with
    another option, e.g. ``snes_qn_m`` with ``snes_type qn``)."""
    from petsc4py import PETSc

    context = dict(context or {})

    def reason(opts: dict[str, Any]) -> str | None:
        try:
            _probe({**context, **opts}, setup)
            return None
        except PETSc.Error as err:
            return petsc_reason(err)

    if reason({}) is not None or reason(options) is None:
        return None
    for name, value in options.items():
        why = reason({name: value})
        if why is not None:
            return name, value, why
    so_far: dict[str, Any] = {}
    for name, value in options.items():
        so_far[name] = value
        why = reason(so_far)
        if why is not None:
            return name, value, why
    return None


def petsc_reason(err) -> str:
    """PETSc's own words of an error: the last line of its message, after the call stack
    and the error class."""
    lines = [re.sub(r"^\[\d+\] ", "", line).strip() for line in str(err).splitlines()[1:]]
    words = [line for line in lines if line and not re.search(r"\(\) at \S+:\d+$", line)]
    return words[-1] if words else f"PETSc error code {err.ierr}"


def refused(name: str, value: Any, why: str, context: dict | None = None) -> ConfigError:
    """The message of a value PETSc refused, with the values PETSc lists for it."""
    hint = ""
    if isinstance(value, str):
        choices = help_choices(name, context)
        close = did_you_mean(value.lower(), [c.lower() for c in choices], heads=False)
        hint = f" (did you mean '{close}'?)" if close else ""
        if choices and not hint:
            hint = f"; PETSc lists {' '.join(choices)}"
    return ConfigError(
        f"config key 'solver.petsc.{name}' = {_show(value)}: PETSc refused it: {why}{hint}"
    )


def help_text(options: dict[str, Any] | None = None) -> str:
    """PETSc's ``-help`` listing of the options of a scratch SNES (its line search, KSP and
    PC, with a factorisation of a 2 x 2 matrix) configured by ``options``, and a factor
    solve with each direct solver of this build, without the scratch prefixes. Captured from
    file descriptor 1, where PETSc prints it."""
    from petsc4py import PETSc

    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    saved = os.dup(1)
    prefixes = []
    # PETSc prints to file descriptor 1, or through Python's sys.stdout where petsc4py
    # sends it there (e.g. under pytest's capture): both are captured
    python_side = io.StringIO()
    with tempfile.TemporaryFile(mode="w+") as capture, contextlib.redirect_stdout(python_side):
        os.dup2(capture.fileno(), 1)
        try:
            for solver in (None, "mumps", "cholmod", "umfpack", "superlu", "petsc"):
                opts = dict(options or {})
                if solver is not None:
                    if solver != "petsc" and not PETSc.Sys.hasExternalPackage(
                        "suitesparse" if solver in ("cholmod", "umfpack") else solver
                    ):
                        continue
                    pc = "cholesky" if solver in ("cholmod", "petsc") else "lu"
                    opts = {"ksp_type": "preonly", "pc_type": pc}
                    opts["pc_factor_mat_solver_type"] = solver
                try:
                    # a failure prints no help, so try the PETSc defaults too
                    prefixes.append(_probe(opts, setup=True, extra={"help": ""}))
                except PETSc.Error:
                    if solver is None:
                        prefixes.append(_probe({}, setup=True, extra={"help": ""}))
        finally:
            libc.fflush(None)
            os.dup2(saved, 1)
            os.close(saved)
        capture.seek(0)
        text = capture.read() + python_side.getvalue()
    for prefix in prefixes:
        text = text.replace("-" + prefix, "-")
    return text


def help_names(options: dict[str, Any] | None = None) -> list[str]:
    """The option names (without prefix) PETSc lists for solvers configured by
    ``options`` (``help_text``)."""
    text = help_text(options)
    # after white space, not only at a line's start: PETSc 3.18 ends some help lines
    # without a newline (-snes_divergence_tolerance)
    return sorted(set(re.findall(r"(?:^|\s)-([a-z][A-Za-z0-9_]*)(?=[\s<:])", text, re.M)))


def help_choices(name: str, options: dict[str, Any] | None = None) -> list[str]:
    """The values PETSc lists for option ``name`` ("(one of) ..."), if it lists any."""
    rest = {k: v for k, v in (options or {}).items() if k != name}
    text = help_text(rest)
    # the name, or its tail after a sub-solver's prefix (npc_, fieldsplit_u_, ...)
    tails = [name] + [name[i + 1 :] for i, c in enumerate(name) if c == "_"]
    pattern = "|".join(re.escape(t) for t in tails)
    for line in text.splitlines():
        match = re.match(rf"\s*-({pattern}) <.*?\(.*one of\) (.*)", line)
        if match:
            words = match.group(2).split()
            return [w for w in itertools.takewhile(lambda w: not w.startswith("("), words)]
    return []


def _edits(a: str, b: str) -> int:
    """Levenshtein distance of two strings."""
    row = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        prev, row[0] = row[0], i
        for j, cb in enumerate(b, 1):
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (ca != cb))
    return row[-1]


def did_you_mean(name: str, known: list[str], heads: bool = True) -> str | None:
    """The known name closest to ``name`` (the first of equally close ones), with
    ``heads`` also after a sub-solver's prefix (``npc_``, ``fieldsplit_u_``: the rest
    compared), or None."""
    best, score = None, None
    starts = [""] + ([name[: i + 1] for i, c in enumerate(name) if c == "_"] if heads else [])
    for head in starts:
        tail = name[len(head) :]
        if len(tail) < 2 or (head and len(tail) < 4):
            continue
        limit = 2 if len(tail) >= 6 else 1
        for k in known:
            d = _edits(tail, k)
            if d <= limit and (score is None or (d, len(head)) < score):
                best, score = head + k, (d, len(head))
    if best is None:
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.85)
        best = close[0] if close else None
    return best


# -- which options PETSc read -------------------------------------------------------------
@functools.cache
def _petsc_lib():
    """PETSc's C functions through ctypes: the symbols of petsc4py's extension module and
    of the libraries it links, i.e. the PETSc library petsc4py loaded."""
    from petsc4py import PETSc

    return ctypes.CDLL(PETSc.__file__)


def options_left() -> set[str]:
    """The names (without '-') of the options in PETSc's database that nothing has read
    (``PetscOptionsLeftGet``)."""
    from petsc4py import PETSc

    lib = _petsc_lib()
    integer = ctypes.c_int64 if PETSc.IntType().itemsize == 8 else ctypes.c_int32
    n = integer()
    names = ctypes.POINTER(ctypes.c_char_p)()
    values = ctypes.POINTER(ctypes.c_char_p)()
    if lib.PetscOptionsLeftGet(None, ctypes.byref(n), ctypes.byref(names), ctypes.byref(values)):
        raise RuntimeError("PetscOptionsLeftGet failed")
    try:
        return {names[i].decode().lstrip("-") for i in range(n.value)}
    finally:
        lib.PetscOptionsLeftRestore(
            None, ctypes.byref(n), ctypes.byref(names), ctypes.byref(values)
        )


class OptionsAudit:
    """Which of the user's PETSc options (``solver.petsc``, ``--petsc``) PETSc read.

    The state puts the options into PETSc's database while it sets its solvers up (and
    again around the first factorisation, whose solvers read the factor's options), and
    removes them after: ``collect`` (before each removal) records which of them PETSc has
    read; ``finish`` (after the first solve, collective) reports those never read, the same
    on every rank.
    """

    def __init__(self, prefix: str, options: dict[str, Any], defaults: dict[str, Any]) -> None:
        self.prefix = prefix
        self.options = dict(options)
        self.context = {k: v for k, v in defaults.items() if k not in options}
        self.read: set[str] = set()
        self.done = False

    def collect(self) -> None:
        from petsc4py import PETSc

        if self.done or not self.options:
            return
        present = set(PETSc.Options().getAll())
        names = {self.prefix + k for k in self.options} & present
        self.read |= names - options_left()

    def finish(self, comm) -> None:
        """Raise ``ConfigError`` for the options PETSc never read (collective)."""
        if self.done:
            return
        self.done = True
        if not self.options:
            return
        read = set().union(*comm.allgather(self.read))
        unused = [k for k in self.options if self.prefix + k not in read]
        if unused:
            raise unused_error(unused, self.options, {**self.context, **self.options})

    def explain(self, err, setup: bool = True) -> ConfigError | None:
        """A ``ConfigError`` naming the user's option behind PETSc error ``err``, if one
        option's value is to blame (PETSc refuses it over the state's defaults)."""
        found = blame(self.options, self.context, setup=setup)
        if found is None:
            return None
        return refused(*found, context={**self.context, **self.options})


def unused_error(unused: list[str], options: dict[str, Any], effective: dict) -> ConfigError:
    """The message of options PETSc never read, each with a did-you-mean among the names
    PETSc lists for the solvers configured (or a ``[solver]`` key)."""
    known = help_names(_probe_safe(effective))
    listed = set(help_names()) | set(known)  # every direct solver's options too
    parts = []
    for name in unused:
        head = f"config key 'solver.petsc.{name}' = {_show(options[name])} (or --petsc {name}): "
        best = did_you_mean(name, [k for k in known if k != name])
        if name in listed:
            parts.append(head + "an option of PETSc, but not of the solvers configured")
        elif best is not None:
            parts.append(head + f"did you mean '{best}'?")
        else:
            close = difflib.get_close_matches(name, STRATEGIES, n=1, cutoff=0.75)
            hint = f"; did you mean the [solver] key '{close[0]}'?" if close else ""
            parts.append(
                head + "not read by the solvers configured (misspelt, or an option of "
                "another solver type)" + hint
            )
    during = [n for n in unused if n.endswith(("_view", "_converged_reason"))]
    note = (
        " (options PETSc reads during a solve, such as *_view and *_converged_reason, "
        "are not supported)"
        if during
        else ""
    )
    return ConfigError("PETSc did not use " + "; ".join(parts) + note)


__all__ = [
    "REFUSED",
    "STRATEGIES",
    "OptionsAudit",
    "blame",
    "check_petsc_options",
    "did_you_mean",
    "help_names",
    "options_left",
    "petsc_reason",
    "split_strategies",
    "strategy_values",
]
