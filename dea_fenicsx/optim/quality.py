"""``dea-fenicsx bench --quality``: how good the optimised designs are, sharp against sharp.

Runs the optimiser on Cases I-III and on seeded generated cases (1-4 targets at random
points and directions, f in [0.3, 0.6], neo-Hookean and Gent), each in "equal" and
"at-most" mode, and solves the intuitive design, the same-area intuitive design and the
optimised design with a sharp electrode on a conforming mesh (``bench`` passes the solve
of each design's mask, ``app.maskcheck``; the level set's contour, ``verify.conforming_solve``,
beside it). One JSON record per run and a Markdown table (the README's).
"""

from __future__ import annotations

import time

import numpy as np
from mpi4py import MPI

from dea_fenicsx import config
from dea_fenicsx.cases import intuitive_same_area
from dea_fenicsx.config import Config
from dea_fenicsx.optim.analysis import Problem
from dea_fenicsx.optim.optimizer import Optimizer
from dea_fenicsx.optim.verify import conforming_solve

MODES = ("equal", "at-most")


def generated_case(seed: int) -> Config:
    """A reproducible random case: 1-4 targets, f in [0.3, 0.6], neo-Hookean or Gent.

    The intuitive design is the half-plane behind the targets' centroid, normal to their
    mean direction, or, when the directions nearly cancel (mean shorter than 0.3), the
    electrode outside a 10 mm disk around the centroid (the Case III pattern).
    """
    rng = np.random.default_rng(seed)
    count = int(rng.integers(1, 5))
    points = rng.uniform(-12.0, 12.0, size=(count, 2))
    angles = rng.uniform(0.0, 2 * np.pi, size=count)
    directions = np.column_stack([np.cos(angles), np.sin(angles)])
    mean = directions.mean(axis=0)
    centre = points.mean(axis=0)
    if np.hypot(*mean) > 0.3:
        design = {
            "intuitive": "half-plane",
            "point_mm": centre.tolist(),
            "normal": (mean / np.hypot(*mean)).tolist(),
        }
    else:
        design = {"intuitive": "outside-disk", "point_mm": centre.tolist(), "radius_mm": 10.0}
    material = "gent" if seed % 2 else "neo-hookean"
    raw = {
        "name": f"generated{seed}",
        "material": {"model": material},
        "targets": [
            {"point_mm": p.tolist(), "direction": d.tolist()}
            for p, d in zip(points, directions, strict=True)
        ],
        "design": design,
        "optimization": {"area_fraction": round(float(rng.uniform(0.3, 0.6)), 3)},
    }
    return config.from_dict(raw)


def settled(history: list[dict], window: int = 50) -> bool:
    """Issue 16's test of a settled run: over the last ``window`` iterations the area
    stays within 1 % of its final value and J within 0.2 % of its final value."""
    tail = history[-window:]
    area = np.array([r["area_fraction"] for r in tail])
    J = np.array([r["objective_mm"] for r in tail])
    return bool(
        np.all(np.abs(area - area[-1]) <= 0.01 * abs(area[-1]))
        and np.all(np.abs(J - J[-1]) <= 0.002 * abs(J[-1]))
    )


def area_error_percent(history: list[dict], f: float, mode: str) -> float:
    """Largest error of the sharp area of the accepted iterates after the first (the
    initial design) relative to f (%): ``|A - f|`` ("equal"), the excess ``A - f``
    ("at-most")."""
    area = np.array([r["area_fraction"] for r in history[1:]])
    if area.size == 0:
        return 0.0
    error = area - f if mode == "at-most" else np.abs(area - f)
    return float(max(error.max(), 0.0) / f * 100)


