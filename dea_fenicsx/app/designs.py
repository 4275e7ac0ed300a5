"""What a run of one electrode and a run of several (``[[electrodes]]``) differ in, behind
one interface, so that ``app.run`` has one run path for both.

``kind_of(cfg)`` is the one place that tells them apart: ``OneElectrode`` (a level set,
``levelset.npz``, the same-area intuitive design, several starts) or ``SeveralElectrodes``
(stacked level sets, ``levelsets.npz``, every load case in the records, the electrodes'
pattern and mask files), or ``TimeDesign`` and ``TimeElectrodes`` (one electrode or
several whose records are marches through the ``[time]`` history).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx import levelset
from dea_fenicsx.app import electrodes, sharpcheck
from dea_fenicsx.app.options import EQUILIBRIUM_PARTS
from dea_fenicsx.base import checkpoint
from dea_fenicsx.cases import intuitive_same_area
from dea_fenicsx.config import Config, replace
from dea_fenicsx.optim import OptimizationResult, Optimizer, history_csv
from dea_fenicsx.optim.analysis import Problem, design_grid
from dea_fenicsx.optim.timeloadcases import conforming_march_electrodes_steps
from dea_fenicsx.optim.timeobjective import TimeResponseObjective, conforming_march_steps
from dea_fenicsx.optim.verify import (
    SharpSteps,
    conforming_solve_electrodes_steps,
    conforming_solve_steps,
    solve_all,
    solve_steps,
)

log = logging.getLogger(__name__)


def improvement(new: float | None, ref: float | None) -> float | None:
    """``100 (new - ref) / |ref|`` (None when a value is missing or ``ref`` is 0)."""
    if new is None or ref is None or not ref:
        return None
    return 100 * (new - ref) / abs(ref)


def percent_text(value: float | None) -> str:
    """A signed percentage with two decimals, or "n/a" when it is missing."""
    return "n/a" if value is None else f"{value:+.2f} %"


def mm_text(value: float | None) -> str:
    """A length in mm with four decimals, or "n/a" when it is missing."""
    return "n/a" if value is None else f"{value:.4f} mm"


def write_config(cfg, out: Path, comm: MPI.Comm) -> None:
    """``config.json`` of ``cfg`` in the run folder ``out`` (rank 0)."""
    from dea_fenicsx.app.report import CONFIG_FILE, config_to_dict

    if comm.rank == 0:
        checkpoint.write_json(out / CONFIG_FILE, config_to_dict(cfg))


def _write_snapshots(out: Path, result: OptimizationResult) -> None:
    """``snapshots.npz``: the designs every ``snapshot_every`` iterations (stacked with
    several electrodes) and the row of each (``iteration``)."""
    phi, rows = np.array(result.snapshots), result.snapshot_rows()
    checkpoint.write_npz(out / "snapshots.npz", phi=phi, iteration=rows)


class OneElectrode:
    """A run of the single electrode of ``cfg.intuitive`` and ``cfg.area_fraction``."""

    design_file = "levelset.npz"
    #: What the printed sharp values are of (``summary``).
    sharp_label = "sharp electrode (the mask read back)"
    #: The mask files a run scores, by design (``score``).
    mask_stems = {
        "optimized": "mask",
        "intuitive": "mask_intuitive",
        "intuitive (same area)": "mask_intuitive_same_area",
    }

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.cfg = problem.cfg
        self.grid = problem.grid
        self.comm: MPI.Comm = problem.state.comm
        # every membrane's masks are read back and solved (``score``): the headline is
        # the fabricated electrode's
        self.scores_masks = True

    def optimizer(self, continuation: float | None = None) -> Optimizer:
        """A fresh optimiser (one per start); ``continuation``: its own
        ``design.feature_continuation`` (a loop setting: the compiled problem is shared)."""
        if continuation is None or continuation == self.cfg.feature_continuation:
            return Optimizer(self.problem)
        cfg = replace(self.cfg, feature_continuation=continuation)
        return Optimizer(dataclasses.replace(self.problem, cfg=cfg))

    def start(self, out: Path) -> None:
        """``config.json`` before the optimisation (rank 0): without it a run made with
        ``--no-report`` was read back by ``report`` and ``sweep`` as the built-in case of
        its name (another config if a TOML file's name is a case's)."""
        write_config(self.cfg, out, self.comm)

    def intuitive(self) -> np.ndarray:
        """The case's intuitive design."""
        return self.problem.intuitive()

    def same_area(self) -> np.ndarray | None:
        """The intuitive design moved to the area fraction f (``ValueError`` if it cannot
        be); None where no such design applies."""
        return intuitive_same_area(self.cfg, self.grid)

    def cold_record(self, phi: np.ndarray, design: str) -> dict:
        """``problem.record`` of a cold (path-independent) smoothed solve of ``phi``."""
        t1 = time.perf_counter()
        info = self.problem.solve(phi, warm=False)
        return self.problem.record(phi, design, info, time.perf_counter() - t1)

    def conforming(self, phi: np.ndarray) -> SharpSteps:
        """The sharp electrode's solve on a conforming mesh (``verify``), as steps."""
        return conforming_solve_steps(self.cfg, self.grid, phi)

    def score(self, out: Path, phi: np.ndarray, design: str) -> SharpSteps:
        """The sharp solve of the design's mask, written to ``out`` (``mask_stems``), read
        back and meshed conformingly, with its ``mask_check``
        (``maskcheck.score_design_steps``), as steps."""
        from dea_fenicsx.app import maskcheck

        return maskcheck.score_design_steps(self.problem, out, phi, self.mask_stems[design])

    def write_design(self, out: Path, result: OptimizationResult) -> None:
        """``history.csv``, ``levelset.npz`` and ``snapshots.npz`` of a result (rank 0)."""
        rows = [list(r.values()) for r in result.history]
        if not np.all(np.isfinite(np.array(rows, dtype=float))):
            raise ValueError("non-finite value in the optimisation history")  # never: rejected
        if self.comm.rank == 0:
            checkpoint.write_text(out / "history.csv", history_csv(result.history))
            levelset.save_npz(out / self.design_file, result.grid, result.phi)
            _write_snapshots(out, result)

    def targets(self) -> dict:
        """The record's targets of the design: the area fraction and constraint."""
        return {
            "area_fraction_target": self.cfg.area_fraction,
            "area_constraint": self.cfg.optimization["area_constraint"],
        }

    def compare(self, record: dict, intuitive: dict) -> None:
        """Per-part improvements beside the total: none for one electrode."""

    def pictures(self, out: Path, phi: np.ndarray, intuitive_phi: np.ndarray) -> dict:
        """Pictures, field maps + XDMF, animation and masks (collective; rank 0 writes);
        returns what they add to the record."""
        from dea_fenicsx.app.report import produce

        self.comm.barrier()
        produce(self.problem, out, phi=phi)
        return {}

    def summary(self, record: dict) -> str:
        """The printed line of a run: sharp objectives when there are, then the smoothed ones."""
        cfg = self.cfg
        same = record["intuitive_same_area"]
        tail = (
            f"area fraction {record['area_fraction']:.4f} (target {cfg.area_fraction}, "
            f"{record['area_constraint']}), {record['iterations']} iterations ({record['reason']})"
        )
        if "starts" in record:
            tail += f", best of {len(record['starts'])} starts: {record['best_start']}"
        smoothed = (
            f"intuitive {mm_text(record['intuitive']['objective_mm'])}, optimized "
            f"{mm_text(record['objective_mm'])} "
            f"({percent_text(record['improvement_smoothed_percent'])})"
        )
        if record["improvement_basis"] == "sharp" and record.get("objective_sharp_mm") is not None:
            sharp_int = record["intuitive"]["objective_sharp_mm"]
            return (
                f"{cfg.name}: {self.sharp_label}: intuitive {mm_text(sharp_int)}, same-area "
                f"intuitive {mm_text(same.get('objective_sharp_mm'))}, optimized "
                f"{mm_text(record['objective_sharp_mm'])} "
                f"({percent_text(record['improvement_percent'])}, "
                f"{percent_text(record['improvement_same_area_percent'])} vs same area); "
                f"smoothed: {smoothed}; {tail}"
            )
        if "improvement_error" in record:
            failed = "smoothed electrode (no sharp check, see result.json)"
            return f"{cfg.name}: {failed}: {smoothed}; {tail}"
        return f"{cfg.name}: {smoothed}; {tail}"

    @staticmethod
    def read(cfg: Config, out: Path) -> tuple[levelset.Grid, np.ndarray]:
        """The design a run wrote to ``out``."""
        return levelset.load_npz(Path(out) / OneElectrode.design_file)


