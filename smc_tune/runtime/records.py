"""The records a controller is set with: the gains and the controller and avoidance settings.

:class:`Gains` (with the root condition of the sliding surface) and :class:`ControllerSettings` /
:class:`AvoidanceSettings` are typed, validated, frozen records with one unit per field; numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .burger import U_MAX, W_MAX

__all__ = ["Gains", "discrete_margin", "ControllerSettings", "AvoidanceSettings", "GAIN_NAMES", "N_GAINS", "BIG_RANGE"]



BIG_RANGE = 1.0e3
"""Stand-in distance [m] for 'no valid return' (finite, so averages stay finite)."""

GAIN_NAMES = ("lambda_p", "lambda_i", "lambda_d", "k")
#: How many gains there are: a search's first coordinates, the columns of a gain batch.
N_GAINS = len(GAIN_NAMES)


#: What the reference does while the rule avoids (:attr:`AvoidanceSettings.wait`).
WAITS = ("off", "after", "during")
#: Styles of the avoidance rule (the index is the simulator's value): the paper's switch, or a barrier filter.
STYLES = ("switch", "filter", "detour")

MAX_GAIN = 1e6  #: larger gains are typing errors, and overflow the law's arithmetic


def discrete_margin(lp, li, ld, period):
    """The margin of the law's sampled loop: ``1 - (4 lambda_d + T^2 lambda_i) / (2 T lambda_p)``.

    On a plant that moves the tracked point exactly as commanded over a control period ``T`` (no command
    latency, no wheel lag: Gazebo's diff drive, the ideal profile), each axis of the law's error obeys, with
    the backward differences of :mod:`.law` and ``k`` left out,

        e[n+1] = e[n] - T (ki e[n] + kd (e[n] - 2 e[n-1] + e[n-2]) / T^2),   ki = li/lp, kd = ld/lp,

    whose characteristic polynomial is ``z^3 + (b + c - 1) z^2 - 2 c z + c`` with ``b = T ki``, ``c = kd / T``.
    By Jury's test it is stable exactly when ``4 c + b < 2`` (for ``b`` in (0, 2) the other three conditions
    follow from this one), i.e. ``4 lambda_d + T^2 lambda_i < 2 T lambda_p``.  Where it fails, a root leaves
    the unit circle at ``z = -1``: a command whose sign flips every period, the chattering a lag hides (the
    robot's wheel lag and latency stabilise gains Gazebo does not).  A faster control rate (smaller ``T``)
    *tightens* it: ``lambda_d < T lambda_p / 2`` as ``T -> 0``.  Floats, arrays or CasADi symbols alike.

    >>> round(discrete_margin(1.0, 0.5, 1e-6, 0.1), 4)   # the paper's gains at 10 Hz
    0.975
    >>> discrete_margin(1.4387, 0.8999, 0.0929, 0.1) < 0  # a lag-tuned lambda_d: chatters without the lag
    True
    """
    return 1.0 - (4.0 * ld + period**2 * li) / (2.0 * period * lp)


@dataclass(frozen=True)
class Gains:
    """The four gains of the PID sliding surface and the switching term.

    ``s = lambda_p e + lambda_i int(e) + lambda_d de/dt`` and the switching
    gain ``k`` of ``u_d = J^-1 k sig(s)``.  The surface polynomial
    ``lambda_d r^2 + lambda_p r + lambda_i`` has real negative roots when
    ``lambda_p^2 > 4 lambda_d lambda_i`` (section 3.1): that root condition is
    checked here.
    """

    lambda_p: float
    """proportional gain of the surface [-]"""
    lambda_i: float
    """integral gain [1/s]"""
    lambda_d: float
    """derivative gain [s]"""
    k: float
    """switching gain [m/s]"""

    def __post_init__(self):
        for name in GAIN_NAMES:
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or isinstance(v, bool):
                raise ValueError(f"gain {name} must be a number, got {v!r}")
            if not math.isfinite(float(v)):
                raise ValueError(f"gain {name} must be finite, got {float(v)}")
            if abs(float(v)) > MAX_GAIN:
                raise ValueError(f"gain {name} must be at most {MAX_GAIN:g} in size, got {float(v):g}")
            object.__setattr__(self, name, float(v))
        if self.lambda_p <= 0:
            raise ValueError(f"gain lambda_p must be > 0, got {self.lambda_p}")
        if self.lambda_i <= 0:
            raise ValueError(f"gain lambda_i must be > 0, got {self.lambda_i}")
        if self.lambda_d < 0:
            raise ValueError(f"gain lambda_d must be >= 0, got {self.lambda_d}")
        if self.k < 0:
            raise ValueError(f"gain k must be >= 0, got {self.k}")
        if not self.lambda_p**2 > 4.0 * self.lambda_d * self.lambda_i:
            raise ValueError(
                "gains break the root condition lambda_p^2 > 4 lambda_d lambda_i: "
                f"{self.lambda_p:g}^2 = {self.lambda_p**2:g} <= "
                f"4*{self.lambda_d:g}*{self.lambda_i:g} = {4 * self.lambda_d * self.lambda_i:g}"
            )

    @property
    def root_margin(self) -> float:
        """``1 - 4 lambda_d lambda_i / lambda_p^2``, in (0, 1]; 0 is the boundary."""
        return 1.0 - 4.0 * self.lambda_d * self.lambda_i / self.lambda_p**2

    def discrete_margin(self, period: float) -> float:
        """``1 - (4 lambda_d + T^2 lambda_i) / (2 T lambda_p)`` at control period ``T`` [s]: > 0 where the law's
        sampled loop is stable on a plant that moves the tracked point as commanded (Gazebo, no lag); see
        :func:`discrete_margin`."""
        return discrete_margin(self.lambda_p, self.lambda_i, self.lambda_d, period)

    def stable_rates(self) -> tuple[float, float]:
        """``(f_lo, f_hi)`` [Hz]: the control rates whose sampled loop is stable on a lag-free plant
        (``discrete_margin > 0``).  ``4 lambda_d + T^2 lambda_i < 2 T lambda_p`` holds for ``T`` between the
        roots ``(lambda_p -+ sqrt(lambda_p^2 - 4 lambda_i lambda_d)) / lambda_i``, real by the root condition:
        too slow a rate lets the integral term overshoot, too fast a one the derivative term.

        >>> lo, hi = Gains(1.0, 0.5, 0.01, 0.0).stable_rates()
        >>> round(lo, 4), round(hi, 2)
        (0.2513, 49.75)
        """
        r = math.sqrt(self.lambda_p**2 - 4.0 * self.lambda_i * self.lambda_d)
        t_lo = 4.0 * self.lambda_d / (self.lambda_p + r)  # (the smaller root, written without cancellation)
        t_hi = (self.lambda_p + r) / self.lambda_i
        return 1.0 / t_hi, (math.inf if t_lo == 0 else 1.0 / t_lo)

    def as_array(self) -> np.ndarray:
        """``[lambda_p, lambda_i, lambda_d, k]``."""
        return np.array([self.lambda_p, self.lambda_i, self.lambda_d, self.k])

    def as_dict(self) -> dict:
        """``{name: value}`` in :data:`GAIN_NAMES`' order (as a result's rows and the parameter file hold them)."""
        return {n: getattr(self, n) for n in GAIN_NAMES}

    @classmethod
    def from_array(cls, x) -> "Gains":
        """Build from ``[lambda_p, lambda_i, lambda_d, k]``."""
        x = np.asarray(x, dtype=float).ravel()
        if x.size != 4:
            raise ValueError(f"expected 4 gains (lambda_p, lambda_i, lambda_d, k), got {x.size}")
        return cls(*map(float, x))

    @classmethod
    def parse(cls, text: str) -> "Gains":
        """Parse ``"lambda_p,lambda_i,lambda_d,k"`` (as on the command line)."""
        parts = text.replace(" ", "").split(",")
        if "" in parts:
            raise ValueError(f"gains: field {parts.index('') + 1} of {text!r} is empty "
                             f"(4 comma-separated numbers lambda_p,lambda_i,lambda_d,k)")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"gains must be 4 comma-separated numbers, got {text!r}") from None
        if len(values) != 4:
            raise ValueError(
                f"gains must be 4 comma-separated numbers lambda_p,lambda_i,lambda_d,k; got {len(values)}"
            )
        return cls.from_array(values)


@dataclass(frozen=True)
class AvoidanceSettings:
    """The LiDAR obstacle-avoidance rule of section 3.2 and its variants.

    The literal rule (the defaults): if any valid beam in the front
    ``sector_deg`` is shorter than ``r_o``, command ``(u_avoid, w_avoid)``;
    otherwise the SMC command.
    """

    enabled: bool = True
    """apply the rule at all"""
    r_o: float = 0.15
    """trigger distance R_o [m] (the paper's gamma_i = 15 cm)"""
    u_avoid: float = 0.05
    """linear velocity while avoiding [m/s]"""
    w_avoid: float = 0.5
    """angular velocity magnitude while avoiding [rad/s]"""
    sector_deg: float = 180.0
    """width of the front sector, centred on the heading [deg]"""
    invalid: Literal["ignore", "too_close"] = "ignore"
    """Invalid returns (published as 0.0): ``ignore`` them, or count them as
    ``too_close`` (what a naive ``min(ranges) < R_o`` does)."""
    release: float | None = None
    """Hysteresis: leave avoidance only once the nearest valid front return is
    at least this far [m]; ``None`` means ``r_o`` (the literal rule)."""
    hold_time: float = 0.0
    """minimum time spent in an avoidance episode [s]"""
    turn: Literal["left", "away"] = "left"
    """``left``: always turn counter-clockwise (the paper); ``away``: turn away
    from the side of the nearest return, chosen when the episode starts."""
    wait: Literal["off", "after", "during"] = "off"
    """A reference that waits: its clock slows to ``wait_rate`` for ``settle_time`` after each avoidance episode
    (``after``: the robot rejoins a reference that ran on past the obstacle and now waits for it), or while
    avoiding too (``during``); ``off`` (the paper): it runs on."""
    wait_rate: float = 0.3
    """With ``wait``: the reference's clock rate while it waits, a share of real time (0 holds it, which can
    leave it waiting behind an obstacle for ever: ``progress`` shows it)."""
    settle_time: float = 1.0
    """[s] after an avoidance episode during which the tracking is not yet judged (``ise_track``) and, with
    ``wait``, the reference still holds."""
    style: Literal["switch", "filter", "detour"] = "switch"
    """``switch`` (the paper): below ``r_o`` the rule takes over with ``u_avoid`` and a turn of ``w_avoid``;
    ``filter``: the law keeps command and a barrier filters its tracked-point velocity: within ``release`` of
    the nearest return it approaches it no faster than ``gamma (d - r_o)``, and what it may not spend towards
    the return becomes a slide round it (to the left, or away from the return's side): one smooth detour.
    ``u_avoid`` and ``w_avoid`` do not apply to it; its episode lasts while it acts, while the return is
    within ``release`` and until ``hold_time`` after it last acted (a pause in one detour is not a new one).
    ``detour``: the law keeps command and tracks the reference moved out of a keep-out disk of radius
    ``r_o + offset`` round the last return seen within ``release`` (remembered relative to the reference once out of
    sight), sideways to the path (its left, or away from the side the return is on), the move a first-order lag
    of ``offset_time``; when the robot comes from afar and its line of sight to the reference crosses the disk,
    it tracks the disk's tangent point instead; the barrier of ``filter`` at ``r_o`` and ``gamma`` guards what
    the disk misses; its episode lasts while the reference is moved."""
    gamma: float = 1.0
    """the barrier's rate with ``style: filter`` [1/s]: how fast the gap to ``r_o`` may close"""
    offset: float = 0.2
    """with ``style: detour``: how far beyond ``r_o`` the keep-out disk round the last return seen reaches [m]
    (its radius is ``r_o + offset``: the moved reference stays where the barrier lets the robot go)"""
    offset_time: float = 1.0
    """with ``style: detour``: the time constant [s] of the first-order lag by which the tracked reference moves
    out to the disk's edge and back"""

    def __post_init__(self):
        _finite(self, "avoidance", ("r_o", "u_avoid", "w_avoid", "sector_deg", "release", "hold_time",
                                    "settle_time", "wait_rate", "gamma", "offset", "offset_time"))
        if not isinstance(self.enabled, (bool, np.bool_)):
            raise ValueError(f"avoidance.enabled must be true or false, got {self.enabled!r}")
        if self.wait not in WAITS:
            raise ValueError(f"avoidance.wait must be one of {', '.join(WAITS)}, got {self.wait!r}")
        if self.settle_time < 0:
            raise ValueError(f"avoidance.settle_time must be >= 0, got {self.settle_time}")
        if not 0 <= self.wait_rate <= 1:
            raise ValueError(f"avoidance.wait_rate must be in [0, 1], got {self.wait_rate}")
        if self.r_o <= 0:
            raise ValueError(f"avoidance.r_o must be > 0, got {self.r_o}")
        if not 0 <= self.u_avoid <= U_MAX:
            raise ValueError(f"avoidance.u_avoid must be in [0, {U_MAX}] m/s, got {self.u_avoid}")
        if not 0 < self.w_avoid <= W_MAX:
            raise ValueError(f"avoidance.w_avoid must be in (0, {W_MAX}] rad/s, got {self.w_avoid}")
        if not 0 < self.sector_deg <= 360:
            raise ValueError(f"avoidance.sector_deg must be in (0, 360], got {self.sector_deg}")
        if self.release is not None and self.release < self.r_o:
            raise ValueError(
                f"avoidance.release ({self.release}) must be >= avoidance.r_o ({self.r_o})"
            )
        if self.hold_time < 0:
            raise ValueError(f"avoidance.hold_time must be >= 0, got {self.hold_time}")
        if self.invalid not in ("ignore", "too_close"):
            raise ValueError(f"avoidance.invalid must be 'ignore' or 'too_close', got {self.invalid!r}")
        if self.turn not in ("left", "away"):
            raise ValueError(f"avoidance.turn must be 'left' or 'away', got {self.turn!r}")
        if self.style not in STYLES:
            raise ValueError(f"avoidance.style must be one of {', '.join(STYLES)}, got {self.style!r}")
        if not 0 < self.gamma <= 100:
            raise ValueError(f"avoidance.gamma must be in (0, 100] 1/s, got {self.gamma}")
        if not 0 <= self.offset <= 2.0:
            raise ValueError(f"avoidance.offset must be in [0, 2] m, got {self.offset}")
        if not 0.01 <= self.offset_time <= 60.0:
            raise ValueError(f"avoidance.offset_time must be in [0.01, 60] s, got {self.offset_time}")

    @property
    def release_distance(self) -> float:
        """The release distance [m] actually used."""
        return self.r_o if self.release is None else self.release


def _finite(obj, prefix: str, names) -> None:
    """Every named field a finite real number (or None where allowed): a NaN never reaches the law."""
    for n in names:
        v = getattr(obj, n)
        if v is None and n == "release":
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ValueError(f"{prefix}.{n} must be a number, got {v!r}")
        if not math.isfinite(float(v)):
            raise ValueError(f"{prefix}.{n} must be finite, got {float(v)}")


@dataclass(frozen=True)
class ControllerSettings:
    """Everything besides the gains that decides the law's output."""

    a: float = 0.1
    """offset of the tracked point ahead of the axle [m]"""
    sig: Literal["sign", "sat", "tanh"] = "sign"
    """switching function (the paper: sign)"""
    phi: float = 0.05
    """boundary-layer width of ``sat``/``tanh`` [units of s]"""
    control_rate: float = 10.0
    """rate of the control loop [Hz]"""
    u_max: float = U_MAX
    """linear velocity the controller will command at most [m/s]"""
    w_max: float = W_MAX
    """angular velocity the controller will command at most [rad/s]"""
    derivative_filter_tau: float = 0.0
    """low-pass time constant on de and dde; 0 = none [s]"""
    anti_windup: bool = False
    """freeze the integral while avoiding or saturated"""
    reverse: bool = True
    """Drive backwards when the law asks (the paper).  ``False``: ``u >= 0``; the LiDAR rule watches the front
    sector only, so a controller that reverses can back into an obstacle it never saw."""
    avoidance: AvoidanceSettings = field(default_factory=AvoidanceSettings)
    """the LiDAR obstacle-avoidance rule (section 3.2 of the paper) and its variants"""

    def __post_init__(self):
        if isinstance(self.avoidance, dict):
            object.__setattr__(self, "avoidance", AvoidanceSettings(**self.avoidance))
        _finite(self, "controller", ("a", "phi", "control_rate", "u_max", "w_max", "derivative_filter_tau"))
        for n in ("anti_windup", "reverse"):
            if not isinstance(getattr(self, n), (bool, np.bool_)):
                raise ValueError(f"controller.{n} must be true or false, got {getattr(self, n)!r}")
        if self.a <= 0:
            raise ValueError(f"controller.a must be > 0, got {self.a}")
        if self.sig not in ("sign", "sat", "tanh"):
            raise ValueError(f"controller.sig must be 'sign', 'sat' or 'tanh', got {self.sig!r}")
        if self.phi <= 0:
            raise ValueError(f"controller.phi must be > 0, got {self.phi}")
        if self.control_rate <= 0:
            raise ValueError(f"controller.control_rate must be > 0, got {self.control_rate}")
        if self.u_max <= 0 or self.w_max <= 0:
            raise ValueError("controller.u_max and controller.w_max must be > 0")
        if self.derivative_filter_tau < 0:
            raise ValueError("controller.derivative_filter_tau must be >= 0")

    @property
    def period(self) -> float:
        """Control period [s]."""
        return 1.0 / self.control_rate
