"""TurtleBot3 Burger: actuation and exact kinematics (section 2 of the paper).

Numbers are those of ``shared/facts/turtlebot3.md`` (ROBOTIS' turtlebot3 and
OpenCR firmware sources).  Functions take an ``ops`` back-end
(:mod:`smc_tune.runtime.ops`) so the numpy reference simulator and the compiled kernel
share them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["RobotConfig", "actuate", "integrate_arc", "wheel_speeds"]


@dataclass(frozen=True)
class RobotConfig:
    """Geometry of the Burger: wheels and collision footprint (the realism is
    :class:`smc_tune.model.plant.PlantConfig`)."""

    wheel_radius: float = 0.033
    """[m]"""
    track: float = 0.160
    """wheel separation [m]"""
    footprint: Literal["rect", "circle"] = "rect"
    """Collision shape: the 0.138 x 0.178 m rectangle (``rect``) or a circle."""
    radius: float = 0.105
    """radius of the circular footprint [m]"""
    length: float = 0.138
    """rectangle length along the heading [m]"""
    width: float = 0.178
    """rectangle width across the heading [m]"""
    rect_offset: float = -0.032
    """rectangle centre ahead of the axle [m] (negative: behind)"""

    def __post_init__(self):
        if self.footprint not in ("rect", "circle"):
            raise ValueError(f"robot.footprint must be 'rect' or 'circle', got {self.footprint!r}")
        for name in ("wheel_radius", "track", "radius", "length", "width"):
            if getattr(self, name) <= 0:
                raise ValueError(f"robot.{name} must be > 0, got {getattr(self, name)}")


def wheel_speeds(ops, R, u, w, *, quantize: bool):
    """Wheel speed targets ``(v_right, v_left)`` [m/s] the firmware makes of a command.

    Order: truncation to 0.01 steps (if ``quantize``), clip of (u, w) to the
    limit set, mapping to wheel speeds, clip of each wheel on its own.  ``R``
    is a namespace with ``u_max``, ``w_max``, ``wheel_max`` and ``track``
    (numbers or symbols; use a huge number for 'no limit'), and optionally
    ``half_track`` precomputed.
    """
    if quantize:
        # int32(v * 100) truncates toward zero.
        u = ops.sign(u) * ops.floor(ops.fabs(u) * 100.0 + 1e-9) / 100.0
        w = ops.sign(w) * ops.floor(ops.fabs(w) * 100.0 + 1e-9) / 100.0
    u = ops.fmin(ops.fmax(u, -R.u_max), R.u_max)
    w = ops.fmin(ops.fmax(w, -R.w_max), R.w_max)
    half = getattr(R, "half_track", None)
    if half is None:
        half = 0.5 * R.track
    vr = ops.fmin(ops.fmax(u + half * w, -R.wheel_max), R.wheel_max)
    vl = ops.fmin(ops.fmax(u - half * w, -R.wheel_max), R.wheel_max)
    return vr, vl


def actuate(ops, R, u, w, *, quantize: bool):
    """The velocities ``(u, w)`` the wheels produce for a command (:func:`wheel_speeds`, back to u, w)."""
    vr, vl = wheel_speeds(ops, R, u, w, quantize=quantize)
    inv = getattr(R, "inv_track", None)
    if inv is None:
        inv = 1.0 / R.track
    return 0.5 * (vr + vl), (vr - vl) * inv


def arc_series_terms(max_th: float) -> int:
    """Fewest Taylor terms making :func:`integrate_arc` exact to 1e-17 for ``|th| <= max_th``.

    0 means the turn can be too large for the series: use libm.
    """
    if not math.isfinite(max_th) or max_th > 0.5:
        return 0
    for n in range(1, 12):
        # The first omitted terms are of order th^(2n) / (2n+1)!.
        if max_th ** (2 * n) / math.factorial(2 * n + 1) < 1e-17:
            return n
    return 0


def _horner(t2, coeffs):
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = c + t2 * acc
    return acc


def integrate_arc(ops, x, y, c, s, u, w, dt, *, terms: int = 0):
    """Exact pose after ``dt`` at constant (u, w): an arc, not an Euler step.

    The heading is carried as ``(cos psi, sin psi)`` and rotated, which avoids
    re-evaluating trigonometric functions of ``psi``.

    With ``terms > 0`` the turn ``th = w dt`` is known to be small enough
    (:func:`arc_series_terms`) for ``sin(th)/th`` and ``(1 - cos th)/th^2`` to be
    evaluated by Taylor polynomials of that many terms, whose truncation error
    is below 1e-17: the same numbers to machine precision, without libm calls
    or divisions.

    Returns ``x, y, c, s`` after the step.
    """
    th = w * dt
    if terms > 0:
        t2 = th * th
        f1 = _horner(t2, [(-1) ** j / math.factorial(2 * j + 1) for j in range(terms)])
        g = _horner(t2, [(-1) ** j / math.factorial(2 * j + 2) for j in range(terms)])
        st = th * f1
        ct = 1.0 - t2 * g
        f2 = th * g
    else:
        small = ops.fabs(th) < 1e-4
        th_safe = ops.where(small, 1.0, th)
        ct = ops.cos(th)
        st = ops.sin(th)
        # sin(th)/th and (1 - cos th)/th, with their series near 0.
        f1 = ops.where(small, 1.0 - th * th / 6.0, st / th_safe)
        f2 = ops.where(small, th / 2.0 - th * th * th / 24.0, (1.0 - ct) / th_safe)
    d = u * dt
    x_new = x + d * (c * f1 - s * f2)
    y_new = y + d * (s * f1 + c * f2)
    c_new = c * ct - s * st
    s_new = s * ct + c * st
    return x_new, y_new, c_new, s_new


def max_turn(w_max: float, wheel_max: float | None, track: float, dt: float) -> float:
    """Largest |w| dt the actuation can produce in one step of ``dt`` [s] [rad]."""
    w = min(w_max, (2.0 * wheel_max / track) if wheel_max is not None else math.inf)
    return w * dt
