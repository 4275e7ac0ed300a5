# %% [markdown]
# # Time-step convergence of the viscoelastic march
#
# The viscous tensors evolve by backward Euler, a first-order scheme: the error of a
# quantity at a fixed time should fall like $\Delta t$. We march Case I's membrane
# (preset `vhb4910-wang2016`, its intuitive half-plane electrode) through a 4 kV step with
# a 0.2 s ramp and measure the centre's displacement at $T = 1$ s for
# $\Delta t = 0.2, 0.1, 0.05, 0.025$ s against a march with $\Delta t / 16$ of the finest,
#
# $$e(\Delta t) = |u(T; \Delta t) - u(T; \Delta t_{ref})|, \qquad
# p = \log_2 \frac{e(\Delta t)}{e(\Delta t / 2)} \to 1.$$
#
# Richardson's $2u(\Delta t/2) - u(\Delta t)$ removes the first-order term: its error falls
# like $\Delta t^2$. At these steps the rate comes down to 1 from above (1.51, 1.39, 1.28 on
# a 24 x 24 mesh: the steps are not yet small against the fastest relaxation time, 0.61 s),
# and Richardson's approaches 2 (1.83, 1.80). (The tests check the scheme against an
# independent ODE of the homogeneous state: `tests/test_visco_reference.py`,
# `tests/test_visco_state.py`.)
#
# Run: `python demos/viscoelastic_timestep.py` (or under `mpirun -n 2`; `--small` for a
# quick check). Output: `demos/output/viscoelastic_timestep/` (`convergence.csv`,
# `convergence.png`, `summary.json`).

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

from dea_fenicsx import config  # noqa: E402
from dea_fenicsx.config.history import VoltageHistory, time_grid  # noqa: E402
from dea_fenicsx.optim.analysis import Problem  # noqa: E402
from dea_fenicsx.state.timestep import march  # noqa: E402

p = _common.parser("Time-step convergence of the viscoelastic march")
args = _common.parse(p, "viscoelastic_timestep")
say = _common.say
END = 1.0
steps = [0.2, 0.1, 0.05] if args.small else [0.2, 0.1, 0.05, 0.025]
reference_dt = steps[-1] / (4 if args.small else 16)

raw = tomllib.loads(resources.files("dea_fenicsx.cases").joinpath("case1.toml").read_text())
raw["material"] = {"preset": "vhb4910-wang2016", "permittivity": raw["material"]["permittivity"]}
raw["loading"]["voltage_kV"] = 4.0
raw["mesh"] = {"n": 8 if args.small else 24}
raw["levelset"] = {"grid": 21 if args.small else 49}
problem = Problem.build(config.from_dict(raw))
problem.set_levelset(problem.intuitive())
ramp = VoltageHistory("ramp", 4.0, rise=0.2)


def at_end(dt: float) -> float:
    """The centre's displacement (mm) at END marched in steps of ``dt``."""
    response = march(problem.state, ramp, time_grid(END, dt))
    return 1e3 * float(response.displacements[-1][0])


# %% [markdown]
# ## Errors and rates

# %%
reference = at_end(reference_dt)
values = [at_end(dt) for dt in steps]
errors = [abs(v - reference) for v in values]
richardson = [abs(2 * b - a - reference) for a, b in zip(values[:-1], values[1:], strict=True)]
rows = []
for k, dt in enumerate(steps):
    rate = np.log2(errors[k - 1] / errors[k]) if k else None
    rows.append({"dt_s": dt, "u_mm": values[k], "error_mm": errors[k], "rate": rate})
    say(f"dt = {dt:6.3f} s: u = {values[k]:.6f} mm, error {errors[k]:.3e} mm, rate {rate}")
rich_rates = np.log2(np.array(richardson[:-1]) / richardson[1:]).tolist()
say(f"reference (dt = {reference_dt:g} s): {reference:.6f} mm; Richardson rates {rich_rates}")
_common.write_csv(args.out / "convergence.csv", rows)
_common.write_json(
    args.out / "summary.json",
    {
        "reference_dt_s": reference_dt,
        "reference_mm": reference,
        "rates": [r["rate"] for r in rows[1:]],
        "richardson_rates": rich_rates,
    },
)

# %%
if _common.COMM.rank == 0:
    plt = _common.pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4), layout="constrained")
    ax.loglog(steps, errors, "o-", label="backward Euler")
    ax.loglog(steps[1:], richardson, "s-", label="Richardson")
    dts = np.array(steps)
    ax.loglog(dts, errors[0] * dts / dts[0], "k:", lw=1, label="slope 1")
    ax.loglog(dts, richardson[0] * (dts / dts[1]) ** 2, "k--", lw=1, label="slope 2")
    ax.set_xlabel("time step (s)")
    ax.set_ylabel(f"error of u(T = {END:g} s) (mm)")
    ax.set_title("Case I, VHB 4910 preset, 4 kV ramp")
    ax.legend()
    fig.savefig(args.out / "convergence.png", dpi=110)
