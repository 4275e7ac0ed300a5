"""Voltage histories of a time-dependent solve: a step, a ramp, a sine or a CSV of (t, kV).

A history is written ``step:KV``, ``ramp:KV:RISE_S``, ``sine:KV:FREQ_HZ`` or the path of a
CSV file with two columns, time (s) and voltage (kV), times increasing (linear in between,
the last value held after). Voltages are kV for people, V inside (``voltage``). With
several electrodes each has its own (``ElectrodeHistories``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dea_fenicsx.config.schema import ConfigError

KINDS = ("step", "ramp", "sine")
#: The most backward-Euler steps of a march: a typo's ``--until 1e9`` (5e9 steps) must be
#: refused, not fill the memory with its times or march for years; 1e6 steps is hours.
MAX_TIME_STEPS = 1_000_000


@dataclass(frozen=True)
class VoltageHistory:
    """A voltage against time: ``kind`` in ``KINDS`` or ``table``.

    Attributes:
        kind: ``step`` (``level`` from t = 0), ``ramp`` (0 to ``level`` over ``rise`` s, then
            held), ``sine`` (``level sin(2 pi frequency t)``) or ``table`` (``times``,
            ``levels``).
        level: Voltage (kV) of a step or a ramp, amplitude of a sine.
        rise: Rise time of a ramp (s).
        frequency: Frequency of a sine (Hz).
        times: Times of a table (s), increasing.
        levels: Voltages of a table (kV).
    """

    kind: str
    level: float = 0.0
    rise: float = 0.0
    frequency: float = 0.0
    times: tuple[float, ...] = ()
    levels: tuple[float, ...] = ()

    def kv(self, t: float) -> float:
        """The voltage (kV) at time ``t`` (s)."""
        if self.kind == "step":
            return self.level if t > 0 else 0.0
        if self.kind == "ramp":
            return self.level * min(max(t / self.rise, 0.0), 1.0)
        if self.kind == "sine":
            return self.level * math.sin(2 * math.pi * self.frequency * t)
        return float(np.interp(t, self.times, self.levels))

    def voltage(self, t: float) -> float:
        """The voltage (V) at time ``t`` (s)."""
        return 1e3 * self.kv(t)

    def peak(self) -> float:
        """The largest voltage magnitude (kV): the level, or the table's largest."""
        if self.kind == "table":
            return max(abs(v) for v in self.levels)
        return abs(self.level)

    def scaled(self, kv: float) -> VoltageHistory:
        """The same waveform with its peak at ``kv`` (kV; a zero history stays zero)."""
        factor = kv / self.peak() if self.peak() > 0 else 0.0
        if self.kind == "table":
            return replace(self, levels=tuple(factor * v for v in self.levels))
        return replace(self, level=factor * self.level)


