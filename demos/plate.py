# %% [markdown]
# # The positioner doing work: a glued plate pulled back by a spring
#
# The two-electrode positioner (`demos/positioner.py`) moved a point of a free membrane.
# Here its output is a rigid plate: a disk $B$ of 10 mm glued at the centre (1000 x the
# membrane's shear modulus, never electroded), and the plate pulls against a linear spring
# of stiffness $k$ at rest on the prestretched membrane. The targets are the plate's mean
# displacement $\bar u_B = \frac{1}{|B|}\int_B u\,dA$ along $+x$ (A at 6 kV) and $+y$
# (B at 6 kV):
#
# $$J = \sum_k J_k, \qquad J_k = -T_k\cdot\big(\bar u_{B,k} - \bar u_{B,pre}\big).$$
#
# The spring is part of the Gibbs energy, so that residual, tangent and adjoint stay UFL
# derivatives of one functional:
#
# $$\Pi(u) = \int_D H\,W(F, E)\,dA + \frac{1}{2}\,\frac{k}{|B|}\int_B |u - u_{pre}|^2\,dA,$$
#
# the spring on the mean displacement for a rigid plate (plus $k/2$ times the plate's
# variance of $u$, ignorable for a plate 1000 x stiffer). The membrane's energy is already
# integrated over the thickness $H$, so a spring in N/mm (or a force in N) acts on the
# model as on the real membrane.
#
# $k$ = 0.1633 N/mm halves the intuitive design's free stroke (computed once, see
# `cases/plate.toml`), so the intuitive electrodes deliver half their free stroke and the
# optimiser has to find electrodes that push harder against the load. The result reports
# each spring's force and the work done against it, $\frac{1}{2}k|\Delta\bar u_B|^2$.
#
# Run: `python demos/plate.py` (or under `mpirun -n 2`; `--small` for a quick check).
# Output: `demos/output/plate/` (`run/` is the run folder of `dea-fenicsx optimize plate`:
# `pattern.png`, `deformed.png`, `fields_x.png`/`fields_y.png`, each load case's maps;
# `plate.json` beside it).

# %%
import sys
from pathlib import Path

try:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
except NameError:  # in a notebook: run from the demos folder
    pass
import _common  # noqa: E402  (imports dea_fenicsx first: VTK/DOLFINx load order)

from dea_fenicsx import load_config, optimize  # noqa: E402

p = _common.parser("The positioner pulling a glued plate against a spring")
args = _common.parse(p, "plate")
small = {**_common.SMALL_CASE, "optimization.min_iter": 5} if args.small else {}
max_iter = 8 if args.small else None
say = _common.say

# %% [markdown]
# ## The optimisation
#
# The same command as `dea-fenicsx optimize plate`, with its sharp check: both designs'
# masks (`mask.dxf`, `mask_intuitive.dxf`, prestretched) read back, mapped back by the
# solved prestretch they were drawn with (the plate barely stretches) and solved with
# sharp electrodes on a gmsh mesh conforming to their polygons, the plate its own cell
# group there (its material, spring and target as on the optimiser's mesh).

# %%
cfg = load_config("plate", overrides=small)
(plate,) = cfg.bodies
say(
    f"plate: radius {plate.ring.radius * 1e3:g} mm, spring {plate.spring * 1e-3:.4f} N/mm, "
    f"{plate.shear_modulus / cfg.constants['mu']:g} x the membrane's modulus"
)


def progress(row, state, phis):
    if row["iteration"] % 10 == 0:
        say(
            f"  iteration {row['iteration']:4d}: J = {row['objective_mm']:.4f} mm "
            f"(x {row['objective_x_mm']:.4f}, y {row['objective_y_mm']:.4f})"
        )


result = optimize(cfg, out=args.out / "run", max_iter=max_iter, callback=progress)
rec = result.record
say(f"{rec['iterations']} iterations ({rec['reason']})")

# %% [markdown]
# ## Stroke and work against the spring, per load case
#
# The plate's stroke along each load case's direction, the spring's force on the plate and
# the work the actuator did against it, intuitive against optimised (smoothed electrodes,
# the sharp stroke beside).

# %%
say(f"{'case':>5} {'design':>10} {'stroke mm':>10} {'sharp mm':>9} {'force N':>9} {'work mJ':>9}")
rows = []
for ref, case in zip(rec["intuitive"]["load_cases"], rec["load_cases"], strict=True):
    for label, entry in (("intuitive", ref), ("optimized", case)):
        (spring,) = entry["springs"]
        row = {
            "load_case": case["name"],
            "design": label,
            "stroke_mm": entry["objective_mm"],
            "stroke_sharp_mm": entry.get("objective_sharp_mm"),
            "spring_force_N": spring["spring_force_magnitude_N"],
            "spring_work_J": spring["spring_work_J"],
        }
        rows.append(row)
        say(
            f"{row['load_case']:>5} {label:>10} {row['stroke_mm']:10.4f} "
            f"{row['stroke_sharp_mm'] or float('nan'):9.4f} "
            f"{row['spring_force_N']:9.4f} {row['spring_work_J'] * 1e3:9.4f}"
        )
gain = rec["improvement_smoothed_percent"]
sharp = rec.get("improvement_percent")
say(f"sum of the strokes: {rec['intuitive']['objective_mm']:.4f} -> {rec['objective_mm']:.4f} mm")
say(f"gain: {gain:+.1f} % smoothed, {sharp if sharp is None else f'{sharp:+.1f} %'} sharp")
_common.write_json(
    args.out / "plate.json", {"rows": rows, "gain_percent": gain, "gain_sharp_percent": sharp}
)

# %% [markdown]
# The pictures: `run/pattern.png` (both designs, prestretched: the plate is the unpainted
# disk at the centre), `run/deformed.png` (each load case of the optimised design).
