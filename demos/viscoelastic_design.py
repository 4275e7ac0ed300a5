# %% [markdown]
# # Electrodes designed for the time the motion is needed
#
# VHB creeps. With the viscoelastic preset `vhb4910-wang2016` (an equilibrium branch and
# three Maxwell branches with relaxation times 0.61, 6.6 and 61 s), Case I's membrane under
# a voltage step moves a little at once and keeps moving for minutes. We design Case I's
# electrode three times, for the displacement of the centre along $+x$
#
# - at $T = 0.5$ s after the step, $J = -T\cdot u(p, 0.5\,\mathrm{s})$;
# - at $T = 10$ s;
# - at equilibrium (the voltage held until every branch has relaxed: the equilibrium
#   branch alone, a plain solve).
#
# Each timed design is marched from the prestretched, fully relaxed membrane through the
# step by backward Euler, the viscous tensors $C_v^{(k)}$ at the quadrature points evolving
# by
#
# $$\frac{C_v^{(k)}_{n+1} - C_v^{(k)}_n}{\Delta t} = \frac{1}{\tau_k}\,g\big(C_{n+1},
# C_v^{(k)}_{n+1}\big),$$
#
# and its gradient is the discrete adjoint backward in time: from $n = N$ down to 1,
# $K_n^T\lambda_n = c_n\,\partial J/\partial w - (\partial G_n/\partial w)^T\mu_n$ with the
# pointwise $\mu_n = (\partial G_n/\partial q)^{-T}(\mu_{n+1} - W^{-1}(\partial R_n/\partial
# q)^T\lambda_n)$, and $dJ/dd = -\sum_n \lambda_n^T\,\partial R_n/\partial d$.
#
# The voltage is 4 kV, not Case I's 6 kV: the preset's equilibrium modulus (15.4 kPa) is a
# third of Case I's neo-Hookean 45 kPa, and at 6 kV the intuitive design's equilibrium lies
# beyond its pull-in (5.8 kV); at 4 kV every design has one.
#
# Then every design is marched to 30 s: the three displacement-time curves on one plot, and
# each design's displacement at its own time and at the others' (sharp electrodes on a
# conforming mesh).
#
# Run: `python demos/viscoelastic_design.py` (or under `mpirun -n 2`; `--small` for a quick
# check). Output: `demos/output/viscoelastic_design/` (`t0.5/`, `t10/`, `equilibrium/`: the
# run folders; `curves.png`, `gains.json`, `gains.csv`).

# %%
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import tomllib  # noqa: E402
from importlib import resources  # noqa: E402

import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)
import numpy as np  # noqa: E402

from dea_fenicsx import config, optimize  # noqa: E402
from dea_fenicsx.config.history import VoltageHistory  # noqa: E402
from dea_fenicsx.optim.analysis import Problem  # noqa: E402
from dea_fenicsx.optim.timeobjective import conforming_march  # noqa: E402
from dea_fenicsx.optim.verify import conforming_solve  # noqa: E402
from dea_fenicsx.state.timestep import march  # noqa: E402

p = _common.parser("Case I designed for the displacement at 0.5 s, at 10 s and at equilibrium")
p.add_argument("--kv", type=float, default=4.0, help="voltage of the step (kV)")
p.add_argument("--mesh", type=int, default=24, help="elements per side (a march per iteration)")
args = _common.parse(p, "viscoelastic_design")
say = _common.say
small = args.small
# (time of the objective, time step) of the timed designs, s
TIMES = {"t0.5": (0.5, 0.05), "t10": (10.0, 0.5)}
if small:
    TIMES = {"t0.5": (0.2, 0.1), "t10": (1.0, 0.5)}
max_iter = 3 if small else None


def case(time: tuple[float, float] | None) -> config.Config:
    """Case I with the preset at ``--kv``, designed at ``time`` (None: equilibrium)."""
    raw = tomllib.loads(resources.files("dea_fenicsx.cases").joinpath("case1.toml").read_text())
    permittivity = raw["material"]["permittivity"]
    raw["material"] = {"preset": "vhb4910-wang2016", "permittivity": permittivity}
    raw["loading"]["voltage_kV"] = args.kv
    n = 8 if small else args.mesh
    raw["mesh"] = {"n": n}
    raw["levelset"] = {"grid": 2 * n + 1}
    if time is not None:
        raw["time"] = {"history": f"step:{args.kv:g}", "time_s": time[0], "dt_s": time[1]}
    return config.from_dict(raw)


