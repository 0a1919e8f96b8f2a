"""TurtleBot3 Burger: actuation and exact kinematics (section 2 of the paper).

Numbers are those of ``shared/facts/turtlebot3.md`` (ROBOTIS' turtlebot3 and
OpenCR firmware sources).  Functions take an ``ops`` back-end
(:mod:`smc_tune.ops`) so the numpy reference simulator and the compiled kernel
share them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["RobotConfig", "LIMIT_SETS", "actuate", "integrate_arc"]

#: Command limits ``(u_max [m/s], w_max [rad/s])`` of the three published sets.
LIMIT_SETS = {
    # Specification / teleop (the paper's Table 1).
    "spec": (0.22, 2.84),
    # OpenCR firmware clamp: r * 2 pi * 61/60 and that over half the track.
    "firmware": (0.033 * 2 * math.pi * 61 / 60, 0.033 * 2 * math.pi * 61 / 60 / 0.080),
}


@dataclass(frozen=True)
class RobotConfig:
    """Kinematics, limits and actuator of the Burger."""

    wheel_radius: float = 0.033  #: [m]
    track: float = 0.160  #: wheel separation [m]
    limits: Literal["spec", "firmware", "none"] = "spec"
    """Which command limit set clips (u, w): ``spec`` (0.22 m/s, 2.84 rad/s, the
    paper's Table 1), ``firmware`` (0.2108 m/s, 2.635 rad/s) or ``none``."""
    wheel_max: float | None = 0.267
    """Each wheel's speed is clipped on its own to this [m/s] (the firmware's
    LIMIT_X_MAX_VELOCITY; curvature is not preserved); ``None``: no clip."""
    quantize: bool = False  #: truncate u and w to 0.01 steps (int32(v*100) on the wire)
    lag_tau: float = 0.0  #: first-order actuator lag time constant [s]; 0 = none
    delay_steps: int = 0  #: command delay in whole control periods
    footprint: Literal["rect", "circle"] = "rect"
    """Collision shape: the 0.138 x 0.178 m rectangle (``rect``) or a circle."""
    radius: float = 0.105  #: radius of the circular footprint [m]
    length: float = 0.138  #: rectangle length along the heading [m]
    width: float = 0.178  #: rectangle width across the heading [m]
    rect_offset: float = -0.032  #: rectangle centre ahead of the axle [m] (negative: behind)

    def __post_init__(self):
        if self.limits not in ("spec", "firmware", "none"):
            raise ValueError(f"robot.limits must be 'spec', 'firmware' or 'none', got {self.limits!r}")
        if self.footprint not in ("rect", "circle"):
            raise ValueError(f"robot.footprint must be 'rect' or 'circle', got {self.footprint!r}")
        for name in ("wheel_radius", "track", "radius", "length", "width"):
            if getattr(self, name) <= 0:
                raise ValueError(f"robot.{name} must be > 0, got {getattr(self, name)}")
        if self.wheel_max is not None and self.wheel_max <= 0:
            raise ValueError(f"robot.wheel_max must be > 0 or null, got {self.wheel_max}")
        if self.lag_tau < 0:
            raise ValueError(f"robot.lag_tau must be >= 0, got {self.lag_tau}")
        if int(self.delay_steps) != self.delay_steps or self.delay_steps < 0:
            raise ValueError(f"robot.delay_steps must be a whole number >= 0, got {self.delay_steps}")

    @property
    def u_max(self) -> float:
        """Linear-velocity clip [m/s] (inf for ``limits='none'``)."""
        return LIMIT_SETS[self.limits][0] if self.limits != "none" else math.inf

    @property
    def w_max(self) -> float:
        """Angular-velocity clip [rad/s] (inf for ``limits='none'``)."""
        return LIMIT_SETS[self.limits][1] if self.limits != "none" else math.inf

    def lag_alpha(self, dt: float) -> float:
        """Per-period gain of the discrete first-order lag (1 = no lag)."""
        return 1.0 if self.lag_tau == 0 else 1.0 - math.exp(-dt / self.lag_tau)


def actuate(ops, R, u, w, *, quantize: bool):
    """Map a command to the velocities the wheels produce.

    Order: truncation to 0.01 steps (if ``quantize``), clip of (u, w) to the
    limit set, mapping to wheel speeds, clip of each wheel on its own, back
    to (u, w).  ``R`` is a namespace with ``u_max``, ``w_max``, ``wheel_max``
    and ``track`` (numbers or symbols; use a huge number for 'no limit'), and
    optionally ``half_track`` and ``inv_track`` precomputed.
    """
    if quantize:
        # int32(v * 100) truncates toward zero.
        u = ops.sign(u) * ops.floor(ops.fabs(u) * 100.0 + 1e-9) / 100.0
        w = ops.sign(w) * ops.floor(ops.fabs(w) * 100.0 + 1e-9) / 100.0
    u = ops.fmin(ops.fmax(u, -R.u_max), R.u_max)
    w = ops.fmin(ops.fmax(w, -R.w_max), R.w_max)
    half = getattr(R, "half_track", None)
    inv = getattr(R, "inv_track", None)
    if half is None:
        half, inv = 0.5 * R.track, 1.0 / R.track
    vr = ops.fmin(ops.fmax(u + half * w, -R.wheel_max), R.wheel_max)
    vl = ops.fmin(ops.fmax(u - half * w, -R.wheel_max), R.wheel_max)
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


def max_turn(R, dt: float) -> float:
    """Largest |w| dt the actuation can produce in one period [rad]."""
    w = min(R.w_max, (2.0 * R.wheel_max / R.track) if R.wheel_max is not None else math.inf)
    return w * dt
