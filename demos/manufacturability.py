# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The cost of manufacturability (issue 31)
#
# A fabricated electrode is the mask a person cuts a stencil from: no feature narrower
# than the cutter and the brush allow, no specks or pinholes, every island wired at the
# frame. This demo optimises Cases I-III with `design.min_feature_mm` = 0 (unconstrained),
# 0.5, 1 and 2 mm (prestretched, where the mask is drawn) and `design.min_area_mm2` =
# the area of a disk of that diameter, the wiring off in every row (on by default; the
# table is the cost of the feature size alone), and scores every design by its mask: the
# `mask.dxf` that `optimize` writes, read back, meshed conforming to its polygons and
# solved (`result.json["objective_sharp_mm"]`), with the mask's check
# (`result.json["mask_check"]`: smallest width and gap, islands, holes, unwired islands).
#
# ```bash
# python demos/manufacturability.py                        # Cases I-III, 4 sizes, to convergence
# python demos/manufacturability.py --cases case1 --sizes 0 1
# python demos/manufacturability.py --replot               # the table from the run folders
# python demos/manufacturability.py --small                # seconds (used by the tests)
# ```
#
# The table compares each constrained design with the unconstrained one of its case:
# `vs unconstrained` is the loss of the sharp objective for being manufacturable at that
# size. The optimiser enforces the feature size only where `design.min_feature_mm` is
# enforced during the optimisation; without it the rows differ only in what the check
# finds.

# %%
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)
from _common import say

from dea_fenicsx import config  # noqa: E402
from dea_fenicsx.app.designs import improvement, percent_text  # noqa: E402
from dea_fenicsx.app.run import optimize_case  # noqa: E402

p = _common.parser("Cases I-III optimised at minimum feature sizes, scored by their masks")
p.add_argument("--cases", nargs="+", default=None, help="built-in cases or TOML files")
p.add_argument("--sizes", type=float, nargs="+", default=None, help="min feature (mm)")
p.add_argument("--max-iter", type=int, default=None, help="iteration cap per run")
p.add_argument("--replot", action="store_true", help="the table from earlier run folders")
args = _common.parse(p, "manufacturability")
overrides: dict = {}
if args.small:
    defaults = {"cases": ["case1"], "sizes": [0.0, 1.0], "max_iter": 2}
    overrides = {"mesh.n": 8, "levelset.grid": 21, "levelset.smoothing_mm": 2.0}
else:
    defaults = {"cases": ["case1", "case2", "case3"], "sizes": [0.0, 0.5, 1.0, 2.0]}
for key, value in defaults.items():
    if getattr(args, key) is None:
        setattr(args, key, value)


# %% [markdown]
# ## One optimisation per case and size


# %%
def _run(case: str, size: float) -> dict:
    """The result record of ``case`` at minimum feature ``size`` (mm): its run folder's
    ``result.json`` with ``--replot``, else a fresh optimisation."""
    folder = args.out / f"{Path(case).stem}-{size:g}mm"
    if args.replot:
        return json.loads((folder / "result.json").read_text())
    # the wiring off in every row (the default is on): the table is the cost of the
    # feature size alone, against the design with nothing held
    keys = {
        **overrides,
        "design.min_feature_mm": size,
        "design.min_area_mm2": math.pi * (0.5 * size) ** 2,
        "design.wiring": False,
    }
    cfg = config.load(case, overrides=keys)
    return optimize_case(cfg, folder, max_iter=args.max_iter, quiet=True, pictures=False)


def _check_text(check: dict) -> str:
    """The mask check in a table cell: width / gap (mm), unwired islands, verdict."""
    width, gap = check["feature_width_mm"]["value"], check["gap_mm"]["value"]
    cell = f"{'-' if width is None else f'{width:.2f}'} / {'-' if gap is None else f'{gap:.2f}'}"
    return (
        f"{cell}, {check['islands']} islands ({check['unwired_islands']['count']} unwired), "
        f"{'pass' if check['pass'] else 'fail'}"
    )


rows = []
for case in args.cases:
    free = None
    for size in sorted(set(args.sizes)):
        r = _run(case, size)
        free = r if size == 0 else free
        base = None if free is None else free.get("objective_sharp_mm")
        rows.append(
            {
                "case": Path(case).stem,
                "min_feature_mm": size,
                "objective_sharp_mm": r.get("objective_sharp_mm"),
                "intuitive_sharp_mm": r["intuitive"].get("objective_sharp_mm"),
                "improvement_percent": r.get("improvement_percent"),
                "vs_unconstrained_percent": improvement(r.get("objective_sharp_mm"), base),
                "iterations": r["iterations"],
                "reason": r["reason"],
                "mask_check": _check_text(r["mask_check"]) if "mask_check" in r else "-",
            }
        )
        say(f"  {case} at {size:g} mm: {rows[-1]}")

# %% [markdown]
# ## The table (the README's "cost of manufacturability")


# %%
def _mm(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


lines = [
    "| case | min feature (mm) | mask sharp (mm) | vs intuitive | vs unconstrained | "
    "width / gap (mm), islands, check | iterations (stop) |",
    "|---|---|---|---|---|---|---|",
]
for r in rows:
    lines.append(
        f"| {r['case']} | {r['min_feature_mm']:g} | {_mm(r['objective_sharp_mm'])} | "
        f"{percent_text(r['improvement_percent'])} | "
        f"{percent_text(r['vs_unconstrained_percent'])} | {r['mask_check']} | "
        f"{r['iterations']} ({r['reason']}) |"
    )
table = "\n".join(lines)
say("\n" + table)
if _common.COMM.rank == 0:
    (args.out / "manufacturability.md").write_text(table + "\n")
_common.write_json(args.out / "manufacturability.json", rows)
