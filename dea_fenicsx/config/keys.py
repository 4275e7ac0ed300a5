"""The table of every TOML key: section -> key -> (type, default in the user's unit, range,
help). ``config.schema`` checks values against it; docs/config.md describes it.
"""

from __future__ import annotations

from dea_fenicsx.forms import MATERIALS, PRESETS, VISCOUS_MODELS
from dea_fenicsx.geometry import SHAPES


class Stretch:
    """Schema type of a prestretch: a number (equibiaxial) or an array [lambda_x, lambda_y]."""


def _range(lo, hi, lo_open=False, hi_open=False):
    return (lo, hi, lo_open, hi_open)


_MAX_KV = 100.0  # the voltages' upper bound (kV): ``max_voltage_kV`` reads it from the table


# Schema: section -> key -> (type, default, check, help). ``None`` default means required.
SCHEMA: dict[str, dict[str, tuple]] = {
    "": {"name": (str, None, None, "case name")},
    "membrane": {
        "shape": (str, "square", SHAPES, "outline of the membrane"),
        "side_mm": (float, 40.0, _range(1.0, 1e4), "side of the square membrane (mm)"),
        "width_mm": (float, 40.0, _range(1.0, 1e4), "width of the rectangle (mm)"),
        "height_mm": (float, 40.0, _range(1.0, 1e4), "height of the rectangle (mm)"),
        "radius_mm": (float, 20.0, _range(0.5, 5e3), "radius of the circle (mm)"),
        "outline_mm": (list, [], None, "polygon outline [[x, y], ...] (mm)"),
        "dxf": (str, "", None, "DXF file of a polygon outline (relative: to the config file)"),
        "dxf_layer": (str, "FRAME", None, "layer of the DXF's closed polylines"),
        "holes": (list, [], None, "holes: tables with center_mm and radius_mm, or outline_mm"),
        "clamped": (
            list,
            ["outer"],
            None,
            "clamped boundary parts: names (outer, holes, sides, edge<i>, hole<k>), polygon "
            "edge indices, or tables {box_mm = [xmin, ymin, xmax, ymax]}; the others are free",
        ),
        "thickness_mm": (float, 1.0, _range(1e-3, 100.0), "reference thickness H (mm)"),
        "prestretch": (
            Stretch,
            3.0,
            _range(1.0, 10.0),
            "prestretch of the frame: lambda_p (equibiaxial) or [lambda_x, lambda_y]",
        ),
    },
    "material": {
        "model": (str, "neo-hookean", tuple(MATERIALS), "strain energy model"),
        "shear_modulus_kPa": (float, 45.0, _range(0.0, 1e7, lo_open=True), "mu (kPa)"),
        "bulk_modulus_kPa": (float, 2350.0, _range(0.0, 1e9, lo_open=True), "kappa (kPa)"),
        "permittivity": (float, 4.0e-11, _range(0.0, 1e-6, lo_open=True), "epsilon (F/m)"),
        "gent_jm": (float, 100.0, _range(0.0, 1e6, lo_open=True), "Gent locking Jm"),
        "mooney_rivlin_ratio": (float, 0.2, _range(0.0, 1.0, hi_open=True), "mu2 / mu"),
        "preset": (str, "", ("", *PRESETS), "a published viscoelastic material, whole"),
        "branch_model": (str, "neo-hookean", VISCOUS_MODELS, "model of the viscous branches"),
        "branch_moduli_kPa": (list, [], None, "shear moduli of the viscous branches (kPa)"),
        "relaxation_times_s": (list, [], None, "relaxation times of the branches (s)"),
        "branch_gent_jm": (float, 100.0, _range(0.0, 1e6, lo_open=True), "branches' Gent Jm"),
    },
    "loading": {
        "voltage_kV": (float, 6.0, _range(0.0, _MAX_KV), "applied voltage (kV)"),
        "voltage_steps": (int, 4, _range(1, 1000), "voltage continuation steps"),
        "prestretch_steps": (int, 2, _range(1, 1000), "prestretch continuation steps"),
        "max_halvings": (int, 8, _range(0, 40), "step halvings before giving up"),
    },
    "targets": {
        "point_mm": (list, None, None, "target point (mm), inside the membrane"),
        "direction": (list, None, None, "target direction (non-zero 2-vector)"),
        "body": (str, "", None, "a body's name: its mean displacement (instead of point_mm)"),
        "rotation": (bool, False, None, "with body: its mean rotation (degrees, anticlockwise)"),
    },
    "mesh": {
        "n": (int, 40, _range(4, 4096), "elements per side"),
        "cell_type": (str, "triangle", ("triangle", "quadrilateral"), "cell type"),
        "structured": (bool, True, None, "structured mesh (else gmsh)"),
        "diagonal": (
            str,
            "crossed",
            ("crossed", "right", "left", "right/left", "left/right"),
            "triangle diagonals of the structured mesh (crossed: 4 per square, else 2)",
        ),
        "degree": (int, 1, _range(1, 3), "polynomial degree of u"),
    },
    "levelset": {
        "grid": (int, 81, _range(11, 4097), "grid nodes per side"),
        "smoothing_mm": (float, 0.5, _range(0.0, 10.0, lo_open=True), "Heaviside half width (mm)"),
    },
    "design": {
        "intuitive": (str, "half-plane", ("half-plane", "outside-disk", "full"), "intuitive kind"),
        "point_mm": (list, [0.0, 0.0], None, "half-plane point (mm)"),
        "normal": (list, [1.0, 0.0], None, "half-plane normal; electrode behind it"),
        "radius_mm": (float, 10.0, _range(0.0, 1e4, lo_open=True), "disk radius (mm)"),
        "min_feature_mm": (
            float,
            1.0,
            _range(0.0, 1e4),
            "smallest width of an electrode part and of a gap or hole (mm, in "
            "feature_configuration): held during the optimisation and checked on the mask; "
            "0: off",
        ),
        "min_area_mm2": (
            float,
            10.0,
            _range(0.0, 1e8),
            "smallest island and hole of the design and its mask (mm^2, in "
            "feature_configuration); 0: off",
        ),
        "min_gap_mm": (
            float,
            1.0,
            _range(0.0, 100.0),
            "insulating gap between electrodes, prestretched configuration (mm)",
        ),
        "feature_configuration": (
            str,
            "prestretched",
            ("prestretched", "reference"),
            "configuration min_feature_mm and min_area_mm2 are measured in (the mask's)",
        ),
        "feature_continuation": (
            float,
            1.0,
            _range(1.0, 50.0),
            "a first phase holds this many times min_feature_mm (a coarse design first, a "
            "way out of optima with thin slits); 1: none",
        ),
        "wiring": (
            bool,
            True,
            None,
            "every electrode island touches a terminal; the others are dropped in the loop",
        ),
        "terminals": (
            list,
            [],
            None,
            "where islands are wired: tables {side = name} (a clamped boundary part) or "
            "{box_mm = [xmin, ymin, xmax, ymax]} (the clamped boundary in it); []: the frame",
        ),
        "keep_out": (
            list,
            [],
            None,
            "zones never electroded: tables with center_mm and radius_mm, or outline_mm",
        ),
        "keep_in": (
            list,
            [],
            None,
            "zones always electroded: tables with center_mm and radius_mm, or outline_mm",
        ),
    },
    "electrodes": {
        "name": (str, None, None, "electrode name (a DXF layer, an SVG group)"),
        "voltage_kV": (float, 6.0, _range(0.0, _MAX_KV), "its voltage in solve and sweep (kV)"),
        "area_fraction": (float, None, _range(0.0, 1.0, True, True), "its area fraction f"),
        "intuitive": (str, "half-plane", ("half-plane", "outside-disk"), "intuitive kind"),
        "point_mm": (list, [0.0, 0.0], None, "half-plane point or disk centre (mm)"),
        "normal": (list, [1.0, 0.0], None, "half-plane normal; electrode behind it"),
        "radius_mm": (float, 10.0, _range(0.0, 1e4, lo_open=True), "disk radius (mm)"),
    },
    "load_cases": {
        "name": (str, None, None, "load case name"),
        "voltages_kV": (dict, {}, None, "electrode name -> voltage (kV); unlisted: 0 kV"),
        "weight": (float, 1.0, _range(0.0, 1e6), "weight of its objective"),
    },
    "load_cases.targets": {
        "point_mm": (list, None, None, "target point (mm), inside the membrane"),
        "direction": (list, None, None, "target direction (non-zero 2-vector)"),
        "body": (str, "", None, "a body's name: its mean displacement (instead of point_mm)"),
        "rotation": (bool, False, None, "with body: its mean rotation (degrees, anticlockwise)"),
    },
    "bodies": {
        "name": (str, None, None, "body name (targets name it)"),
        "center_mm": (list, [], None, "centre of a circular body (mm), with radius_mm"),
        "radius_mm": (float, 5.0, _range(0.0, 5e3, lo_open=True), "radius of a circular body"),
        "outline_mm": (list, [], None, "polygon outline of the body [[x, y], ...] (mm)"),
        "shear_modulus_kPa": (
            float,
            0.0,
            _range(0.0, 1e10),
            "the body's shear modulus (kPa; bulk scaled alike); 0: 1000 x the membrane's",
        ),
        "spring_N_per_mm": (
            float,
            0.0,
            _range(0.0, 1e9, lo_open=True),
            "linear spring on the body's mean displacement (N/mm); absent: none",
        ),
        "direction": (list, [], None, "the spring's direction (2-vector); absent: isotropic"),
        "force_N": (list, [0.0, 0.0], None, "dead force on the body's mean displacement (N)"),
    },
    "optimization": {
        "area_fraction": (float, 0.45, _range(0.0, 1.0, True, True), "area fraction f"),
        "area_constraint": (str, "equal", ("equal", "at-most"), "area = f or area <= f"),
        "method": (
            str,
            "projected",
            ("projected", "augmented-lagrangian"),
            "constraint handling: exact multiplier each step, or the paper's eq. 18",
        ),
        "starts": (int, 1, _range(1, 64), "initial designs tried; the best sharp one is kept"),
        "max_iter": (int, 1000, _range(0, 100000), "maximum iterations"),
        "min_iter": (int, 30, _range(0, 100000), "iterations before the stop test"),
        "rel_tol": (float, 1e-3, _range(0.0, 1.0, lo_open=True), "relative change of J to stop"),
        "stop_window": (
            int,
            50,
            _range(2, 10000),
            "iterations over which J (within rel_tol) and the area (within 1 %) must settle",
        ),
        "area_tol": (float, 0.005, _range(0.0, 0.5, lo_open=True), "allowed relative area error"),
        "step_tol": (
            float,
            0.01,
            _range(0.0, 1.0, lo_open=True),
            "stop once the boundary moves less than this fraction of a grid spacing",
        ),
        "smoothing_continuation": (
            float,
            1.0,
            _range(0.0, 1.0, lo_open=True),
            "projected flow: a last phase at this fraction of levelset.smoothing_mm (at least "
            "half a grid spacing), from the settled design; 1: none",
        ),
        "stall_restarts": (
            int,
            3,
            _range(0, 1000),
            "restarts from the full step after a stalled step without a new best design",
        ),
        "regularization_mm": (
            float,
            3.0,
            _range(0.0, 20.0),
            "projected flow: length of the H1 regularisation of the shape gradient (mm)",
        ),
        "speed_saturation": (
            float,
            0.1,
            _range(0.0, 1e3, lo_open=True),
            "projected flow: V_n = -s / (|s| + this), s the scaled shape gradient",
        ),
        "nonmonotone": (
            int,
            5,
            _range(1, 100),
            "accepted iterates the merit must not exceed (1: monotone Armijo test)",
        ),
        "armijo": (float, 1e-4, _range(0.0, 1.0, hi_open=True), "sufficient-decrease factor"),
        "step_growth": (float, 1.5, _range(1.0, 10.0), "step growth on an accepted iteration"),
        "cfl": (float, 0.5, _range(0.0, 1.0, lo_open=True), "CFL number of the HJ update"),
        "substeps": (int, 5, _range(1, 1000), "HJ sub-steps per iteration"),
        "step_mm": (float, 0.5, _range(0.0, 10.0, lo_open=True), "max boundary move per iter (mm)"),
        # every iteration: the smoothed band then has the same width (in m) at every
        # iterate, so that J does not jump by ~1 % at each reinitialisation
        "reinit_every": (int, 1, _range(1, 100000), "reinitialise every k iterations"),
        "lagrange_init": (float, 0.0, _range(-1e9, 1e9), "initial Lagrange multiplier"),
        "penalty_init": (float, 5.0, _range(0.0, 1e12), "initial penalty xi"),
        "penalty_growth": (float, 1.02, _range(1.0, 10.0), "penalty growth gamma (>= 1)"),
        "penalty_max": (float, 15.0, _range(0.0, 1e12), "cap of the penalty xi"),
        "holes_x": (int, 8, _range(1, 200), "initial holes per row"),
        "holes_y": (int, 8, _range(1, 200), "initial holes per column"),
        "initial": (
            str,
            "holes",
            ("holes", "circles", "intuitive"),
            "initial design: holes, disks, or the intuitive design moved to area f",
        ),
        "hole_radius_mm": (float, 0.0, _range(0.0, 1e3), "initial radius (mm); 0: area = f"),
        "voltages_kV": (
            list,
            [],
            None,
            "design voltages (kV) of a robust objective, the weighted sum of J at each; "
            "empty: loading.voltage_kV",
        ),
        "voltage_weights": (
            list,
            [],
            None,
            "weights of voltages_kV (>= 0, not all 0); empty: 1/n each",
        ),
        "stable_up_to_kV": (
            float,
            0.0,
            _range(0.0, _MAX_KV),
            "accepted designs keep a converged equilibrium up to this voltage (kV); 0: off",
        ),
        "levels": (
            list,
            [],
            None,
            "coarse to fine: increasing mesh sizes n (>= 5), the grid 2 n + 1 at each; the "
            "design carried from each level to the next; empty: mesh.n and levelset.grid",
        ),
        "max_rejections": (int, 12, _range(0, 1000), "rejected steps in a row before stopping"),
        "reject_tol": (
            float,
            0.01,
            _range(0.0, 10.0),
            "allowed relative rise of L (augmented-lagrangian)",
        ),
    },
    # VHB 4905/4910, Huang, Shian, Diebold, Suo & Clarke, APL 101, 122905 (2012):
    # E_B = 51 h^-0.25 lambda^0.63 MV/m, h = H lambda^-2 (mm): 51 H^-0.25 lambda^1.13, at the
    # built-in cases' H = 1 mm (``dea_fenicsx.state.margins``)
    "breakdown": {
        "field_MV_per_m": (
            float,
            51.0,
            _range(0.0, 1e4, lo_open=True),
            "breakdown strength E_B0 at stretch 1 (MV/m)",
        ),
        "exponent": (
            float,
            1.13,
            _range(-10.0, 10.0),
            "stretch exponent R of E_B = E_B0 lambda^R, lambda = sqrt(lambda1 lambda2)",
        ),
        "safety": (
            float,
            1.0,
            _range(0.0, 1.0, lo_open=True),
            "allowed fraction of E_B (breakdown_ratio_max at most this)",
        ),
        "constraint": (
            bool,
            False,
            None,
            "optimise with breakdown_ratio_max <= safety at every design voltage",
        ),
        "aggregation": (
            float,
            20.0,
            _range(1.0, 1000.0),
            "exponent p of the KS aggregate of E_t / (safety E_B) over the electrode",
        ),
    },
    "tension": {
        "min_stress_kPa": (
            float,
            0.0,
            _range(-1e6, 1e6),
            "bound s_b of the smallest in-plane principal nominal stress (kPa; 0: tension)",
        ),
        "constraint": (
            bool,
            False,
            None,
            "optimise with min_principal_stress_kPa >= min_stress_kPa at every design voltage",
        ),
        "aggregation": (
            float,
            20.0,
            _range(1.0, 1000.0),
            "exponent p of the KS aggregate of the tension ratio over the membrane",
        ),
    },
    "time": {
        "history": (
            str,
            "",
            None,
            "voltage history of a time objective: step:KV, ramp:KV:RISE_S, sine:KV:FREQ_HZ or "
            "a CSV of (t in s, kV) relative to the config file; empty: the equilibrium",
        ),
        "objective": (
            str,
            "at",
            ("at", "mean", "track"),
            "the targets' displacement at time_s, its mean over window_s, or the RMS error "
            "to a wanted trajectory over window_s",
        ),
        "trajectory": (
            str,
            "",
            None,
            "the 'track' objective's wanted displacements: a CSV of t in s and one column "
            "per target (mm, along its direction)",
        ),
        "time_s": (float, 0.0, _range(0.0, 1e6, lo_open=True), "time of the 'at' objective (s)"),
        "window_s": (list, [], None, "[start, end] of the 'mean' objective's window (s)"),
        "dt_s": (float, 0.05, _range(0.0, 1e5, lo_open=True), "backward-Euler time step (s)"),
        "hold_s": (
            float,
            float("inf"),
            _range(0.0, float("inf"), lo_open=True),
            "how long the prestretch was held before the history (s); inf: fully relaxed",
        ),
    },
    "solver": {
        "backend": (
            str,
            "auto",
            ("auto", "fast", "petsc"),
            "linear-algebra path: the C helpers (fast), DOLFINx + PETSc only (petsc), or fast "
            "where the C helpers build (auto)",
        ),
        "prefix": (str, "dea_", None, "PETSc options prefix"),
        "petsc": (dict, {}, None, "PETSc options (without prefix), checked by PETSc"),
        # the state solver's own strategies (``dea_fenicsx.state.solvers``), not PETSc's
        "predictor": (
            bool,
            True,
            None,
            "before a warm-started solve, one chord step w <- w - K^-1 R(w) with the last "
            "factorised tangent (the linear predictor of the design change)",
        ),
        "warm_anderson": (
            int,
            5,
            _range(0, 100),
            "warm solves: one Newton step, then chord steps accelerated by Anderson mixing "
            "of the last this many steps; 0: a Newton solve with lag_rtol chord steps",
        ),
        "adjoint_reuse_rtol": (
            float,
            1e-2,
            _range(0.0, 1.0),
            "the adjoint is solved by GMRES preconditioned by the last factorisation if it "
            "was assembled within this relative distance of the solution; 0: refactorise",
        ),
        "condense": (
            bool,
            True,
            None,
            "degree 1: the linear solves eliminate lambda3 exactly (the ksp_*/pc_* options "
            "then configure the solver of the displacement Schur complement)",
        ),
        "lag_rtol": (
            float,
            1e-2,
            _range(0.0, 1.0),
            "a Newton step within this relative distance of the last factorised tangent "
            "(same design and voltage) reuses it (a chord step); 0: always the current one",
        ),
        "warm_atol": (
            float,
            1e-7,
            _range(0.0, 1.0, lo_open=True),
            "absolute residual tolerance (N) of warm-started solves in place of snes_atol "
            "(a config that sets snes_atol gets it for warm solves too)",
        ),
        "warm_full_steps": (
            bool,
            True,
            None,
            "warm solves take full steps (line search basic) unless a snes_linesearch_* "
            "option is set; a failed warm solve falls back to the voltage continuation",
        ),
    },
}
