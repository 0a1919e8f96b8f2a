"""Obstacles and the robot footprint: clearance and collision.

Clearance between two convex shapes is the largest distance they can be
moved apart before touching (negative: penetration).  For two rectangles it is
computed from the eight vertex-to-rectangle signed distances: for separated
convex polygons the closest pair always involves a vertex, so the minimum of
those distances is exact.  When they overlap, the deepest vertex gives the
(negative) value; the first contact between two convex polygons is always a
vertex touching an edge, so a contact is detected at the step it starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Box", "Circle", "footprint_clearance", "rect_sdf"]


@dataclass(frozen=True)
class Box:
    """A rectangular obstacle."""

    center: tuple[float, float]
    """centre [m]"""
    size: tuple[float, float] = (0.10, 0.10)
    """side lengths along its own x and y [m]"""
    yaw: float = 0.0
    """orientation [rad]"""

    def __post_init__(self):
        object.__setattr__(self, "center", tuple(float(v) for v in self.center))
        object.__setattr__(self, "size", tuple(float(v) for v in self.size))
        if len(self.center) != 2 or len(self.size) != 2:
            raise ValueError("box center and size must have two entries each")
        if min(self.size) <= 0:
            raise ValueError(f"box size must be > 0, got {self.size}")

    @property
    def kind(self) -> str:
        """``"box"``: what the clearance and the ray casts dispatch on."""
        return "box"

    def corners(self) -> np.ndarray:
        """The four corners, counter-clockwise, shape (4, 2) [m]."""
        hx, hy = self.size[0] / 2, self.size[1] / 2
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        loc = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        return np.array(self.center) + loc @ np.array([[c, s], [-s, c]])


@dataclass(frozen=True)
class Circle:
    """A circular obstacle (a post, a bin)."""

    center: tuple[float, float]
    """centre [m]"""
    radius: float = 0.05
    """[m]"""

    def __post_init__(self):
        object.__setattr__(self, "center", tuple(float(v) for v in self.center))
        if len(self.center) != 2:
            raise ValueError("circle center must have two entries")
        if self.radius <= 0:
            raise ValueError(f"circle radius must be > 0, got {self.radius}")

    @property
    def kind(self) -> str:
        """``"circle"``: what the clearance and the ray casts dispatch on."""
        return "circle"


def rect_sdf_parts(ops, px, py, hx, hy):
    """Parts of the signed distance of a point to a centred, axis-aligned rectangle.

    Returns ``(out2, inside)``: the squared distance to the rectangle when the
    point is outside (0 inside), and the (negative) depth when inside (0 outside).
    ``sdf = sqrt(out2) + inside``.
    """
    qx = ops.fabs(px) - hx
    qy = ops.fabs(py) - hy
    ox = ops.fmax(qx, 0.0)
    oy = ops.fmax(qy, 0.0)
    return ox * ox + oy * oy, ops.fmin(ops.fmax(qx, qy), 0.0)


def rect_sdf(ops, px, py, hx, hy):
    """Signed distance of a point to a centred, axis-aligned rectangle [m]."""
    out2, inside = rect_sdf_parts(ops, px, py, hx, hy)
    return ops.sqrt(out2) + inside


def _to_local(px, py, cx, cy, c, s):
    dx, dy = px - cx, py - cy
    return c * dx + s * dy, -s * dx + c * dy


def footprint_clearance(ops, F, x, y, c, s, obs, kind: str, footprint: str):
    """Clearance [m] between the robot footprint and one obstacle.

    Parameters
    ----------
    F : namespace
        Footprint numbers: ``radius`` (circle) or ``hl, hw, off`` (rectangle
        half-length, half-width, centre offset ahead of the axle).
    x, y, c, s : pose of the axle centre, heading as (cos, sin).
    obs : namespace
        ``box``: ``cx, cy, hx, hy, c, s``; ``circle``: ``cx, cy, r``.
    kind : 'box' or 'circle'
    footprint : 'rect' or 'circle'
    """
    if footprint == "circle":
        if kind == "circle":
            dx, dy = x - obs.cx, y - obs.cy
            return ops.sqrt(dx * dx + dy * dy) - obs.r - F.radius
        lx, ly = _to_local(x, y, obs.cx, obs.cy, obs.c, obs.s)
        return rect_sdf(ops, lx, ly, obs.hx, obs.hy) - F.radius
    # Rectangular footprint, centre and axes.
    rcx, rcy = x + F.off * c, y + F.off * s
    if kind == "circle":
        lx, ly = _to_local(obs.cx, obs.cy, rcx, rcy, c, s)
        return rect_sdf(ops, lx, ly, F.hl, F.hw) - obs.r
    best_out2 = None
    best_in = None

    def accumulate(out2, inside):
        nonlocal best_out2, best_in
        if best_out2 is None:
            best_out2, best_in = out2, inside
        else:
            best_out2 = ops.fmin(best_out2, out2)
            best_in = ops.fmin(best_in, inside)

    # Robot corners in the obstacle frame.
    for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        vx = rcx + sx * F.hl * c - sy * F.hw * s
        vy = rcy + sx * F.hl * s + sy * F.hw * c
        lx, ly = _to_local(vx, vy, obs.cx, obs.cy, obs.c, obs.s)
        accumulate(*rect_sdf_parts(ops, lx, ly, obs.hx, obs.hy))
    # Obstacle corners in the robot frame.
    for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        vx = obs.cx + sx * obs.hx * obs.c - sy * obs.hy * obs.s
        vy = obs.cy + sx * obs.hx * obs.s + sy * obs.hy * obs.c
        lx, ly = _to_local(vx, vy, rcx, rcy, c, s)
        accumulate(*rect_sdf_parts(ops, lx, ly, F.hl, F.hw))
    # (fmax: a smooth back-end's soft minimum can dip below zero.)
    return ops.sqrt(ops.fmax(best_out2, 0.0)) + best_in