def _number(text: str, what: str, spec: str, positive: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or (positive and value <= 0):
        need = "a positive number" if positive else "a number"
        raise ConfigError(f"history {spec!r}: {what} {text!r} must be {need}")
    return value


def _table(path: Path) -> VoltageHistory:
    """The (t, kV) rows of a CSV file (a header line of text is skipped)."""
    try:
        with path.open(newline="") as f:
            rows = [r for r in csv.reader(f) if r and any(c.strip() for c in r)]
    except OSError as err:
        raise ConfigError(
            f"history {str(path)!r}: cannot read the CSV file ({err.strerror})"
        ) from err
    times, levels = [], []
    for line, row in enumerate(rows, start=1):
        try:
            t, kv = (float(c) for c in row)
        except ValueError as err:
            if line == 1 and times == []:
                continue  # a header
            raise ConfigError(
                f"history {str(path)!r}: row {line} {row!r} is not two numbers (t in s, kV)"
            ) from err
        if not (math.isfinite(t) and math.isfinite(kv)):
            raise ConfigError(f"history {str(path)!r}: row {line} {row!r} is not finite")
        if times and t <= times[-1]:
            raise ConfigError(
                f"history {str(path)!r}: times must increase, row {line} has t = {t:g} s "
                f"after {times[-1]:g} s"
            )
        times.append(t)
        levels.append(kv)
    if len(times) < 2:
        raise ConfigError(f"history {str(path)!r}: needs at least two rows (t in s, kV)")
    return VoltageHistory("table", times=tuple(times), levels=tuple(levels))


def parse_history(spec: str) -> VoltageHistory:
    """A ``VoltageHistory`` from its text (see the module).

    Raises:
        ConfigError: naming the history and what is wrong.
    """
    head, _, rest = spec.partition(":")
    if head not in KINDS:
        if spec.lower().endswith(".csv"):
            return _table(Path(spec))
        raise ConfigError(
            f"history {spec!r}: must be step:KV, ramp:KV:RISE_S, sine:KV:FREQ_HZ or a .csv file"
        )
    parts = rest.split(":") if rest else []
    arity = {"step": 1, "ramp": 2, "sine": 2}[head]
    if len(parts) != arity:
        raise ConfigError(f"history {spec!r}: {head} takes {arity} value(s) after '{head}:'")
    level = _number(parts[0], "voltage (kV)", spec)
    if abs(level) > 100.0:
        raise ConfigError(f"history {spec!r}: voltage {level:g} kV must lie in [-100, 100] kV")
    if head == "ramp":
        return VoltageHistory("ramp", level, rise=_number(parts[1], "rise time (s)", spec, True))
    if head == "sine":
        freq = _number(parts[1], "frequency (Hz)", spec, True)
        return VoltageHistory("sine", level, frequency=freq)
    return VoltageHistory("step", level)


@dataclass(frozen=True)
class ElectrodeHistories:
    """One voltage history per electrode (in the order of ``cfg.electrodes``; an electrode
    not given is at 0 V throughout)."""

    names: tuple[str, ...]
    histories: tuple[VoltageHistory, ...]

    def voltages(self, t: float) -> list[float]:
        """Each electrode's voltage (V) at time ``t`` (s)."""
        return [h.voltage(t) for h in self.histories]


def parse_histories(specs: list[str], electrodes: tuple[str, ...]):
    """The ``--history`` arguments: one ``SPEC`` (one electrode), or ``NAME=SPEC`` per
    electrode of ``electrodes`` (several; the others at 0 V).

    Returns:
        A ``VoltageHistory`` or an ``ElectrodeHistories``.

    Raises:
        ConfigError: naming ``--history`` and what is wrong.
    """
    if not electrodes:
        if len(specs) != 1 or "=" in specs[0].split(":")[0]:
            raise ConfigError(
                f"--history {' '.join(specs)}: one electrode takes one SPEC (no NAME=)"
            )
        return parse_history(specs[0])
    given: dict[str, VoltageHistory] = {}
    for spec in specs:
        name, sep, rest = spec.partition("=")
        if not sep or name not in electrodes:
            raise ConfigError(
                f"--history {spec!r}: with [[electrodes]] each must be NAME=SPEC, NAME one of "
                + ", ".join(electrodes)
            )
        if name in given:
            raise ConfigError(f"--history {spec!r}: electrode {name!r} given twice")
        given[name] = parse_history(rest)
    zero = VoltageHistory("step", 0.0)
    return ElectrodeHistories(tuple(electrodes), tuple(given.get(n, zero) for n in electrodes))


def time_grid(end: float, dt: float) -> np.ndarray:
    """The times ``dt, 2 dt, ..., end`` (s) of a march from 0.

    Raises:
        ConfigError: for a non-positive ``end`` or ``dt``, or more than ``MAX_TIME_STEPS``
            steps (named ``--until``, ``--dt``).
    """
    if not (math.isfinite(end) and end > 0):
        raise ConfigError(f"--until {end:g}: must be a positive time (s)")
    if not (math.isfinite(dt) and 0 < dt <= end):
        raise ConfigError(f"--dt {dt:g}: must lie in (0, --until = {end:g}] s")
    n = max(1, round(end / dt))
    if n > MAX_TIME_STEPS:
        raise ConfigError(
            f"--until {end:g} with --dt {dt:g}: {n:.3g} time steps, at most "
            f"{MAX_TIME_STEPS:g}: a larger --dt or a shorter --until"
        )
    return end * np.arange(1, n + 1) / n