class SeveralElectrodes:
    """A run of the electrodes of ``cfg.electrodes`` in the load cases ``cfg.load_cases``;
    the interface of ``OneElectrode``."""

    design_file = electrodes.LEVELSETS
    scores_masks = True  # the masks are read back and solved (``score``)
    #: The mask files a run scores, by design (``score``; ``pictures`` writes ``mask.dxf``
    #: again, the same drawing).
    mask_stems = {"optimized": "mask", "intuitive": "mask_intuitive"}

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.cfg = problem.cfg
        self.grid = problem.grid
        self.comm: MPI.Comm = problem.state.comm
        self._optimizer = Optimizer(problem)

    def optimizer(self, continuation: float | None = None) -> Optimizer:
        """The optimiser (its load cases' records serve the final records too); several
        electrodes have one start (``continuation`` is the config's)."""
        assert continuation in (None, self.cfg.feature_continuation)
        return self._optimizer

    def start(self, out: Path) -> None:
        """``config.json`` before the optimisation (rank 0)."""
        write_config(self.cfg, out, self.comm)

    def intuitive(self) -> np.ndarray:
        """The electrodes' intuitive designs, stacked."""
        return self._optimizer.intuitive()

    def same_area(self) -> None:
        """No same-area design: each electrode has its own area fraction."""
        return None

    def cold_record(self, phis: np.ndarray, design: str) -> dict:
        """The record of every load case of ``phis`` from cold solves."""
        return electrodes.cold_record(self._optimizer, phis, design)

    def conforming(self, phis: np.ndarray) -> SharpSteps:
        """The sharp electrodes' solve on a conforming mesh, every load case, as steps."""
        return conforming_solve_electrodes_steps(self.cfg, self.grid, phis)

    def score(self, out: Path, phis: np.ndarray, design: str) -> SharpSteps:
        """The sharp solve of the electrodes' mask, written to ``out`` (``mask_stems``),
        read back and meshed conformingly, every load case, with each electrode's
        ``mask_check`` (``maskcheck.score_design_steps``), as steps."""
        from dea_fenicsx.app import maskcheck

        return maskcheck.score_design_steps(self.problem, out, phis, self.mask_stems[design])

    def write_design(self, out: Path, result: OptimizationResult) -> None:
        """``levelsets.npz``, ``history.csv`` (with each electrode's and load case's
        columns) and ``snapshots.npz`` (stacked designs) of a result (rank 0)."""
        if self.comm.rank == 0:
            names = [e.name for e in self.cfg.electrodes]
            electrodes.write_levelsets(out / self.design_file, result.grid, result.phi, names)
            checkpoint.write_text(out / "history.csv", electrodes.history_text(result.history))
            _write_snapshots(out, result)

    def targets(self) -> dict:
        """The record's targets of the design: each electrode's area fraction, the gap."""
        return {
            "area_fraction_targets": {e.name: e.area_fraction for e in self.cfg.electrodes},
            "min_gap_target_mm": self.cfg.min_gap * 1e3,
        }

    def compare(self, record: dict, intuitive: dict) -> None:
        """Each load case's improvement, smoothed and (where both are) sharp."""
        for case, ref in zip(record["load_cases"], intuitive["load_cases"], strict=True):
            case["improvement_smoothed_percent"] = improvement(
                case["objective_mm"], ref["objective_mm"]
            )
        for rec in (record, intuitive):
            sharp = rec.get("conforming", {}).get("load_cases")
            if "conforming" in rec:
                for k, case in enumerate(rec["load_cases"]):
                    case["objective_sharp_mm"] = sharp[k]["objective_mm"] if sharp else None
        if record["improvement_basis"] == "sharp":
            for case, ref in zip(record["load_cases"], intuitive["load_cases"], strict=True):
                case["improvement_percent"] = improvement(
                    case["objective_sharp_mm"], ref["objective_sharp_mm"]
                )

    def pictures(self, out: Path, phis: np.ndarray, intuitive_phis: np.ndarray) -> dict:
        """``pattern.png``, ``deformed.png``, each load case's field maps and the masks;
        the smallest gap between the electrodes in the DXF read back."""
        gap, _ = electrodes.produce(self._optimizer, out, phis, intuitive_phis)
        return {"mask_min_gap_mm": gap}

    def summary(self, record: dict) -> str:
        """The printed lines of a run: the total, then each load case; the smoothed values
        when the optimised design has no sharp one (its sharp check failed: the warning
        says why), as for one electrode. The gap is the level sets' (``min_gap_mm``; the
        mask's, read back, is measured with the pictures: ``pictures``)."""
        sharp = record["improvement_basis"] == "sharp"
        sharp = sharp and record.get("objective_sharp_mm") is not None
        key = "objective_sharp_mm" if sharp else "objective_mm"
        gain_key = "improvement_percent" if sharp else "improvement_smoothed_percent"
        lines = []
        for case, ref in zip(record["load_cases"], record["intuitive"]["load_cases"], strict=True):
            lines.append(
                f"  load case {case['name']}: intuitive {mm_text(ref[key])}, optimized "
                f"{mm_text(case[key])} ({percent_text(case.get(gain_key))})"
            )
        what = "sharp electrodes" if sharp else "smoothed electrodes"
        if not sharp and "improvement_error" in record:
            what += " (no sharp check, see result.json)"
        head = (
            f"{self.cfg.name}: {what}: intuitive {mm_text(record['intuitive'][key])}, optimized "
            f"{mm_text(record[key])} ({percent_text(record[gain_key])}); {record['iterations']} "
            f"iterations ({record['reason']}); level-set gap {record['min_gap_mm']:.3f} mm"
        )
        return "\n".join([head, *lines])

    @staticmethod
    def read(cfg: Config, out: Path) -> tuple[levelset.Grid, np.ndarray]:
        """The designs a run wrote to ``out``, stacked."""
        grid = design_grid(cfg)
        return grid, electrodes.read_levelsets(Path(out) / electrodes.LEVELSETS, cfg, grid)


