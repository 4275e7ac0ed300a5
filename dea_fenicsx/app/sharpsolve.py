"""``solve --sharp`` and ``solve --mask``: the sharp value of one design or one mask.

``--sharp`` solves a design (``--design``: a level set, or the intuitive design) as
``optimize`` scores it: its mask drawn (prestretched), written, read back, meshed
conformingly and solved (``maskcheck.score_design``), beside the smoothed record and the
level set's own contour on a conforming mesh. ``--mask FILE`` does the last three steps
for a mask DXF (one electrode: layers ``ELECTRODE``, ``HOLES``, ``FRAME``), e.g. the
``mask.dxf`` of a run or one edited by hand, of any membrane (a prestretched mask mapped
back by the solved prestretch it was drawn with), of one electrode or several (layers
``ELECTRODE_<name>``, ``HOLES_<name>``: every load case solved). Both add the mask's
``mask_check``.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx.app import maskcheck
from dea_fenicsx.config import Config, ConfigError


def check_arguments(args, cfg: Config) -> None:
    """The combinations ``--sharp`` and ``--mask`` refuse (exit 2, naming the flags)."""
    flag = "--mask" if args.mask is not None else "--sharp"
    if cfg.electrodes and args.mask is None:
        raise ConfigError("--sharp: one electrode only (the config has [[electrodes]])")
    if cfg.electrodes and args.voltage is not None:
        raise ConfigError("--mask: with [[electrodes]] the load cases give the voltages")
    if args.history is not None or args.critical:
        raise ConfigError(f"{flag}: not with --history or --critical")
    if args.mask is not None and (args.sharp or args.design != "intuitive"):
        raise ConfigError("--mask: the mask is the design (not with --sharp or --design)")


def sharp_record(
    cfg: Config, phi: np.ndarray | None, name: str, out: Path | None, comm: MPI.Comm
) -> dict:
    """The smoothed record of a design plus its mask's sharp solve (``objective_sharp_mm``,
    ``conforming``, ``mask_check``; the mask written to ``out/mask.dxf``, or to a
    temporary folder without ``out``) and its level set's contour solved conformingly
    (``objective_levelset_sharp_mm``, ``conforming_levelset``). Collective."""
    from dea_fenicsx.optim.analysis import analyse
    from dea_fenicsx.optim.verify import conforming_solve

    problem, record = analyse(cfg, phi, name, comm=comm)
    phi = problem.intuitive() if phi is None else phi
    folder = out
    if out is None:
        folder = Path(comm.bcast(tempfile.mkdtemp() if comm.rank == 0 else None, root=0))
    elif comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    try:
        scored = maskcheck.score_design(problem, folder, phi, "mask")
    finally:
        comm.barrier()
        if out is None and comm.rank == 0:
            shutil.rmtree(folder, ignore_errors=True)
    contour = conforming_solve(cfg, problem.grid, phi, comm=comm)
    record.update(
        objective_sharp_mm=scored["objective_mm"],
        mask_check=scored.pop("mask_check"),
        conforming=scored,
        objective_levelset_sharp_mm=contour["objective_mm"],
        conforming_levelset=contour,
    )
    return record


def mask_record(cfg: Config, path: Path, comm: MPI.Comm) -> dict:
    """The sharp solve of a mask DXF (``maskcheck.score_file``; of several electrodes
    ``score_electrodes_file``) as a record: ``case``, ``design`` (the file),
    ``voltage_kV`` (one electrode) or ``load_cases`` (each one's name, ``targets_mm`` and
    ``objective_mm``), ``objective_sharp_mm``, ``targets_mm`` (one electrode),
    ``conforming`` and ``mask_check`` (several electrodes: each one's, by name).
    Collective.

    Raises:
        ConfigError: the file is no mask DXF of this configuration, or gmsh cannot mesh
            its polygons (naming ``--mask`` and the file).
        SolverDivergedError: the mask's solve diverged (its message naming the file).
    """
    import ezdxf

    from dea_fenicsx.meshes import MeshGenerationError
    from dea_fenicsx.state import SolverDivergedError

    score = maskcheck.score_electrodes_file if cfg.electrodes else maskcheck.score_file
    try:
        scored = score(cfg, path, comm)
    except (ValueError, ezdxf.DXFError) as err:
        raise ConfigError(f"--mask {path}: {err}") from None
    except MeshGenerationError as err:  # the file's polygons, not the program, are at fault
        raise ConfigError(f"--mask {path}: the mask's polygons cannot be meshed ({err})") from None
    except SolverDivergedError as err:  # exit 2 with the message, the file named first
        err.args = (f"--mask {path}: the mask's sharp solve failed, {err}",)
        raise
    record = {"case": cfg.name, "design": str(path)}
    if cfg.electrodes:
        record["load_cases"] = scored["load_cases"]
    else:
        record.update(voltage_kV=cfg.voltage / 1e3, targets_mm=scored["targets_mm"])
    return {
        **record,
        "objective_sharp_mm": scored["objective_mm"],
        "mask_check": scored.pop("mask_check"),
        "conforming": scored,
    }


def _counted(n: int, noun: str) -> str:
    """``n noun`` in the plural but for one ("1 island", "14 holes")."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def describe(record: dict) -> list[str]:
    """The printed lines of a sharp record: the value (each load case's with several
    electrodes), the mask check's verdict (each electrode's)."""
    where = f"{record['voltage_kV']:g} kV" if "voltage_kV" in record else "load cases"
    lines = [
        f"{record['case']} ({record['design']}, {where}): sharp electrode "
        f"of the mask on a conforming mesh: objective {record['objective_sharp_mm']:.4f} mm "
        f"({record['conforming']['cells']} cells)"
    ]
    lines += [
        f"  load case {case['name']}: {case['objective_mm']:.4f} mm"
        for case in record.get("load_cases", [])
    ]
    if "objective_levelset_sharp_mm" in record:
        lines.append(
            f"level-set contour on a conforming mesh {record['objective_levelset_sharp_mm']:.4f}"
            f" mm, smoothed electrode {record['objective_mm']:.4f} mm"
        )
    checks = record["mask_check"]
    if "configuration" in checks:  # one electrode's
        checks = {"": checks}
    for name, check in checks.items():
        # the curvature says how clean the drawing is, not whether it can be made
        # (``maskcheck.check``): a note beside the verdict, not a failure
        curvature = check.get("curvature_radius_mm", {"pass": True})
        failed = [
            k
            for k, v in check.items()
            if isinstance(v, dict) and not v["pass"] and k != "curvature_radius_mm"
        ]
        unwired = check["unwired_islands"]
        lines.append(
            f"mask check{f' of {name}' if name else ''} ({check['configuration']}, min feature "
            f"{check['min_feature_mm']:g} mm, min area {check['min_area_mm2']:g} mm^2): "
            + ("passed" if not failed else "failed: " + ", ".join(failed))
            + f"; {_counted(check['islands'], 'island')} ({unwired['count']} unwired), "
            + _counted(check["holes"], "hole")
            + (
                ""
                if curvature["pass"]
                else f"; its sharpest corner curves at {curvature['value']:.3g} mm, under half "
                "the min feature (the drawing's, not a limit)"
            )
        )
    return lines
