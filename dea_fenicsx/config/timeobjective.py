r"""The ``[time]`` section: an objective over the time response of a viscoelastic membrane.

With ``time.history`` set, the design's objective is no longer the equilibrium: the membrane,
prestretched and fully relaxed, is stepped through the voltage history (backward Euler,
``time.dt_s``), and the objective is the targets' displacement

- ``objective = "at"``: at ``time_s`` after the history starts,
  :math:`J = -\sum_i T_i\cdot u(p_i, t)`;
- ``objective = "mean"``: its mean over ``window_s = [t_a, t_b]`` (the trapezoidal rule on
  the time steps, :math:`t_a` rounded to the nearest step),
  :math:`J = -\frac{1}{t_b - t_a}\int_{t_a}^{t_b}\sum_i T_i\cdot u(p_i, t)\,dt`;
- ``objective = "track"``: the RMS error to a wanted trajectory :math:`r_i(t)`
  (``trajectory``, a CSV, linear in between) over the window,
  :math:`J = \big(\frac{1}{t_b - t_a}\int_{t_a}^{t_b}\sum_i (T_i\cdot u(p_i, t) -
  r_i(t))^2\,dt\big)^{1/2}`.

With ``[[electrodes]]`` the history is the waveform: in load case :math:`k` electrode
:math:`e` follows it scaled to its peak :math:`V_{k,e}`, and :math:`J = \sum_k w_k J_k`
with :math:`J_k` the objective of the case's targets. The march ends at ``time_s``
(``at``) or :math:`t_b` (``mean``, ``track``), in steps of at most
``dt_s`` that divide it. Without ``time.history`` a viscoelastic material is designed for its
equilibrium: the long-time response to a held voltage, where every branch has relaxed.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dea_fenicsx.config.history import (
    MAX_TIME_STEPS,
    ElectrodeHistories,
    VoltageHistory,
    parse_history,
    time_grid,
)
from dea_fenicsx.config.schema import ConfigError, _fail, _number


@dataclass(frozen=True)
class TimeObjective:
    """A time objective (SI): the history, its kind, the window and the time step.

    Attributes:
        history: The voltage history.
        spec: The history as the user wrote it (``time.history``).
        objective: ``"at"`` or ``"mean"``.
        start: Start of the window (s; ``end`` for ``"at"``).
        end: Time of the objective, or end of the window (s): the end of the march.
        dt: The largest time step allowed (s).
        hold: How long the prestretch was held before the history (s); None: fully relaxed.
    """

    history: VoltageHistory
    spec: str
    objective: str
    start: float
    end: float
    dt: float
    hold: float | None = None
    # the "track" objective's wanted trajectory: times (s) and one row per time of each
    # target's directional displacement (m)
    trajectory: tuple = ()

    @classmethod
    def from_dict(cls, data: dict) -> TimeObjective:
        """Inverse of ``dataclasses.asdict`` (a run folder's ``config.json``)."""
        h = dict(data["history"])
        h["times"], h["levels"] = tuple(h["times"]), tuple(h["levels"])
        track = data.get("trajectory") or ()
        if track:
            track = (tuple(track[0]), tuple(map(tuple, track[1])))
        return cls(**{**data, "history": VoltageHistory(**h), "trajectory": track})

    def times(self) -> np.ndarray:
        """The times of the march after 0 (s), ``end`` last."""
        return time_grid(self.end, self.dt)

    def weights(self) -> np.ndarray:
        """The weight of each time of the march, 0 first: ``J = -sum_n w_n sum_i T_i .
        u_n(p_i)`` (``at``, ``mean``), or the quadrature of the squared error (``track``)."""
        times = np.concatenate([[0.0], self.times()])
        w = np.zeros(times.size)
        if self.objective == "at":
            w[-1] = 1.0
            return w
        k0 = int(np.argmin(np.abs(times - self.start)))
        dt = np.diff(times[k0:])
        w[k0:-1] += dt / 2
        w[k0 + 1 :] += dt / 2
        return w / (times[-1] - times[k0])

    def case_histories(self, cfg, k: int) -> ElectrodeHistories:
        """Load case ``k``'s history of each electrode: the waveform with its peak at the
        electrode's voltage in that case (``cfg.load_cases[k].voltages``)."""
        volts = cfg.load_cases[k].voltages
        names = tuple(e.name for e in cfg.electrodes)
        return ElectrodeHistories(names, tuple(self.history.scaled(v / 1e3) for v in volts))

    def wanted(self) -> np.ndarray:
        """The trajectory at the times of the march, 0 first (m; rows: times)."""
        times = np.concatenate([[0.0], self.times()])
        t, r = np.array(self.trajectory[0]), np.array(self.trajectory[1])
        return np.stack([np.interp(times, t, col) for col in r.T], axis=1)

    def value(self, disp: np.ndarray) -> tuple[float, np.ndarray]:
        """J (m) of the directional displacements ``disp`` (m; rows: the times of the
        march, 0 first; columns: targets) and ``dJ/d disp`` (the same shape)."""
        c = self.weights()
        if self.objective != "track":
            return -float(c @ disp.sum(axis=1)), -np.repeat(c[:, None], disp.shape[1], 1)
        err = disp - self.wanted()
        J = float(np.sqrt(c @ (err**2).sum(axis=1)))
        return J, c[:, None] * err / max(J, 1e-300)


def _trajectory(sec: dict[str, Any], base: Path | None, targets: int) -> tuple:
    """The ``track`` objective's trajectory: (times, rows of displacements in m)."""
    key = "time.trajectory"
    if not sec["trajectory"]:
        _fail(key, "", "must name a CSV of t in s and one column per target (mm)")
    path = Path(sec["trajectory"])
    if base is not None and not path.is_absolute():
        path = base / path
    try:
        rows = [r for r in csv.reader(path.open(newline="")) if r and any(c.strip() for c in r)]
    except OSError as err:
        _fail(key, sec["trajectory"], f"cannot be read ({err.strerror})")
    table = []
    for line, row in enumerate(rows, start=1):
        try:
            table.append([float(c) for c in row])
        except ValueError:
            if line == 1:
                continue  # a header
            _fail(key, sec["trajectory"], f"row {line} {row!r} is not numbers")
    data = np.array(table) if table else np.zeros((0, 0))
    if data.ndim != 2 or data.shape[0] < 2 or data.shape[1] != targets + 1:
        _fail(key, sec["trajectory"], f"needs 2 rows or more of t and {targets} value(s)")
    if not np.all(np.isfinite(data)) or np.any(np.diff(data[:, 0]) <= 0):
        _fail(key, sec["trajectory"], "times must increase and every value be finite")
    return tuple(data[:, 0]), tuple(map(tuple, 1e-3 * data[:, 1:]))


def _window(objective: str, sec: dict[str, Any], given: dict[str, Any]) -> tuple[float, float]:
    """The objective's window (s): ``(time_s, time_s)`` or ``window_s``."""
    unused = "window_s" if objective == "at" else "time_s"
    if unused in given:
        _fail(
            f"time.{unused}",
            given[unused],
            f"is not used by time.objective = '{objective}' (use time."
            f"{'time_s' if objective == 'at' else 'window_s'})",
        )
    if objective == "at":
        t = sec["time_s"]
        if not t > 0:
            _fail("time.time_s", t, "must be a positive time (s): the time of the objective")
        return t, t
    win = sec["window_s"]
    ok = isinstance(win, list) and len(win) == 2 and all(_number(v) for v in win)
    if not ok or not (math.isfinite(win[0]) and math.isfinite(win[1]) and 0 <= win[0] < win[1]):
        _fail("time.window_s", win, "must be [start, end] in s with 0 <= start < end")
    return float(win[0]), float(win[1])


def parse(
    sec: dict[str, Any], given: dict[str, Any], base: Path | None, targets: int
) -> TimeObjective | None:
    """The time objective of a checked ``[time]`` section (None without ``history``).

    Args:
        sec: The section with defaults filled in.
        given: The keys the user wrote.
        base: Folder of the config file (a relative CSV path), None: the working directory.
        targets: The number of targets (the trajectory's columns).

    Raises:
        ConfigError: naming the key.
    """
    spec = sec["history"]
    if not spec:
        for key in given:
            if key != "history":
                _fail(f"time.{key}", given[key], "is only used with time.history")
        return None
    path = Path(spec)
    if base is not None and spec.lower().endswith(".csv") and not path.is_absolute():
        spec_path = str(base / path)
    else:
        spec_path = spec
    try:
        history = parse_history(spec_path)
    except ConfigError as err:
        _fail("time.history", spec, str(err).split(": ", 1)[-1])
    start, end = _window(sec["objective"], sec, given)
    if history.kind == "table" and end > history.times[-1]:
        key = "time.time_s" if sec["objective"] == "at" else "time.window_s"
        _fail(
            key,
            given.get(key.split(".")[1], end),
            f"lies outside the history (its last time is {history.times[-1]:g} s)",
        )
    if sec["dt_s"] > end:
        _fail("time.dt_s", sec["dt_s"], f"must not exceed the end of the march ({end:g} s)")
    if round(end / sec["dt_s"]) > MAX_TIME_STEPS:
        _fail(
            "time.dt_s",
            sec["dt_s"],
            f"gives {end / sec['dt_s']:.3g} steps to the end of the march ({end:g} s), "
            f"at most {MAX_TIME_STEPS:g}",
        )
    hold = None if math.isinf(sec["hold_s"]) else sec["hold_s"]
    track = ()
    if sec["objective"] == "track":
        track = _trajectory(sec, base, targets)
        if start < track[0][0] or end > track[0][-1]:
            _fail(
                "time.window_s",
                given.get("window_s"),
                f"must lie within the trajectory's times [{track[0][0]:g}, {track[0][-1]:g}] s",
            )
    elif "trajectory" in given:
        _fail("time.trajectory", given["trajectory"], "is only used with time.objective = 'track'")
    return TimeObjective(history, spec, sec["objective"], start, end, sec["dt_s"], hold, track)


def check(cfg, fail) -> None:
    """What a time objective cannot go with, refused naming the key (``validation.check``)."""
    if cfg.time is None:
        return
    if not cfg.branches:
        fail(
            "time.history",
            cfg.time.spec,
            "needs a viscoelastic material (material.preset, or material.branch_moduli_kPa "
            "with material.relaxation_times_s)",
        )
    if cfg.electrodes and cfg.time.history.peak() == 0:
        fail(
            "time.history",
            cfg.time.spec,
            "with [[electrodes]] gives the waveform each electrode follows to its load "
            "case's voltage: it must not be zero throughout",
        )
    opt = cfg.optimization
    for key, on in (
        ("optimization.voltages_kV", bool(opt.get("voltages_kV"))),
        ("optimization.stable_up_to_kV", opt.get("stable_up_to_kV", 0.0) > 0),
        ("breakdown.constraint", bool(cfg.breakdown.get("constraint"))),
        ("tension.constraint", bool(cfg.tension.get("constraint"))),
    ):
        if on:
            fail(key, True, "is not supported with a time objective (time.history)")