# %% [markdown]
# ## Three designs
#
# The same `optimize` as the command line's with a `[time]` section (docs/config.md);
# without it, the equilibrium.

# %%
designs = {}
for name, time in [*TIMES.items(), ("equilibrium", None)]:
    result = optimize(case(time), out=args.out / name, max_iter=max_iter)
    rec = result.record
    designs[name] = result.phi
    say(
        f"{name:>12}: {rec['iterations']} iterations ({rec['reason']}), sharp "
        f"{rec['objective_sharp_mm']:.4f} mm against the intuitive "
        f"{rec['intuitive']['objective_sharp_mm']:.4f} mm ({rec['improvement_percent']:+.2f} %)"
    )
grid = result.grid

# %% [markdown]
# ## Each design at its own time and at the others'
#
# Sharp electrodes on a mesh conforming to each design's boundary: the timed objectives by
# a march, the equilibrium by a solve. Gain: against the intuitive half-plane at the same
# time.

# %%
evaluate = {name: case(time) for name, time in TIMES.items()}
evaluate["equilibrium"] = case(None)
problem = Problem.build(evaluate["equilibrium"])
intuitive = problem.intuitive()
table = {}
for design, phi in [*designs.items(), ("intuitive", intuitive)]:
    row = {}
    for at, cfg in evaluate.items():
        if cfg.time is not None:
            row[at] = conforming_march(cfg, grid, phi)["objective_mm"]
        else:
            row[at] = conforming_solve(cfg, grid, phi)["objective_mm"]
    table[design] = row
gains = {
    d: {at: 100 * (v / table["intuitive"][at] - 1) for at, v in row.items()}
    for d, row in table.items()
    if d != "intuitive"
}
say(f"{'design':>12} " + " ".join(f"{at:>20}" for at in evaluate))
for d, row in table.items():
    cells = [
        f"{v:8.4f} mm" + (f" {gains[d][at]:+6.1f} %" if d in gains else " " * 9)
        for at, v in row.items()
    ]
    say(f"{d:>12} " + " ".join(f"{c:>20}" for c in cells))
_common.write_json(args.out / "gains.json", {"displacement_mm": table, "gain_percent": gains})
_common.write_csv(
    args.out / "gains.csv",
    [{"design": d, **{f"{at}_mm": v for at, v in row.items()}} for d, row in table.items()],
)

# %% [markdown]
# ## The displacement against time
#
# Every design marched to 30 s on the optimisation mesh (smoothed electrodes), the steps
# growing from 0.05 s; the dotted lines are the equilibria.

# %%
end = 1.0 if small else 30.0
times = np.unique(np.concatenate([np.arange(1, 21) * 0.05, np.arange(2, 2 * end + 1) * 0.5]))
times = times[times <= end]
step = VoltageHistory("step", args.kv)
curves, equilibria = {}, {}
for d, phi in [*designs.items(), ("intuitive", intuitive)]:
    problem.set_levelset(phi)
    response = march(problem.state, step, times)
    curves[d] = (np.array(response.times), 1e3 * np.array(response.displacements)[:, 0])
    problem.state.solve(warm=False)
    equilibria[d] = 1e3 * float(problem.state.directional_displacements()[0])

if _common.COMM.rank == 0:
    plt = _common.pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.5), layout="constrained")
    for (d, (t, u)), color in zip(curves.items(), ["C0", "C1", "C2", "k"], strict=True):
        ax.plot(t, u, color=color, label=d)
        ax.axhline(equilibria[d], color=color, ls=":", lw=1)
    for t_obj, _ in TIMES.values():
        ax.axvline(t_obj, color="0.6", ls="--", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("time after the step (s)")
    ax.set_ylabel("displacement of the centre along +x (mm)")
    ax.set_title(f"Case I, VHB 4910 (Wang et al. 2016), {args.kv:g} kV step: designs for a time")
    ax.legend(loc="upper left")
    fig.savefig(args.out / "curves.png", dpi=110)
say(f"files in {args.out}")
