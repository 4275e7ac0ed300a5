"""The Cartesian grid of the level set (``Grid``) and the error of a bad level-set file."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

#: Relative tolerance on the uniformity of grid coordinates.
_UNIFORM_RTOL = 1e-6


class LevelSetFileError(ValueError):
    """A level-set file is missing, unreadable or inconsistent (the message names the file)."""


def _check_coords(c: np.ndarray, name: str) -> str | None:
    """Return a description of what is wrong with a coordinate array, or None if it is fine."""
    if c.ndim != 1:
        return f"'{name}' must be one-dimensional, got shape {c.shape}"
    if c.size < 2:
        return f"'{name}' needs at least 2 coordinates, got {c.size}"
    if not np.all(np.isfinite(c)):
        return f"'{name}' contains non-finite values"
    d = np.diff(c)
    if np.any(d <= 0):
        return f"'{name}' is not strictly increasing"
    h = (c[-1] - c[0]) / (c.size - 1)
    if np.max(np.abs(d - h)) > _UNIFORM_RTOL * h:
        return f"'{name}' is not uniformly spaced (spacing varies by {np.ptp(d):.3g})"
    return None


@dataclass(frozen=True, eq=False)
class Grid:
    """Uniform Cartesian grid of nodes; level-set arrays on it have shape ``(ny, nx)``.

    Attributes:
        x: Node x coordinates in metres, shape ``(nx,)``, strictly increasing and uniform.
        y: Node y coordinates in metres, shape ``(ny,)``, strictly increasing and uniform.
    """

    x: np.ndarray
    y: np.ndarray
    # the membrane's signed distance at the nodes (m, positive inside, negative outside
    # and in holes), None: the membrane fills the grid (today's square)
    region: np.ndarray | None = None
    # bounds that hold the level set (each ``(ny, nx)``, m): ``phi <= b`` for each of
    # ``excluded`` (where no electrode may go: keep-out zones, glued bodies),
    # ``phi >= b`` for each of ``forced`` (where an electrode must: keep-in zones), the
    # electrode it is forced for in ``forced_for`` (-1 or none given: every one); see
    # ``hold``
    excluded: tuple[np.ndarray, ...] = ()
    forced: tuple[np.ndarray, ...] = ()
    forced_for: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for name in ("x", "y"):
            c = np.array(getattr(self, name), dtype=float)
            problem = _check_coords(c, name)
            if problem is not None:
                raise ValueError(f"invalid grid: {problem}")
            c.setflags(write=False)
            object.__setattr__(self, name, c)
        if self.region is not None:
            r = np.array(self.region, dtype=float)
            if r.shape != (self.y.size, self.x.size):
                raise ValueError(f"invalid grid: region has shape {r.shape}, not (ny, nx)")
            r.setflags(write=False)
            object.__setattr__(self, "region", r)
        for name in ("excluded", "forced"):
            arrays = tuple(np.array(b, dtype=float) for b in getattr(self, name))
            for b in arrays:
                if b.shape != (self.y.size, self.x.size):
                    raise ValueError(f"invalid grid: a bound in {name} has shape {b.shape}")
                b.setflags(write=False)
            object.__setattr__(self, name, arrays)
        owners = tuple(int(k) for k in self.forced_for) or (-1,) * len(self.forced)
        if len(owners) != len(self.forced):
            raise ValueError("invalid grid: forced_for must name one electrode per bound")
        object.__setattr__(self, "forced_for", owners)

    def hold(self, phi: np.ndarray, electrode: int | None = None, gap: float = 0.0) -> np.ndarray:
        """``phi`` of ``electrode`` held by the bounds: ``max(min(phi, *excluded, *others),
        *forced)``, ``forced`` the bounds of every electrode and ``electrode``'s own (None:
        of every electrode only), ``others`` ``-gap - b`` for the forced bounds ``b`` of
        the other electrodes (kept ``gap`` away from where they must be, as
        ``levelset.exclude`` keeps electrodes apart); ``phi`` itself without bounds.
        Idempotent, and 1-Lipschitz bounds keep a 1-Lipschitz level set so (a minimum and
        a maximum of such functions)."""
        if not (self.excluded or self.forced):
            return phi
        out = phi
        for b in self.excluded:
            out = np.minimum(out, b)
        own = []
        for b, owner in zip(self.forced, self.forced_for, strict=True):
            if owner == -1 or owner == electrode:
                own.append(b)
            elif electrode is not None:
                out = np.minimum(out, -gap - b)
        for b in own:
            out = np.maximum(out, b)
        return out

    def confine(self, phi: np.ndarray) -> np.ndarray:
        """``hold(min(phi, region))``: the electrode ``{phi > 0}`` cut to the membrane and
        held by the bounds of every electrode (``phi`` itself without a region or bounds;
        an electrode's own keep-in zones are in its level set, held where it is made); the
        forced regions lie in the membrane, so the order does not matter."""
        return self.hold(phi if self.region is None else np.minimum(phi, self.region))

    @classmethod
    def over(cls, xmin: float, xmax: float, ymin: float, ymax: float, nx: int, ny: int) -> Grid:
        """Grid of ``nx`` x ``ny`` nodes spanning the rectangle [xmin, xmax] x [ymin, ymax].

        Args:
            xmin: Left edge (m).
            xmax: Right edge (m).
            ymin: Bottom edge (m).
            ymax: Top edge (m).
            nx: Number of nodes along x (>= 2).
            ny: Number of nodes along y (>= 2).
        """
        return cls(np.linspace(xmin, xmax, int(nx)), np.linspace(ymin, ymax, int(ny)))

    @classmethod
    def square(cls, half_width: float = 0.02, n: int = 81) -> Grid:
        """Square grid of ``n`` x ``n`` nodes over [-half_width, half_width]^2 (default: D)."""
        return cls.over(-half_width, half_width, -half_width, half_width, n, n)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Grid):
            return NotImplemented
        return np.array_equal(self.x, other.x) and np.array_equal(self.y, other.y)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (
            f"Grid(nx={self.nx}, ny={self.ny}, x=[{self.x[0]:.6g}, {self.x[-1]:.6g}], "
            f"y=[{self.y[0]:.6g}, {self.y[-1]:.6g}])"
        )

    @property
    def nx(self) -> int:
        """Number of nodes along x."""
        return int(self.x.size)

    @property
    def ny(self) -> int:
        """Number of nodes along y."""
        return int(self.y.size)

    @property
    def shape(self) -> tuple[int, int]:
        """Shape ``(ny, nx)`` of level-set arrays on this grid."""
        return (self.ny, self.nx)

    @property
    def dx(self) -> float:
        """Node spacing along x (m)."""
        return float((self.x[-1] - self.x[0]) / (self.nx - 1))

    @property
    def dy(self) -> float:
        """Node spacing along y (m)."""
        return float((self.y[-1] - self.y[0]) / (self.ny - 1))

    @property
    def h(self) -> float:
        """Smallest node spacing (m)."""
        return min(self.dx, self.dy)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` in metres."""
        return (float(self.x[0]), float(self.x[-1]), float(self.y[0]), float(self.y[-1]))

    @property
    def cell_area(self) -> float:
        """Area of one grid cell ``dx * dy`` (m^2)."""
        return self.dx * self.dy

    @property
    def total_area(self) -> float:
        """Area of the rectangle covered by the grid (m^2)."""
        return float((self.x[-1] - self.x[0]) * (self.y[-1] - self.y[0]))

    @cached_property
    def X(self) -> np.ndarray:  # noqa: N802 - conventional name
        """Node x coordinates as a ``(ny, nx)`` array (read-only)."""
        X = np.broadcast_to(self.x[None, :], self.shape).copy()
        X.setflags(write=False)
        return X

    @cached_property
    def Y(self) -> np.ndarray:  # noqa: N802 - conventional name
        """Node y coordinates as a ``(ny, nx)`` array (read-only)."""
        Y = np.broadcast_to(self.y[:, None], self.shape).copy()
        Y.setflags(write=False)
        return Y

    @cached_property
    def weights(self) -> np.ndarray:
        """Trapezoidal quadrature weights of the nodes, shape ``(ny, nx)``, summing to the area;
        with a ``region``, each times the part of its node's cell in the membrane (linear in
        the signed distance across one spacing), so that smoothed areas count the membrane
        only."""
        wx = np.full(self.nx, self.dx)
        wx[[0, -1]] *= 0.5
        wy = np.full(self.ny, self.dy)
        wy[[0, -1]] *= 0.5
        w = wy[:, None] * wx[None, :]
        if self.region is not None:
            w = w * np.clip(self.region / self.h + 0.5, 0.0, 1.0)
        w.setflags(write=False)
        return w

    def check(self, a: np.ndarray, name: str = "phi") -> np.ndarray:
        """Return ``a`` as a float array after checking that it has this grid's shape."""
        a = np.asarray(a, dtype=float)
        if a.shape != self.shape:
            raise ValueError(f"{name} has shape {a.shape}, expected {self.shape} (ny, nx)")
        return a
