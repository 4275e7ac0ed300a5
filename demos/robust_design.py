# %% [markdown]
# # Designs that survive the voltage they are used at (Case I)
#
# The optimised Case I pattern gains more over the intuitive half-plane the higher the
# voltage, but its equilibrium branch ends before the intuitive design's. Here Case I
# designs are compared over 0-8 kV:
#
# - **intuitive**: the left half-plane (area 0.5; every optimised design has $f = 0.45$);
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
#   start;
# - **the trade-off family**: the robust objective over 6, 7 and 7.5 kV from the intuitive
#   start, without a constraint and with the loss-of-tension constraint
#   (`tension.constraint`: the smallest in-plane principal nominal stress $s_{min} \ge s_b$
#   = `tension.min_stress_kPa` at every design voltage) for a range of bounds $s_b$.
#
# Each design's branch is continued from the prestretch in steps of 0.5 kV to its end
# (`stability.critical_voltage`, located to 0.01 kV), recording along the path the
# displacement, the smallest condensed-tangent eigenvalue $\mu$ and the smallest principal
# nominal stress $s_{min}$. What ends the branches: the intuitive design loses tension
# first ($s_{min}$ crosses 0 at 7.76 kV, at the electrode edge next to the centre), with
# $\mu$ still 0.59 of its 0 kV value. The plane membrane model has no wrinkling, so the
# compressed region softens the tangent fast: $\mu/\mu_0$ is 0.47 at the last converged
# voltage of the continuation, 7.78 kV, where Newton fails (a NaN residual); with finer
# steps (0.02 kV, halved on failure) $\mu^2/\mu_0^2$ falls ever faster, 0.23, 0.08, 0.05 at
# 7.780, 7.7875, 7.7881 kV. So the branch ends at a limit point a few hundredths of a kV
# after the loss of tension; $\mu$ does not reach 0 on the computed path because Newton's
# basin shrinks with it. (An earlier version of this demo restarted the continuation by a
# ramp from the prestretch at a voltage past the loss of tension: that ramp lands on
# another equilibrium, $s_{min} = -22$ kPa and $\mu/\mu_0 = 0.64$, hence its "not a limit
# point".) The plot shows $\mu/\mu_0$ along each path as measured, the loss of tension
# marked.
#
# Each design is solved with a sharp electrode on a conforming mesh at 6, 7 and 7.5 kV,
# where it still has an equilibrium there; the trade-off figure plots the sharp gain at
# 7.5 kV over the intuitive design against the critical voltage, with the target
# (at least 7.8 kV and +15 %) shaded.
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
from dea_fenicsx.optim import conforming_solve  # noqa: E402
from dea_fenicsx.optim.analysis import Problem  # noqa: E402
from dea_fenicsx.state import SolverDivergedError, margins, stability  # noqa: E402

p = _common.parser("Case I designed at 6 kV and robustly over 6-7.5 kV, swept to 8 kV")
p.add_argument("--stable-up-to", type=float, default=7.7, metavar="KV", help="V_s (kV)")
p.add_argument("--safety", type=float, default=0.31, help="breakdown.safety of design (c)")
p.add_argument(
    "--bounds",
    type=float,
    nargs="*",
    default=[0.0, 10.0, 20.0],
    metavar="KPA",
    help="tension.min_stress_kPa of the trade-off family",
)
args = _common.parse(p, "robust_design")
small = _common.SMALL_CASE if args.small else {}
max_iter = 3 if args.small else None
bounds = args.bounds[:1] if args.small else args.bounds
say = _common.say

# %% [markdown]
# ## The optimisations
#
# The robust objective weighs 6, 7 and 7.5 kV equally.

# %%
ROBUST = {"optimization.voltages_kV": [6.0, 7.0, 7.5], "optimization.initial": "intuitive"}


def design(name: str, folder: str, overrides: dict):
    """Optimise Case I with ``overrides`` (on top of the small settings) into ``folder``."""
    cfg = load_config("case1", overrides={**small, **overrides})
    res = optimize(cfg, out=args.out / folder, max_iter=max_iter, pictures=False)
    rec = res.record
    say(
        f"{name}: {rec['iterations']} iterations ({rec['reason']}), area {rec['area_fraction']:.3f}"
        f", breakdown ratio {rec['breakdown_ratio_max']:.4f} at 6 kV"
    )
    return res.phi