class TimeDesign(OneElectrode):
    """A run of one electrode designed for its time response (``[time]``): every record,
    sharp or smoothed, is of the march through the history."""

    def __init__(self, problem: Problem) -> None:
        super().__init__(problem)
        self.response = TimeResponseObjective(problem)
        # the sharp value is the contour's march (``conforming``): a mask's score solves
        # the equilibrium, not the march
        self.scores_masks = False
        self.sharp_label = "sharp electrode (the level set's contour, marched; not the mask)"

    def cold_record(self, phi: np.ndarray, design: str) -> dict:
        """The record of the march of ``phi``: its time objective and response."""
        info, J = self.response.march(phi)
        return self.response.record(phi, design, info, J)

    def conforming(self, phi: np.ndarray) -> SharpSteps:
        """The sharp electrode's march on a conforming mesh, as steps."""
        return conforming_march_steps(self.cfg, self.grid, phi)

    def pictures(self, out: Path, phi: np.ndarray, intuitive_phi: np.ndarray) -> dict:
        """The electrode pattern, masks, history and animation (the equilibrium's deformed
        state and fields are not the objective's), and ``response.png``: the optimised and
        the intuitive designs' displacements against time (smoothed electrodes)."""
        from dea_fenicsx.app.report import produce

        self.comm.barrier()
        produce(self.problem, out, phi=phi, parts=("pattern", "mask", "history", "animation"))
        self.response_png(out, phi, intuitive_phi)
        return {}

    def response_png(self, out: Path, phi: np.ndarray, intuitive_phi: np.ndarray) -> None:
        """``response.png``: the two designs marched. Collective."""
        from dea_fenicsx.app.timeresponse import marched_responses

        marched_responses(self.response, out, phi, intuitive_phi, self.cfg, self.comm)


