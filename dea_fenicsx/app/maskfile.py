"""A mask DXF read back as a fabricator measures it: the electrode's area, each
electrode's rings and the smallest gap between different electrodes (mm). The checks on
a mask's polygons are ``app.maskcheck``'s; the writer is ``app.mask``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dea_fenicsx.app.mask import ring_area


def read_dxf_area(path: Path) -> float:
    """Electrode area (mm^2) of a mask DXF: closed ELECTRODE polylines minus HOLES."""
    import ezdxf

    doc = ezdxf.readfile(str(path))
    total = 0.0
    for e in doc.modelspace().query("LWPOLYLINE"):
        if e.dxf.layer not in ("ELECTRODE", "HOLES") or not e.closed:
            continue
        pts = np.array([(p[0], p[1]) for p in e.get_points("xy")])
        area = abs(ring_area(np.vstack([pts, pts[:1]])))
        total += area if e.dxf.layer == "ELECTRODE" else -area
    return total


def read_dxf_electrodes(path: Path) -> dict[str, list[np.ndarray]]:
    """The closed rings (mm, closed: last point = first) of each ``ELECTRODE_<name>`` and
    ``HOLES_<name>`` layer of a DXF, by electrode name."""
    import ezdxf

    out: dict[str, list[np.ndarray]] = {}
    for e in ezdxf.readfile(str(path)).modelspace().query("LWPOLYLINE"):
        layer = e.dxf.layer
        for prefix in ("ELECTRODE_", "HOLES_"):
            if layer.startswith(prefix) and e.closed:
                pts = np.array([(p[0], p[1]) for p in e.get_points("xy")])
                out.setdefault(layer[len(prefix) :], []).append(np.vstack([pts, pts[:1]]))
    return out


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Smallest distance of the points ``p`` (k, 2) to the segments ``a -> b`` (m, 2)."""
    best = np.inf
    ab = b - a
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    for chunk in np.array_split(p, max(1, len(p) // 256)):
        ap = chunk[:, None, :] - a[None, :, :]
        t = np.clip(np.sum(ap * ab[None], axis=2) / length2[None], 0.0, 1.0)
        d = ap - t[..., None] * ab[None]
        best = min(best, float(np.sqrt(np.min(np.sum(d * d, axis=2)))))
    return best


def ring_gap(rings_a: list[np.ndarray], rings_b: list[np.ndarray]) -> float:
    """Smallest distance between two sets of closed rings that do not cross (mm)."""
    if not rings_a or not rings_b:
        return np.inf
    pa, pb = np.vstack(rings_a), np.vstack(rings_b)
    seg = [
        (np.vstack([r[:-1] for r in rs]), np.vstack([r[1:] for r in rs]))
        for rs in (rings_a, rings_b)
    ]
    # separated segment sets are closest at an end point of one of them
    return min(_point_segment_distance(pa, *seg[1]), _point_segment_distance(pb, *seg[0]))


def dxf_min_gap(path: Path) -> float:
    """The smallest gap (mm) between different electrodes of a DXF (``inf``: one)."""
    rings = read_dxf_electrodes(path)
    names = sorted(rings)
    return min(
        (ring_gap(rings[a], rings[b]) for i, a in enumerate(names) for b in names[i + 1 :]),
        default=np.inf,
    )