settings = {
    "6 kV": {},
    "robust": {**ROBUST, "optimization.stable_up_to_kV": args.stable_up_to},
    # the breakdown constraint at a safety between the intuitive design's breakdown ratio
    # (0.302 at 6 kV) and the 6 kV design's (0.311): the field must stay below 31 % of E_B
    "breakdown": {
        "breakdown.constraint": True,
        "breakdown.safety": args.safety,
        "optimization.initial": "intuitive",
    },
    "robust, free": ROBUST,
}
folders = {"6 kV": "6kV", "robust": "robust", "breakdown": "breakdown", "robust, free": "free"}
for bound in bounds:
    name = f"tension {bound:g} kPa"
    settings[name] = {**ROBUST, "tension.constraint": True, "tension.min_stress_kPa": bound}
    folders[name] = f"tension{bound:g}"
phis = {}
for name, overrides in settings.items():
    phis[name] = design(name, folders[name], overrides)

# %% [markdown]
# ## Continuation to the end of each branch
#
# One problem (mesh, forms) solves every design; from the prestretch in steps of 0.5 kV,
# the first failed step bisected to 0.01 kV. Along the path: the displacement of O, $\mu$
# and $s_{min}$.

# %%
base = load_config("case1", overrides=small)
problem = Problem.build(base)
spectrum = stability.TangentSpectrum(problem.state)
phis = {"intuitive": problem.intuitive(), **phis}
paths, critical = {}, {}
for name, phi in phis.items():
    path = {"voltage_kV": [], "objective_mm": [], "eigenvalue": [], "min_stress_kPa": []}

    def record(volts: float, mu: float, path=path) -> None:
        """Keep the state's displacement, eigenvalue and smallest stress at ``volts``."""
        path["voltage_kV"].append(volts / 1e3)
        path["objective_mm"].append(-problem.state.objective() * 1e3)
        path["eigenvalue"].append(mu)
        path["min_stress_kPa"].append(margins.evaluate(problem.state)["min_principal_stress_kPa"])

    problem.set_levelset(phi)
    critical[name] = stability.critical_voltage(
        problem.state, 0.0, 500.0, spectrum=spectrum, on_step=record
    ).record()
    paths[name] = path
    say(f"{name}: {stability.describe(critical[name])}")


def tension_lost_kV(path: dict) -> float | None:
    """The voltage (kV) where ``min_stress_kPa`` first crosses 0 along a path (linear
    interpolation; None: it stays positive)."""
    v, s = path["voltage_kV"], path["min_stress_kPa"]
    for k in range(1, len(v)):
        if s[k] <= 0 < s[k - 1]:
            return v[k - 1] + (v[k] - v[k - 1]) * s[k - 1] / (s[k - 1] - s[k])
    return None


# %% [markdown]
# ## Sharp electrodes at 6, 7 and 7.5 kV and the trade-off

# %%
sharp_kV = (6.0, 7.0, 7.5)
rows = []
for name, phi in phis.items():
    crit = critical[name]
    row = {
        "design": name,
        "settings": ", ".join(f"{k} = {v}" for k, v in settings.get(name, {}).items()),
        "critical_voltage_kV": crit["critical_voltage_kV"],
        "limit_point": crit["limit_point"],
        "eigenvalue_ratio_at_end": crit["eigenvalue_ratio"],
        "tension_lost_kV": tension_lost_kV(paths[name]),
    }
    for v in sharp_kV:
        cfg_v = load_config("case1", overrides={**small, "loading.voltage_kV": v})
        try:
            row[f"sharp_{v:g}kV_mm"] = conforming_solve(cfg_v, problem.grid, phi)["objective_mm"]
        except SolverDivergedError:
            row[f"sharp_{v:g}kV_mm"] = None  # no equilibrium: past the design's branch end
    rows.append(row)
ref = rows[0]
for row in rows:
    for v in sharp_kV:
        j, j0 = row[f"sharp_{v:g}kV_mm"], ref[f"sharp_{v:g}kV_mm"]
        ok = j is not None and j0
        row[f"gain_{v:g}kV_percent"] = 100 * (j - j0) / abs(j0) if ok else None