class TimeElectrodes(SeveralElectrodes):
    """A run of several electrodes designed for their load cases' time responses: every
    record, sharp or smoothed, is of the marches through the histories."""

    scores_masks = False  # the contours' marches (``conforming``), as ``TimeDesign``

    def cold_record(self, phis: np.ndarray, design: str) -> dict:
        """The record of every load case's march of ``phis``."""
        objective = self._optimizer.objective
        info, J = objective.march(phis)
        return objective.record(phis, design, info, J)

    def conforming(self, phis: np.ndarray) -> SharpSteps:
        """The sharp electrodes' marches on a conforming mesh, every load case, as steps."""
        return conforming_march_electrodes_steps(self.cfg, self.grid, phis)

    def pictures(self, out: Path, phis: np.ndarray, intuitive_phis: np.ndarray) -> dict:
        """``pattern.png`` and the masks (no equilibrium ``deformed.png`` nor field maps), and
        ``response.png``: each load case's summed target displacement against time, the
        optimised and the intuitive designs."""
        still = tuple(p for p in electrodes.PARTS if p not in EQUILIBRIUM_PARTS)
        gap, _ = electrodes.produce(self._optimizer, out, phis, intuitive_phis, still)
        self.response_png(out, phis, intuitive_phis)
        return {"mask_min_gap_mm": gap}

    def response_png(self, out: Path, phis: np.ndarray, intuitive_phis: np.ndarray) -> None:
        """``response.png``: every load case of the two designs marched. Collective."""
        from dea_fenicsx.app.timeresponse import marched_case_responses

        objective = self._optimizer.objective
        marched_case_responses(objective, out, phis, intuitive_phis, self.cfg, self.comm)


