# %% [markdown]
# # Designs that survive the voltage they are used at (Case I)
#
# The optimised Case I pattern gains more over the intuitive half-plane the higher the
# voltage, but its equilibrium branch ends (a limit point, pull-in) before the intuitive
# design's. Here three Case I designs are compared over 0-8 kV:
#
# - **intuitive**: the left half-plane;
# - **6 kV**: optimised at the design voltage, as `make run` does;
# - **robust**: optimised for the mean displacement over several voltages,
#   $J = \sum_k w_k J(V_k)$ with `optimization.voltages_kV` and `voltage_weights`, each
#   state warm-started along its own voltage, and $dJ/d\phi = \sum_k w_k\,dJ_k/d\phi$ from
#   one adjoint per voltage; with `optimization.stable_up_to_kV` $= V_s$ every accepted
#   design keeps a stable equilibrium at $V_s$ (a state that converges there, whose
#   condensed tangent $S$ has a positive smallest eigenvalue $\mu$ in $S u = \mu M u$).
#   It starts from the intuitive design moved to the area $f$ (`optimization.initial =
#   "intuitive"`), which is stable at $V_s$; the holes pattern is not;
# - **breakdown**: optimised at 6 kV with the breakdown constraint (`breakdown.constraint`,
#   `breakdown.safety` $= s$): the KS mean $G$ of $E_t/(s\,E_B(\lambda))$ over the
#   electrode, its first-order change held within the margin left at each step (adjoint
#   gradient), every accepted design with $\max E_t/E_B \le s$. $s = 0.31$ lies between
#   the intuitive design's ratio (0.302) and the 6 kV design's (0.311), from the intuitive
#   start.
#
# Each design's branch is continued to its end (`stability.critical_voltage`, to 0.01 kV,
# a limit point told apart from a solver failure by $\mu^2 \to 0$), and each is solved with
# a sharp electrode on a conforming mesh at 6, 7 and 7.5 kV, where it still has an
# equilibrium there.
#
# Run: `python demos/robust_design.py` (or under `mpirun -n 2`; `--small` for a quick
# check). Output: `demos/output/robust_design/`.

# %%
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)
import numpy as np  # noqa: E402

from dea_fenicsx import load_config, optimize  # noqa: E402
from dea_fenicsx.app.sweep import sweep_design  # noqa: E402
from dea_fenicsx.optim import conforming_solve  # noqa: E402
from dea_fenicsx.optim.analysis import Problem  # noqa: E402
from dea_fenicsx.state import SolverDivergedError, stability  # noqa: E402

p = _common.parser("Case I designed at 6 kV and robustly over 6-7.5 kV, swept to 8 kV")
p.add_argument("--stable-up-to", type=float, default=7.7, metavar="KV", help="V_s (kV)")
p.add_argument("--safety", type=float, default=0.31, help="breakdown.safety of design (c)")
args = _common.parse(p, "robust_design")
small = _common.SMALL_CASE if args.small else {}
max_iter = 3 if args.small else None
say = _common.say

# %% [markdown]
# ## The two optimisations
#
# The robust objective weighs 6, 7 and 7.5 kV equally.

# %%
designs = {}
base = load_config("case1", overrides=small)
designs["6 kV"] = optimize(base, out=args.out / "6kV", max_iter=max_iter, pictures=False)
robust_cfg = load_config(
    "case1",
    overrides={
        **small,
        "optimization.voltages_kV": [6.0, 7.0, 7.5],
        "optimization.stable_up_to_kV": args.stable_up_to,
        "optimization.initial": "intuitive",
    },
)
designs["robust"] = optimize(robust_cfg, out=args.out / "robust", max_iter=max_iter, pictures=False)
# (c) the breakdown constraint at a safety between the intuitive design's breakdown ratio
# (0.302 at 6 kV) and the 6 kV design's (0.311): the field must stay below 31 % of E_B
breakdown_cfg = load_config(
    "case1",
    overrides={
        **small,
        "breakdown.constraint": True,
        "breakdown.safety": args.safety,
        "optimization.initial": "intuitive",
    },
)
designs["breakdown"] = optimize(
    breakdown_cfg, out=args.out / "breakdown", max_iter=max_iter, pictures=False
)
for name, res in designs.items():
    rec = res.record
    say(
        f"{name}: {rec['iterations']} iterations ({rec['reason']}), area {rec['area_fraction']:.3f}"
        f", breakdown ratio {rec['breakdown_ratio_max']:.4f} at 6 kV"
    )

# %% [markdown]
# ## Sweeps to 8 kV and the ends of the branches
#
# One problem (mesh, forms) solves every design; $\alpha(V) = J/J_{intuitive} - 1$.

# %%
problem = Problem.build(base)
spectrum = stability.TangentSpectrum(problem.state)
phis = {"intuitive": problem.intuitive(), **{k: r.phi for k, r in designs.items()}}
top = 8.0
voltages = np.linspace(0.0, top * 1e3, 5 if args.small else 17)
sweeps, critical = {}, {}
for name, phi in phis.items():
    sweeps[name] = sweep_design(problem, phi, name, voltages)
    crit = stability.critical_voltage(
        problem.state, sweeps[name].last_converged_kV * 1e3, voltages[1], spectrum=spectrum
    ).record()
    critical[name] = crit
    say(f"{name}: {stability.describe(crit)}")