say(f"{'design':<18} {'critical':>9} " + " ".join(f"{v:>7g} kV (gain)" for v in sharp_kV))
for row in rows:
    cells = []
    for v in sharp_kV:
        j, gain = row[f"sharp_{v:g}kV_mm"], row[f"gain_{v:g}kV_percent"]
        if j is None:
            cells.append(f"{'no equilibrium':>17}")
        else:
            cells.append(f"{j:8.3f} ({'  n/a' if gain is None else f'{gain:+5.1f} %'})")
    say(f"{row['design']:<18} {row['critical_voltage_kV']:9.3f} " + " ".join(cells))
target = {"critical_voltage_kV": 7.8, "gain_7.5kV_percent": 15.0, "gain_6kV_percent": 0.0}
reached = [
    r["design"]
    for r in rows
    if r["critical_voltage_kV"] >= target["critical_voltage_kV"]
    and (r["gain_7.5kV_percent"] or -np.inf) >= target["gain_7.5kV_percent"]
    and (r["gain_6kV_percent"] or -np.inf) >= target["gain_6kV_percent"]
]
say(f"issue 18's target (>= 7.8 kV, >= +15 % at 7.5 kV, >= 0 % at 6 kV): {reached or 'none'}")
_common.write_csv(args.out / "robust_design.csv", rows)
_common.write_csv(args.out / "tradeoff.csv", rows)
_common.write_json(
    args.out / "robust_design.json",
    {"designs": rows, "critical": critical, "paths": paths, "target": target, "reached": reached},
)

# %% [markdown]
# ## The figures: displacement and $\mu$ along the paths, the patterns, the trade-off