RunKind = OneElectrode | SeveralElectrodes | TimeDesign | TimeElectrodes


def kind_of(cfg: Config) -> type[RunKind]:
    """The kind of run of ``cfg``: one electrode or several, at equilibrium or for their
    time response."""
    if cfg.time is not None:
        return TimeElectrodes if cfg.electrodes else TimeDesign
    return SeveralElectrodes if cfg.electrodes else OneElectrode


#: What of a design a sharp check solves, in its warning (``sharpcheck.failed``): the
#: level sets' own contours (``kind.conforming``) or the mask written and read back
#: (``kind.score``); both checks are of the "optimized" design.
CONTOUR, MASK = "its level-set contour", "its mask read back"


def conforming_or_error(kind: RunKind, phi: np.ndarray, design: str) -> dict:
    """``kind.conforming`` of a design, or ``{"error": ...}`` with a warning when it fails
    (``sharpcheck``: a failed check never loses the finished run)."""
    return sharpcheck.checked(
        lambda: solve_steps(kind.comm, kind.conforming(phi)), design, kind.comm, CONTOUR
    )


def scored_or_error(kind: RunKind, out: Path, phi: np.ndarray, design: str) -> dict:
    """``kind.score`` of a design (its mask solved), or ``{"error": ...}`` with a warning
    when it fails (``sharpcheck``)."""
    return sharpcheck.checked(
        lambda: solve_steps(kind.comm, kind.score(out, phi, design)), design, kind.comm, MASK
    )


def sharp_or_errors(kind: RunKind, checks: list[tuple[str, str, SharpSteps]]) -> list[dict]:
    """The records of several sharp checks (``(design, of, steps)``: ``kind.conforming``,
    ``CONTOUR``; ``kind.score``, ``MASK``), their meshes made side by side
    (``verify.solve_all``), each one's ``{"error": ...}`` with a warning when it fails
    (``sharpcheck.failed``)."""
    done = solve_all(kind.comm, [steps for _, _, steps in checks])
    return [
        sharpcheck.failed(rec, design, kind.comm, of) if isinstance(rec, Exception) else rec
        for (design, of, _), rec in zip(checks, done, strict=True)
    ]