def evaluate(
    cfg: Config,
    mode: str,
    comm: MPI.Comm = MPI.COMM_WORLD,
    petsc: dict | None = None,
    solver: dict | None = None,
    score=None,
    **changes,
) -> dict:
    """Optimise ``cfg`` in ``mode`` and compare with its intuitive designs, sharp.

    ``changes`` are ``config.replace`` arguments (e.g. a coarser mesh for a test);
    ``petsc``: PETSc options over the case's ``solver.petsc``, ``solver`` strategies over
    its ``[solver]`` keys (``bench --petsc``, ``--solver``). ``score(problem, phi, name)``
    gives a design's sharp record (``objective_mm``, ``electrode_area_fraction``; the
    application passes the solve of its mask); default, and beside it as
    ``optimized_contour_sharp_mm``, the level set's contour (``verify.conforming_solve``).
    """
    if petsc:
        changes["petsc_options"] = {**cfg.petsc_options, **petsc}
    if solver:
        changes["strategies"] = {**cfg.strategies, **solver}
    cfg = config.replace(
        cfg, **{"optimization": {**cfg.optimization, "area_constraint": mode}, **changes}
    )
    t0 = time.perf_counter()
    problem = Problem.build(cfg, comm)
    result = Optimizer(problem).run()
    wall = time.perf_counter() - t0
    grid = problem.grid
    designs = {
        "intuitive": problem.intuitive(),
        "same_area": intuitive_same_area(cfg, grid),
        "optimized": result.phi,
    }
    contour = conforming_solve(cfg, grid, result.phi, comm=comm)
    sharp = {
        k: score(problem, phi, k)
        if score is not None
        else (contour if k == "optimized" else conforming_solve(cfg, grid, phi, comm=comm))
        for k, phi in designs.items()
    }
    j = {k: v["objective_mm"] for k, v in sharp.items()}
    return {
        "sharp_of": "contour" if score is None else "mask",
        "mask_check": sharp["optimized"].get("mask_check"),
        "optimized_contour_sharp_mm": contour["objective_mm"],
        "case": cfg.name,
        "mode": mode,
        "area_fraction_target": cfg.area_fraction,
        "material": cfg.material,
        "targets": len(cfg.targets),
        "intuitive_sharp_mm": j["intuitive"],
        "intuitive_area_fraction": sharp["intuitive"]["electrode_area_fraction"],
        "same_area_sharp_mm": j["same_area"],
        "optimized_sharp_mm": j["optimized"],
        "optimized_smoothed_mm": result.best_objective_mm,
        "area_fraction": sharp["optimized"]["electrode_area_fraction"],
        "improvement_percent": 100 * (j["optimized"] - j["intuitive"]) / abs(j["intuitive"]),
        "improvement_same_area_percent": 100
        * (j["optimized"] - j["same_area"])
        / abs(j["same_area"]),
        "iterations": result.iterations,
        "converged": result.converged,
        "settled": settled(result.history),
        "max_area_error_percent": area_error_percent(result.history, cfg.area_fraction, mode),
        "reason": result.reason,
        "optimization_wall_s": wall,
    }


def run(
    generated: int = 6, seed: int = 0, cases=("case1", "case2", "case3"), modes=MODES, **changes
) -> list[dict]:
    """Every case (built-in, then ``generated`` seeded ones) in every mode (``changes``:
    ``evaluate``'s keywords)."""
    configs = [config.load(c) for c in cases]
    configs += [generated_case(seed + k) for k in range(generated)]
    return [evaluate(cfg, mode, **changes) for cfg in configs for mode in modes]


def table(rows: list[dict]) -> str:
    """The Markdown table of ``run``'s records (mm, %, s)."""
    head = (
        "| case | mode | f | intuitive sharp (mm) | same-area intuitive sharp (mm) | "
        "optimised sharp (mm) | area | improvement | vs same area | iterations | converged "
        "| settled (last 50) | area error (max %) | wall (s) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = [
        f"| {r['case']} | {r['mode']} | {r['area_fraction_target']:g} | "
        f"{r['intuitive_sharp_mm']:.3f} | {r['same_area_sharp_mm']:.3f} | "
        f"{r['optimized_sharp_mm']:.3f} | {r['area_fraction']:.3f} | "
        f"{r['improvement_percent']:+.1f} % | {r['improvement_same_area_percent']:+.1f} % | "
        f"{r['iterations']} | {'yes' if r['converged'] else 'no'} | "
        f"{'yes' if r['settled'] else 'no'} | {r['max_area_error_percent']:.2f} | "
        f"{r['optimization_wall_s']:.1f} |"
        for r in rows
    ]
    return head + "\n".join(lines) + "\n"