# %%
if _common.COMM.rank == 0:
    plt = _common.pyplot()
    palette = [c for c in plt.rcParams["axes.prop_cycle"].by_key()["color"] if c != "#7f7f7f"]
    colours = {name: palette[k % len(palette)] for k, name in enumerate(list(phis)[1:])}
    colours["intuitive"] = "tab:gray"
    ncols = max(4, (len(phis) + 1) // 2)
    fig = plt.figure(figsize=(3.4 * ncols, 10.0))
    grid = fig.add_gridspec(3, ncols, height_ratios=[1.25, 1.0, 1.0])
    ax = fig.add_subplot(grid[0, : ncols // 2])
    ax_mu = fig.add_subplot(grid[0, ncols // 2 :])
    for name, path in paths.items():
        c = critical[name]["critical_voltage_kV"]
        ax.plot(path["voltage_kV"], path["objective_mm"], ".-", ms=3, color=colours[name])
        ax.axvline(c, color=colours[name], ls=":", lw=1.0)
        mu = np.array(path["eigenvalue"]) / critical[name]["min_eigenvalue_0kV"]
        label = f"{name} (end {c:.2f} kV)"
        ax_mu.plot(path["voltage_kV"], mu, ".-", ms=3, color=colours[name], label=label)
        lost = tension_lost_kV(path)
        if lost is not None:
            ax_mu.plot(lost, np.interp(lost, path["voltage_kV"], mu), "v", color=colours[name])
    ax.set_xlabel("voltage (kV)")
    ax.set_ylabel("displacement of O along x (mm, smoothed electrode)")
    ax.set_title("Case I: continuation to the end of each branch (dotted)")
    ax_mu.set_xlabel("voltage (kV)")
    ax_mu.set_ylabel(r"smallest tangent eigenvalue $\mu/\mu_{0\,kV}$")
    lowest = min(
        np.min(p["eigenvalue"]) / critical[n]["min_eigenvalue_0kV"] for n, p in paths.items()
    )
    ax_mu.set_ylim(min(0.0, lowest) - 0.05, 1.05)  # below 0: a converged unstable state
    ax_mu.axhline(0.0, color="k", lw=0.5)
    ax_mu.set_title(r"$\mu$ along the path ($\blacktriangledown$: $s_{min}$ = 0, loss of tension)")
    ax_mu.legend(loc="lower left", fontsize=8)
    g = problem.grid
    for k, (name, phi) in enumerate(phis.items()):
        axp = fig.add_subplot(grid[1 + k // ncols, k % ncols])
        axp.contourf(g.x * 1e3, g.y * 1e3, phi, levels=[0, np.inf], colors=[colours[name]])
        axp.contour(g.x * 1e3, g.y * 1e3, phi, levels=[0], colors="k", linewidths=0.6)
        axp.set_aspect("equal")
        axp.set_title(f"{name} (reference, mm)", fontsize=10)
        axp.plot(0, 0, "k+", ms=10)
    fig.tight_layout()
    fig.savefig(args.out / "robust_design.png", dpi=110)
    say(f"wrote {args.out / 'robust_design.png'}")

    fig, axes = plt.subplots(1, 2, figsize=(13.0, 5.4), sharex=True)
    crits = [r["critical_voltage_kV"] for r in rows]
    left, right = min(crits) - 0.05, max(7.9, *crits) + 0.05
    for ax, v in zip(axes, (7.5, 7.0), strict=True):
        key = f"gain_{v:g}kV_percent"
        gains = [r[key] for r in rows if r[key] is not None]
        floor = min([-5.0, *gains]) - 4.0  # the designs without an equilibrium at v
        ax.axhline(0.0, color="tab:gray", lw=0.8)
        ax.axhline(floor, color="k", lw=0.5, ls="--")
        ax.text(left + 0.01, floor + 0.6, f"no equilibrium at {v:g} kV", fontsize=8)
        for r in rows:
            gain = r[key]
            y, marker = (floor, "x") if gain is None else (gain, "o")
            ax.plot(r["critical_voltage_kV"], y, marker, color=colours[r["design"]], ms=9)
        if v == 7.5:
            ax.fill_between([7.8, right], 15.0, 30.0, color="tab:green", alpha=0.15, lw=0)
            ax.text(
                max(7.805, left + 0.005), 16.0, "target:\n>= 7.8 kV,\n>= +15 %", color="tab:green"
            )
        ax.set_xlim(left, right)
        ax.set_ylim(floor - 2.0, 30.0 if v == 7.5 else max(gains) + 5.0)
        ax.set_xlabel("critical voltage: end of the branch (kV, smoothed electrode)")
        ax.set_ylabel(f"gain over the intuitive design at {v:g} kV (%, sharp electrode)")
        ax.set_title(f"Case I: gain at {v:g} kV against critical voltage")
    handles = [
        plt.Line2D([], [], ls="", marker="o", color=colours[r["design"]], label=label)
        for r in rows
        for label in [
            r["design"]
            + (
                ""
                if r["gain_6kV_percent"] is None
                else f" ({r['gain_6kV_percent']:+.1f} % at 6 kV)"
            )
        ]
    ]
    axes[1].legend(handles=handles, loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "tradeoff.png", dpi=120)
    say(f"wrote {args.out / 'tradeoff.png'}")

# %% [markdown]
# ## What we measured
#
# Default settings, serial (sharp electrodes; gains over the half-plane's 6.333 / 9.315 /
# 11.483 mm at 6 / 7 / 7.5 kV; critical voltage of the smoothed design):
#
# | design | critical (kV) | 6 kV | 7 kV | 7.5 kV |
# |---|---|---|---|---|
# | intuitive | 7.78 | 0 | 0 | 0 |
# | 6 kV | 7.45 | +5.6 % | +11.8 % | no equilibrium |
# | tension 0 kPa | 7.50 | +4.0 % | +9.4 % | no equilibrium |
# | tension 10 kPa | 7.51 | +2.2 % | +6.9 % | no equilibrium |
# | breakdown | 7.49 | +0.0 % | +4.3 % | no equilibrium |
# | robust, free | 7.50 | -4.5 % | -1.7 % | no equilibrium |
# | tension 20 kPa | 7.65 | -12.6 % | -12.0 % | -11.2 % |
# | robust ($V_s$ = 7.7 kV) | 7.70 | -12.6 % | -12.1 % | -11.5 % |
#
# No design reaches the target (at least 7.8 kV, +15 % at 7.5 kV, not worse at
# 6 kV). The trade-off is steep: the gain at 7 kV falls from +11.8 % to -12 % as the
# critical voltage rises from 7.45 to 7.65-7.70 kV, and no design with a (sharp)
# equilibrium at 7.5 kV beats the half-plane there. An objective containing the top design
# voltage pulls the design onto the end of its branch just above it (the free robust
# design: 7.50 kV); the tension bound and the stability voltage hold the critical voltage
# up only by holding the design near its start, the half-plane moved to f = 0.45, 12 %
# below the area-0.5 half-plane. See `docs/robust_design.md`.