# %% [markdown]
# ## Sharp electrodes at 6, 7 and 7.5 kV

# %%
sharp_kV = (6.0, 7.0, 7.5)
rows = []
for name, phi in phis.items():
    row = {"design": name, "critical_voltage_kV": critical[name]["critical_voltage_kV"]}
    for v in sharp_kV:
        cfg_v = load_config("case1", overrides={**small, "loading.voltage_kV": v})
        try:
            row[f"sharp_{v:g}kV_mm"] = conforming_solve(cfg_v, problem.grid, phi)["objective_mm"]
        except SolverDivergedError:
            row[f"sharp_{v:g}kV_mm"] = None  # no equilibrium: past the design's limit point
    rows.append(row)
ref = rows[0]
say(f"{'design':<10} {'critical':>9} " + " ".join(f"{v:>7g} kV (alpha)" for v in sharp_kV))
for row in rows:
    cells = []
    for v in sharp_kV:
        j, j0 = row[f"sharp_{v:g}kV_mm"], ref[f"sharp_{v:g}kV_mm"]
        if j is None:
            cells.append(f"{'unstable':>17}")
        else:
            alpha = f"{100 * (j - j0) / abs(j0):+5.1f} %" if j0 else "  n/a"
            cells.append(f"{j:8.3f} ({alpha})")
    say(f"{row['design']:<10} {row['critical_voltage_kV']:9.3f} " + " ".join(cells))
_common.write_csv(args.out / "robust_design.csv", rows)
_common.write_json(args.out / "robust_design.json", {"designs": rows, "critical": critical})

# %% [markdown]
# ## The figure: displacement against voltage (the paper's Fig. 10) and the patterns

# %%
if _common.COMM.rank == 0:
    plt = _common.pyplot()
    fig, axes = plt.subplots(1, 1 + len(phis), figsize=(5.2 + 3.6 * len(phis), 4.4))
    colours = {"intuitive": "tab:gray", "6 kV": "tab:blue", "robust": "tab:red"}
    colours["breakdown"] = "tab:green"
    ax = axes[0]
    for name, s in sweeps.items():
        c = critical[name]["critical_voltage_kV"]
        label = f"{name} (critical {c:.2f} kV)"
        ax.plot(s.voltages_kV, s.objective_mm, "o-", ms=3, color=colours[name], label=label)
        ax.axvline(c, color=colours[name], ls=":", lw=1.2)
    ax.set_xlabel("voltage (kV)")
    ax.set_ylabel("displacement of O along x (mm, smoothed electrode)")
    ax.set_xlim(0, max(top, *(c["critical_voltage_kV"] for c in critical.values())) + 0.3)
    ax.legend(loc="upper left")
    ax.set_title("Case I: sweeps and critical voltages (dotted)")
    g = problem.grid
    for axp, (name, phi) in zip(axes[1:], phis.items(), strict=True):
        axp.contourf(g.x * 1e3, g.y * 1e3, phi, levels=[0, np.inf], colors=[colours[name]])
        axp.contour(g.x * 1e3, g.y * 1e3, phi, levels=[0], colors="k", linewidths=0.6)
        axp.set_aspect("equal")
        axp.set_title(f"{name} (reference configuration, mm)", fontsize=10)
        axp.plot(0, 0, "k+", ms=10)
    fig.tight_layout()
    fig.savefig(args.out / "robust_design.png", dpi=130)
    say(f"wrote {args.out / 'robust_design.png'}")

# %% [markdown]
# ## What we measured
#
# Default settings, serial (sharp electrodes): the 6 kV design gains +5.7 % at 6 kV and
# +11.9 % at 7 kV but its branch ends at 7.45 kV (a limit point: the smallest tangent
# eigenvalue falls to 0.14 of its 0 kV value), against 7.79 kV for the intuitive
# half-plane. The intuitive design's end is *not* a limit point (the eigenvalue is still
# 0.64 of its 0 kV value): Newton fails there with a NaN residual, and its smallest
# principal nominal stress crosses 0 at 7.76 kV (loss of tension at the electrode edge
# next to the centre, -4.5 kPa at 7.78 kV), which `tension.constraint` can keep away. The
# robust design with `stable_up_to_kV = 7.7` stops after 6 iterations at the edge of the
# stable set (every step that gains at 7-7.5 kV lowers the critical voltage below 7.7 kV
# and is rejected), 11.5-12.6 % below the intuitive design. The breakdown design (safety
# 0.31) equals the intuitive design at 6 kV and gains +4.3 % at 7 kV, its breakdown ratio
# 0.307 at 6 kV, its branch ending at 7.49 kV. So the target (stable to 7.8 kV and
# +15 % at 7.5 kV) is not reached: the designs found trade gain for critical voltage
# along 6 kV (+5.7 %, 7.45 kV), breakdown (+0.0 %, 7.49 kV), intuitive (0, 7.79 kV); step
# rejection at the stability voltage does not find the designs in between, which needs the
# eigenvalue as a constraint with its sensitivity.
