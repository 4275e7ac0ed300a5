"""The optimisation: the problem (mesh, state and grid transfer of a config), the adjoint
gradient, the optimiser loop and its records, the conforming-mesh check of a result and
the quality benchmark.

How the optimiser works, for a newcomer
=======================================

``Optimizer(problem).run()`` (``optimizer``) is one loop for one electrode or several: a
design is a list of level sets on the grid, one per electrode, and the single electrode is
the list of one. The method itself (the projected Hamilton-Jacobi flow with exact area
multipliers, the non-monotone Armijo test, the stop rule) is described in ``optimizer``'s
module docstring; this page says how the code is put together.

The loop. Each iteration evaluates one trial design and either accepts it or retries:

1. ``_begin_phase``: at the start of a phase with another smoothing, the trial is the
   accepted design itself, holding its areas;
2. ``_evaluate``: solve the trial's state(s), J and, unless deferred, its gradients;
   reject a failed solve, a NaN, a design out of a state constraint's margin, or one that
   fails the acceptance test;
3. rejected, ``_rejected``: halve the step and move the accepted design again; a step that
   has stalled restarts the ladder, follows the unregularised gradient once, or ends the
   phase (``_restart``);
4. accepted, ``_record``: the history row, the callback, the snapshot, the best design;
5. ``_advance``: the new accepted iterate, the grown step, the stop rule (converged: the
   next phase or the end), the next trial (a stalled one: the step cap or the next phase);
6. ``_checkpoint``: the loop state, written in the background while the next iteration
   runs.

The parts the loop composes (each a small object with the interface named here):

- ``objective`` (``objective``): ``solve(phis, gradient)``, ``gradient()`` (deferred
  adjoint of an accepted design), ``reference()`` (the intuitive design's J, the scale),
  ``columns()`` (history columns), ``margin``. ``VoltageObjective`` for one electrode
  (one voltage, a robust objective over ``voltages_kV``, the stability voltage),
  ``LoadCaseObjective`` for ``[[electrodes]]`` (the load cases);
- ``projection`` (``step.ProjectedStep``): the projected step of one level set:
  ``density``, ``project`` (the move that holds an area), ``move``, ``area_fraction``;
- ``trials`` (``trial.TrialStep``): ``trial`` moves every electrode in turn, kept out of
  the others, and reinitialises; ``densities`` per electrode;
- ``acceptance`` (``acceptance.Acceptance``): ``accept`` and ``remember`` (the
  non-monotone references);
- ``stop`` (``stopping.StopRule``): ``converged``, ``stall_ends_phase``, ``after_stall``,
  ``step_cap``, ``cycling`` (a settled cycle of designs, which halves the cap);
  ``stopping.Ladder`` counts the rejections, stalls and cycles of a step ladder;
- ``phases`` (``phases.PhaseSchedule``): the list of ``(at_most, smoothing)`` phases,
  ``next`` and ``enter``, which set the step's constraint and smoothing, the stop rule's
  phase start and the state's Heaviside;
- ``objective.margin`` (``constraints.MarginConstraint``, one electrode): the breakdown
  or tension margin: ``admits`` a trial, ``linearize`` for the next step;
- ``designs`` (``designs.Designs``): how many electrodes, their areas and gap, the
  initial and intuitive designs, and the shape a design has outside the loop. With the
  objective, the only part chosen by whether the config has ``[[electrodes]]``.

The state. Everything that changes from one iteration to the next is one
``loopstate.LoopState``: the next trial and its multipliers, the step, the reference
objective, the ladder, the phase and the areas it holds, the density scale, the
non-monotone references, the last accepted iterate (``loopstate.Iterate``), a state
constraint's feasibility and linearised margin, and the records
(``history.OptimizationResult``: history, best design, counters). The parts hold settings
only (and what the phase sets on them); ``LoopState.arrays`` is the checkpoint and
``LoopState.restore`` reads it back whole, so a resume continues the same loop.

Features that do not apply to several electrodes (a robust objective, a state
constraint, the augmented-Lagrangian method, "at-most", several starts, another initial
design) are refused by the config from one table (``config.electrodes``); the phases,
the smoothing continuation, the ladders and resume work for any number of electrodes.

Modules: ``analysis`` (``Problem``, ``analyse``), ``transfer`` (grid to mesh), ``adjoint``,
``history`` (history, result, checkpoint reading, initial design), ``loopstate``,
``optimizer`` (``Optimizer``), its parts ``objective``, ``designs``, ``step``,
``trial``, ``acceptance``, ``stopping``, ``phases``, ``constraints``; ``voltages`` (the
design voltages of a robust objective, the stability voltage), ``breakdown`` (the KS
measure of the breakdown margin and its gradient), ``loadcases`` (the load cases of
several electrodes), ``verify`` (``conforming_solve``), ``quality``; ``levels`` (``optimize``;
coarse to fine, ``optimization.levels``: one ``Optimizer`` run per level, the design
carried over).

Imports: ``dea_fenicsx.cases``, ``state``, ``levelset``, ``config``, ``base``, ``meshes`` and
the layers below them; not the application.
"""

from dea_fenicsx.optim.adjoint import Adjoint
from dea_fenicsx.optim.analysis import Problem, analyse, design_grid, mesh_params
from dea_fenicsx.optim.history import (
    CHECKPOINT,
    CONVERGED_REASONS,
    FINAL_REASONS,
    HISTORY_CSV,
    HISTORY_FIELDS,
    LOOP_KEYS,
    RESUMABLE_CHANGES,
    CheckpointDamaged,
    CheckpointError,
    LiveHistory,
    OptimizationResult,
    area_ok,
    config_fingerprint,
    history_csv,
    history_header,
    history_line,
    initial_design,
    read_checkpoint,
    resume_checkpoint,
)
from dea_fenicsx.optim.levels import optimize
from dea_fenicsx.optim.loopstate import Iterate, LoopState
from dea_fenicsx.optim.optimizer import Optimizer
from dea_fenicsx.optim.transfer import GridTransfer, bilinear_matrix
from dea_fenicsx.optim.verify import conforming_solve

__all__ = [
    "CHECKPOINT",
    "CONVERGED_REASONS",
    "FINAL_REASONS",
    "HISTORY_CSV",
    "HISTORY_FIELDS",
    "LOOP_KEYS",
    "RESUMABLE_CHANGES",
    "Adjoint",
    "CheckpointDamaged",
    "CheckpointError",
    "GridTransfer",
    "Iterate",
    "LiveHistory",
    "LoopState",
    "OptimizationResult",
    "Optimizer",
    "Problem",
    "analyse",
    "area_ok",
    "bilinear_matrix",
    "config_fingerprint",
    "conforming_solve",
    "design_grid",
    "history_csv",
    "history_header",
    "history_line",
    "initial_design",
    "mesh_params",
    "optimize",
    "read_checkpoint",
    "resume_checkpoint",
]
