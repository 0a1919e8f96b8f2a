"""The sliding-mode trajectory-tracking law of the paper, deployable on its own.

This module depends on numpy only.  It holds

* :class:`Gains` and :class:`ControllerSettings` / :class:`AvoidanceSettings`,
  typed and validated records with one unit per field;
* :func:`law_update`, the law of section 3.1 (equations 3-12) and the
  obstacle-avoidance rule of section 3.2, written once against an ``ops``
  back-end (see :mod:`smc_tune.model.ops`) so that the simulator's batched and
  compiled versions run *this* code, not a copy of it;
* :func:`scan_features`, which reduces a LaserScan ``ranges`` array to what the
  avoidance rule needs;
* :class:`SMCController`, a small stateful class a ROS 2 node (or any other
  deployment) calls once per control period.

Sign and unit conventions
-------------------------
The pose ``(x, y, psi)`` is that of the axle centre [m, m, rad]; the tracked
point is ``h = (x, y) + a (cos psi, sin psi)``; the error is ``e = h_d - h``.
Angles of LiDAR beams are measured counter-clockwise from the robot's heading,
as the LDS-01 driver publishes them (``angle_min = 0``).

Discretisation (documented because the paper does not say)
----------------------------------------------------------
* ``int e dt`` is a forward rectangle sum: ``I_k = I_{k-1} + e_k dt``.
* ``de/dt`` and ``d2e/dt2`` are backward differences of the measured samples,
  ``de_k = (e_k - e_{k-1}) / dt`` and ``dde_k = (de_k - de_{k-1}) / dt``, each
  optionally passed through a first-order low-pass filter of time constant
  ``derivative_filter_tau``.  They are zero until enough samples exist (one
  for ``de``, two for ``dde``), so the first commands carry no spurious spike.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Callable, Literal

import numpy as np

from ..errors import InputError
from .ops import NP
from .params import PARAMETERS, read_parameters, reference_of

__all__ = [
    "Gains",
    "check_scan",
    "sector_returns",
    "check_frame",
    "scan_frame",
    "parameters_of",
    "gains_from_parameters",
    "settings_from_parameters",
    "load_gains",
    "surface_ratios",
    "rule_values",
    "with_rule",
    "RULE_FIELDS",
    "AvoidanceSettings",
    "ControllerSettings",
    "SMCController",
    "scan_features",
    "law_update",
    "law_memory",
    "BIG_RANGE",
]

BIG_RANGE = 1.0e3
"""Stand-in distance [m] for 'no valid return' (finite, so averages stay finite)."""

GAIN_NAMES = ("lambda_p", "lambda_i", "lambda_d", "k")
#: How many gains there are: a search's first coordinates, the columns of a gain batch.
N_GAINS = len(GAIN_NAMES)


MAX_GAIN = 1e6  #: larger gains are typing errors, and overflow the law's arithmetic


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

    def __post_init__(self):
        _finite(self, "avoidance", ("r_o", "u_avoid", "w_avoid", "sector_deg", "release", "hold_time",
                                    "settle_time", "wait_rate"))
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
        if not 0 <= self.u_avoid <= 0.22:
            raise ValueError(f"avoidance.u_avoid must be in [0, 0.22] m/s, got {self.u_avoid}")
        if not 0 < self.w_avoid <= 2.84:
            raise ValueError(f"avoidance.w_avoid must be in (0, 2.84] rad/s, got {self.w_avoid}")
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
    u_max: float = 0.22
    """linear velocity the controller will command at most [m/s]"""
    w_max: float = 2.84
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


# --------------------------------------------------------------------------
# The law, written once against an ops back-end
# --------------------------------------------------------------------------

#: Names of the law's memory (per rollout).  Vectors are split into x and y.
LAW_MEMORY = (
    "ix", "iy",            # integral of e [m s]
    "epx", "epy",          # previous error sample [m]
    "dpx", "dpy",          # previous (filtered) de [m/s]
    "ddx", "ddy",          # previous (filtered) dde [m/s^2]
    "nk",                  # samples seen so far (saturates at 2)
    "mode",                # 1 while avoiding
    "t_in",                # time spent in the current avoidance episode [s]
    "turn_dir",            # +1 left, -1 right (held over an episode)
    "sat_prev",            # 1 if the previous SMC command saturated
    "t_wait",              # > 0 while avoiding and for settle_time after [s]: the tracking is not settled
)


#: Settings of a reference that waits (the index is the simulator's value).
WAITS = ("off", "after", "during")
SETTLED_BELOW = 1e-6  #: ``t_wait`` below this [s] is settled (the decrements leave float residues)


def law_memory(shape=()) -> dict:
    """Initial memory of the law (zeros; ``turn_dir`` = +1)."""
    mem = {name: np.zeros(shape) for name in LAW_MEMORY}
    mem["turn_dir"] = np.ones(shape)
    return mem


def surface_ratios(lp, li, ld):
    """``(ki, kd) = (lambda_i / lambda_p, lambda_d / lambda_p)``, the surface's gains as the law uses them
    (eqs. 9-10 divided by lambda_p); floats, arrays or CasADi symbols alike.  The one place they are derived."""
    return li / lp, ld / lp


def law_params(gains, settings: ControllerSettings) -> SimpleNamespace:
    """The numeric parameters :func:`law_update` reads, from records.

    ``gains`` may be a :class:`Gains` or anything with the four attributes
    (arrays for a batch, CasADi symbols for the compiled kernel).
    """
    av = settings.avoidance
    lp, li, ld = gains.lambda_p, gains.lambda_i, gains.lambda_d
    ki, kd = surface_ratios(lp, li, ld)
    return SimpleNamespace(
        lp=lp, li=li, ld=ld, k=gains.k, ki=ki, kd=kd, inv_a=1.0 / settings.a,
        a=settings.a, phi=settings.phi, u_max=settings.u_max, w_max=settings.w_max,
        u_min=-settings.u_max if settings.reverse else 0.0,
        deriv_alpha=_filter_alpha(settings),
        anti_windup=float(settings.anti_windup),
        r_o=av.r_o, release=av.release_distance, hold=av.hold_time,
        u_avoid=av.u_avoid, w_avoid=av.w_avoid, turn_away=float(av.turn == "away"),
        wait=float(WAITS.index(av.wait)), settle=av.settle_time, wait_rate=av.wait_rate,
    )


#: Rule settings a study may set per result: searched ones (numbers) and a variant's (any type).
RULE_FIELDS = ("r_o", "release", "hold_time", "u_avoid", "w_avoid", "turn", "wait", "wait_rate", "settle_time",
               "enabled", "phi", "reverse")
#: Rule fields that are controller settings (the rest are avoidance settings).
_CONTROLLER_RULE_FIELDS = ("phi", "reverse")


def with_rule(settings: ControllerSettings, rule: dict | None) -> ControllerSettings:
    """``settings`` with a result's rule settings (``r_o``, ``release``, ``turn``, ..., and the controller's
    ``phi`` and ``reverse``).

    The release distance is never below R_o, as in the simulator's per-candidate
    overrides: a searched R_o beyond a fixed release moves the release with it,
    and with no release given the rule's hysteresis stays what ``settings`` says.

    >>> s = with_rule(ControllerSettings(), {"r_o": 0.3, "turn": "away"})
    >>> s.avoidance.r_o, s.avoidance.release_distance, s.avoidance.turn
    (0.3, 0.3, 'away')
    """
    if not rule:
        return settings
    unknown = [k for k in rule if k not in RULE_FIELDS]
    if unknown:
        raise ValueError(f"unknown rule setting(s) {', '.join(unknown)}; known: {', '.join(RULE_FIELDS)}")
    av = settings.avoidance
    ch = {k: v for k, v in rule.items() if k not in _CONTROLLER_RULE_FIELDS}
    r_o = ch.get("r_o", av.r_o)
    if "release" in ch:
        if ch["release"] is not None:
            ch["release"] = max(float(ch["release"]), r_o)
    elif av.release is not None:
        ch["release"] = max(av.release, r_o)
    out = replace(settings, avoidance=replace(av, **ch))
    return replace(out, **{k: rule[k] for k in _CONTROLLER_RULE_FIELDS if k in rule})


def rule_values(settings: ControllerSettings) -> dict:
    """The rule settings of ``settings`` under the names :func:`with_rule` takes (``release`` resolved)."""
    av = settings.avoidance
    return {"r_o": av.r_o, "release": av.release_distance, "hold_time": av.hold_time, "u_avoid": av.u_avoid,
            "w_avoid": av.w_avoid, "turn": av.turn, "wait": av.wait, "wait_rate": av.wait_rate,
            "settle_time": av.settle_time,
            "enabled": av.enabled, "phi": settings.phi, "reverse": settings.reverse}


def _filter_alpha(settings: ControllerSettings) -> float:
    tau, dt = settings.derivative_filter_tau, settings.period
    return 1.0 if tau == 0 else dt / (tau + dt)


def _sig(ops, s, kind: str, phi):
    if kind == "sign":
        return ops.sign(s)
    if kind == "sat":
        return ops.fmin(ops.fmax(s / phi, -1.0), 1.0)
    if kind == "tanh":
        return ops.tanh(s / phi)
    raise ValueError(f"unknown switching function {kind!r}")


def law_update(ops, P, mem: dict, e, hd_dot, cs, dt, feat, *, sig="sign",
               invalid="ignore", avoidance=True, inv_dt=None, blend=None):
    """One control period of the law.

    Parameters
    ----------
    ops : namespace
        Array back-end (:data:`smc_tune.model.ops.NP` or :func:`smc_tune.model.ops.casadi_ops`).
    P : namespace
        Numeric parameters, from :func:`law_params` (scalars, arrays or symbols).
    mem : dict
        Law memory (:data:`LAW_MEMORY`); not modified, a new dict is returned.
    e : (ex, ey)
        Position error ``h_d - h`` of the tracked point [m].
    hd_dot : (vx, vy)
        Reference velocity [m/s].
    cs : (cos psi, sin psi)
        Heading of the robot.
    dt : float
        Time since the previous sample [s] (the control period in simulation).
    inv_dt : float, optional
        ``1 / dt`` when the caller has it (the compiled kernel precomputes it).
    blend : float, optional
        Smooth switch for gradient-based tuning: the avoidance weight is
        ``1 / (1 + exp((d_near - R_o) / blend))`` and the two commands are
        blended with it (no hysteresis or hold time).  ``None``: the exact rule.
    feat : (d_near, theta_near, invalid_any)
        Scan features from :func:`scan_features` or the simulator's geometric
        query: nearest valid return in the front sector [m] (``BIG_RANGE`` when
        none), its bearing [deg], and 1 if any front beam is invalid.
    sig, invalid, avoidance : str, str, bool
        Structural settings (chosen before compiling).

    Returns
    -------
    u, w, mem_new, info
        Command [m/s, rad/s], new memory, and ``info`` with the sliding surface
        ``(sx, sy)`` and the SMC command before the avoidance switch.
    """
    ex, ey = e
    c, s_ = cs
    nk = mem["nk"]
    # (Divide when 1/dt is not given: CasADi turns x * (1/dt) into x / dt, and the
    # engines must do the same arithmetic.)
    def rate(x):
        return x * inv_dt if inv_dt is not None else x / dt

    alpha = P.deriv_alpha

    # Derivatives of the measured error: backward differences, optional filter,
    # zero until enough samples exist.
    have1 = ops.as_float(nk >= 1)
    have2 = ops.as_float(nk >= 2)
    dex = have1 * (mem["dpx"] + alpha * (rate(ex - mem["epx"]) - mem["dpx"]))
    dey = have1 * (mem["dpy"] + alpha * (rate(ey - mem["epy"]) - mem["dpy"]))
    ddex = have2 * (mem["ddx"] + alpha * (rate(dex - mem["dpx"]) - mem["ddx"]))
    ddey = have2 * (mem["ddy"] + alpha * (rate(dey - mem["dpy"]) - mem["ddy"]))

    # Avoidance decision (section 3.2) with optional hysteresis and hold time.
    mode = mem["mode"]
    if avoidance and blend is not None:
        d_near, theta_near, _ = feat
        avoiding = 0.5 * (1.0 + ops.tanh((P.r_o - d_near) / (2.0 * blend)))  # logistic
        away_dir = -ops.tanh(theta_near / 5.0)
        turn_dir = P.turn_away * away_dir + (1.0 - P.turn_away)
        t_in = mem["t_in"]
    elif avoidance:
        d_near, theta_near, inv_any = feat
        trig = d_near < P.r_o
        if invalid == "too_close":
            trig = ops.or_(trig, inv_any > 0.5)
        # Time the current episode has lasted at this sample.
        elapsed = mem["t_in"] + dt
        released = ops.and_(d_near >= P.release, elapsed >= P.hold - 1e-9)
        if invalid == "too_close":
            released = ops.and_(released, inv_any < 0.5)
        avoiding = ops.as_float(ops.or_(trig, ops.and_(mode > 0.5, ops.not_(released))))
        starting = ops.and_(avoiding > 0.5, mode < 0.5)
        # Turn away from the side of the nearest return (bearing > 0: on the left).
        away_dir = ops.where(theta_near > 0, -1.0, 1.0)
        new_dir = ops.where(P.turn_away > 0.5, away_dir, 1.0)
        turn_dir = ops.where(starting, new_dir, mem["turn_dir"])
        t_in = ops.where(avoiding > 0.5, ops.where(starting, 0.0, mem["t_in"] + dt), 0.0)
    else:
        avoiding = mode * 0.0
        turn_dir = mem["turn_dir"]
        t_in = mem["t_in"]

    # Integral of the error, optionally frozen (anti-windup).
    freeze = (P.anti_windup > 0.5) * ops.as_float(ops.or_(avoiding > 0.5, mem["sat_prev"] > 0.5))
    ix = mem["ix"] + (1.0 - freeze) * ex * dt
    iy = mem["iy"] + (1.0 - freeze) * ey * dt

    # Sliding surface (4) and the law u = J^-1 [hd_dot + li/lp e + ld/lp dde + k sig(s)].
    sx = P.lp * ex + P.li * ix + P.ld * dex
    sy = P.lp * ey + P.li * iy + P.ld * dey
    # (ki = li/lp and kd = ld/lp are precomputed by the caller.)
    vx = hd_dot[0] + P.ki * ex + P.kd * ddex + P.k * _sig(ops, sx, sig, P.phi)
    vy = hd_dot[1] + P.ki * ey + P.kd * ddey + P.k * _sig(ops, sy, sig, P.phi)
    # J^-1 = [[c, s], [-s/a, c/a]]  (det J = a)
    u_smc = c * vx + s_ * vy
    w_smc = (c * vy - s_ * vx) * P.inv_a
    sat = ops.as_float(ops.or_(ops.fabs(u_smc) > P.u_max, ops.fabs(w_smc) > P.w_max))

    if avoidance and blend is not None:
        u = avoiding * P.u_avoid + (1.0 - avoiding) * u_smc
        w = avoiding * turn_dir * P.w_avoid + (1.0 - avoiding) * w_smc
    elif avoidance:
        u = ops.where(avoiding > 0.5, P.u_avoid, u_smc)
        w = ops.where(avoiding > 0.5, turn_dir * P.w_avoid, w_smc)
    else:
        u, w = u_smc, w_smc
    u = ops.fmin(ops.fmax(u, P.u_min), P.u_max)
    w = ops.fmin(ops.fmax(w, -P.w_max), P.w_max)

    # The settle window: settle_time after each episode (one period more while avoiding, so that 0 works).
    if avoidance:
        t_wait = ops.where(avoiding > 0.5, P.settle + dt, ops.fmax(mem["t_wait"] - dt, 0.0))
    else:
        t_wait = mem["t_wait"]
    mem_new = {
        "ix": ix, "iy": iy, "epx": ex, "epy": ey, "dpx": dex, "dpy": dey,
        "ddx": ddex, "ddy": ddey, "nk": ops.where(nk < 1.5, nk + 1.0, 2.0), "mode": avoiding,
        "t_in": t_in, "turn_dir": turn_dir, "sat_prev": sat, "t_wait": t_wait,
    }
    info = {"sx": sx, "sy": sy, "u_smc": u_smc, "w_smc": w_smc}
    return u, w, mem_new, info


def settled(ops, t_wait):
    """1 where the tracking is settled (no avoidance episode within ``settle_time``), from the law's ``t_wait``."""
    return ops.as_float(t_wait < SETTLED_BELOW)


def reference_runs(ops, P, t_wait, mode):
    """1 where the reference's clock runs at full rate: always, unless the rule's ``wait`` slows it while the
    tracking is not settled (``during``), or not settled and no longer avoiding (``after``); its rate is then
    ``wait_rate``.  ``P.wait`` is the index of the setting in :data:`WAITS`."""
    on = ops.as_float(P.wait > 0.5)
    after_only = on - ops.as_float(P.wait > 1.5)
    return 1.0 - on * (1.0 - settled(ops, t_wait)) * (1.0 - after_only * mode)


def reference_rate(ops, P, runs):
    """The reference's clock rate [s per s] from :func:`reference_runs`."""
    return runs + (1.0 - runs) * P.wait_rate


# --------------------------------------------------------------------------
# LaserScan -> features
# --------------------------------------------------------------------------

def scan_features(ranges, settings: AvoidanceSettings, *, angle_min: float = 0.0,
                  angle_increment: float = math.radians(1.0), range_min: float = 0.12,
                  range_max: float = 3.5, frame=None):
    """Reduce LaserScan ``ranges`` to the features the avoidance rule reads.

    Parameters
    ----------
    ranges : array (..., n_beams)
        Ranges [m] as the driver publishes them: invalid returns are 0.0 (or
        non-finite); beam ``j`` is at ``angle_min + j * angle_increment`` rad,
        counter-clockwise from the heading.
    settings : AvoidanceSettings
        Sector width.
    angle_min, angle_increment, range_min, range_max : float
        The LaserScan message fields (LDS-01 defaults).
    frame : (x, y, yaw), optional
        The pose of the scan's frame in the frame the rule was tuned in (the simulator's sensor frame: the
        Burger's ``base_scan``) [m, m, rad].  ``None`` or zeros: the same frame, and the beams are read as they
        are.  Otherwise every valid return is moved into the tuned frame, and its range and bearing there
        decide the sector and the nearest return (validity is the sensor's own: its raw range).

    Returns
    -------
    d_near, theta_near, invalid_any : arrays (...)
        Nearest valid return in the front sector [m] (``BIG_RANGE`` if none),
        its bearing in (-180, 180] [deg] (0 if none), and 1.0 where any beam
        of the sector is invalid.
    """
    r = np.asarray(ranges, dtype=float)
    rel, rs, valid = _sector(r, settings, angle_min, angle_increment, range_min, range_max, frame)
    masked = np.where(valid, rs, BIG_RANGE)
    j = np.argmin(masked, axis=-1)
    d_near = np.take_along_axis(masked, j[..., None], axis=-1)[..., 0]
    theta = np.where(d_near < BIG_RANGE, np.take_along_axis(np.broadcast_to(rel, masked.shape), j[..., None],
                                                            axis=-1)[..., 0], 0.0)
    invalid_any = (~valid).any(axis=-1).astype(float)
    return d_near, theta, invalid_any


def _wrap_deg(ang):
    rel = (ang + 180.0) % 360.0 - 180.0
    return np.where(rel == -180.0, 180.0, rel)


def _identity(frame) -> bool:
    return frame is None or all(float(v) == 0.0 for v in frame)


def _sector(r, settings: AvoidanceSettings, angle_min, angle_increment, range_min, range_max, frame=None):
    """The front sector's bearings [deg], ranges and which of them are valid returns (in the tuned frame: see
    :func:`scan_features`)."""
    n = r.shape[-1]
    ang = angle_min + angle_increment * np.arange(n)
    half = settings.sector_deg / 2.0 + 1e-9
    if _identity(frame):
        rel = _wrap_deg(np.degrees(ang))
        in_sector = np.abs(rel) <= half
        rs = r[..., in_sector]
        return rel[in_sector], rs, np.isfinite(rs) & (rs >= range_min) & (rs <= range_max)
    fx, fy, fyaw = (float(v) for v in frame)
    valid = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    rv = np.where(valid, r, 0.0)
    px, py = fx + rv * np.cos(ang + fyaw), fy + rv * np.sin(ang + fyaw)
    rt = np.hypot(px, py)
    # A valid return is placed where it is; an invalid beam keeps its own bearing (moved by the frame's yaw).
    rel = np.where(valid, _wrap_deg(np.degrees(np.arctan2(py, px))), _wrap_deg(np.degrees(ang + fyaw)))
    in_sector = np.abs(rel) <= half
    # Beams outside the sector read as far valid returns: they neither trigger nor count as invalid.
    return np.where(in_sector, rel, 0.0), np.where(in_sector, rt, BIG_RANGE), np.where(in_sector, valid, True)


def sector_returns(ranges, settings: AvoidanceSettings, *, angle_min: float = 0.0,
                   angle_increment: float = math.radians(1.0), range_min: float = 0.12,
                   range_max: float = 3.5, frame=None) -> int:
    """How many beams of the avoidance sector returned a valid range (the fields as :func:`scan_features`'s)."""
    r = np.asarray(ranges, dtype=float)
    rel, rs, valid = _sector(r, settings, angle_min, angle_increment, range_min, range_max, frame)
    if _identity(frame):
        return int(valid.sum())
    return int((valid & (rs < BIG_RANGE)).sum())


#: The narrowest angle between two beams a scan may give [rad] (a finer one is a malformed message).
MIN_INCREMENT = 1e-4


def check_scan(n: int, *, angle_min: float = 0.0, angle_increment: float = math.radians(1.0),
               range_min: float = 0.12, range_max: float = 3.5) -> None:
    """Raise ``ValueError`` naming what is wrong with a scan's layout or limits; any beam count is fine.

    Beam ``i`` is at ``angle_min + i * angle_increment`` (the LaserScan convention): the LDS-01's 360 beams of one
    degree, the LDS-02's ``ceil(span / increment)`` and Gazebo's 360 over 0..2 pi (an increment of 2 pi / 359)
    all read as they are.  Refused: an increment that is not finite or narrower than :data:`MIN_INCREMENT`
    (0 is not "not given"), beams covering more than a full turn, a non-finite ``angle_min``, and limits
    with ``range_min`` negative or not below ``range_max``.
    """
    vals = {"angle_min": angle_min, "angle_increment": angle_increment, "range_min": range_min,
            "range_max": range_max}
    for k, v in vals.items():
        if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(float(v))):
            raise ValueError(f"scan {k} must be a finite number, got {v!r}")
    if abs(angle_increment) < MIN_INCREMENT:
        raise ValueError(f"scan angle_increment {angle_increment!r} rad is not a beam spacing "
                         f"(at least {MIN_INCREMENT:g} rad)")
    if n < 1:
        raise ValueError("the scan has no ranges")
    if (n - 2) * abs(angle_increment) > 2 * math.pi:
        raise ValueError(f"the scan's {n} beams of {angle_increment:.6g} rad cover more than a full turn")
    if not (0.0 <= range_min < range_max):
        raise ValueError(f"scan limits range_min {range_min!r} and range_max {range_max!r} make no sense "
                         f"(0 <= range_min < range_max)")


def check_frame(frame) -> tuple:
    """A scan frame's pose ``(x, y, yaw)`` as three finite floats within 1 m and any angle, or ``ValueError``."""
    try:
        vals = tuple(float(v) for v in frame)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"scan frame must be three numbers (x, y, yaw), got {frame!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"scan frame must be three finite numbers (x, y, yaw), got {frame!r}")
    if math.hypot(vals[0], vals[1]) > 1.0:
        raise ValueError(f"scan frame {vals!r} is more than 1 m from the frame the rule was tuned in: "
                         f"not a LiDAR on this robot")
    return vals


def scan_frame(mount, tuned_offset_x: float) -> tuple | None:
    """The pose of a scan frame in the tuned sensor frame, from its pose ``mount = (x, y, yaw)`` in the robot's
    base frame (``base_footprint``, e.g. from tf) and the sensor position the rule was tuned with
    (``lidar.offset_x``: the Burger's ``base_scan`` is 0.032 m behind the axle, -0.032).  ``None`` when they
    coincide (to 1e-9 m and rad): the beams are then read exactly as the simulator's."""
    x, y, yaw = check_frame(mount)
    rel = (x - float(tuned_offset_x), y, math.remainder(yaw, 2 * math.pi))
    return None if all(abs(v) <= 1e-9 for v in rel) else rel


# --------------------------------------------------------------------------
# Deployable controller
# --------------------------------------------------------------------------

Reference = Callable[[float], tuple]


class SMCController:
    """The paper's sliding-mode law with the avoidance rule, for deployment.

    Parameters
    ----------
    gains : Gains or sequence of 4 floats
        ``(lambda_p, lambda_i, lambda_d, k)``.
    settings : ControllerSettings, optional
        Defaults follow the paper.
    reference : callable, optional
        ``reference(t) -> (h_d, h_d_dot)`` with two-vectors [m], [m/s].  If
        omitted, pass ``reference=`` to every :meth:`step`.

    Examples
    --------
    Regulate the tracked point to (1, 0) from the origin:

    >>> ctrl = SMCController([1.0, 0.5, 0.0, 0.0],
    ...                      reference=lambda t: ((1.0, 0.0), (0.0, 0.0)))
    >>> u, w = ctrl.step(0.0, (0.0, 0.0, 0.0))
    >>> round(u, 3), round(w, 3)   # 0.5 * 0.9 m error, straight ahead
    (0.22, 0.0)
    """

    def __init__(self, gains, settings: ControllerSettings | None = None,
                 reference: Reference | None = None):
        if not isinstance(gains, Gains):
            gains = Gains.from_array(gains)
        self.gains = gains
        self.settings = settings or ControllerSettings()
        self.reference = reference
        self._P = law_params(gains, self.settings)
        self.reset()

    @classmethod
    def from_file(cls, path, reference: Reference | None = None) -> "SMCController":
        """Build the controller from an exported gains file (ROS 2 YAML or JSON).

        Without ``reference`` the exported one (the study's first training
        scenario) is used.
        """
        gains, settings = load_gains(path, with_settings=True)
        if reference is None:
            reference = reference_of(read_parameters(path))
        return cls(gains, settings, reference=reference)

    def reset(self) -> None:
        """Forget the integral, the derivative history and the avoidance state."""
        self._mem = law_memory(())
        self._t_prev: float | None = None
        self._t_lost = 0.0  # time the reference's clock has held (wait) [s]
        self.last = {}

    @property
    def reference_time(self) -> float | None:
        """The reference's clock at the last step [s]: the step's time less the time it held (``wait``)."""
        return None if self._t_prev is None else self._t_prev - self._t_lost

    @property
    def avoiding(self) -> bool:
        """True while the avoidance rule is in command."""
        return bool(self._mem["mode"] > 0.5)

    def step(self, t: float, pose, scan=None, reference=None, **scan_fields) -> tuple[float, float]:
        """Compute the command for one control period.

        Parameters
        ----------
        t : float
            Time [s] of the measurement.
        pose : (x, y, psi)
            Axle-centre pose [m, m, rad] (odometry).
        scan : array of ranges, optional
            LaserScan ``ranges``; ``None`` means no obstacle information.
        reference : (h_d, h_d_dot), optional
            The reference at ``t`` (else the callable given at construction, evaluated at
            :attr:`reference_time`: with the rule's ``wait`` its clock slows to ``wait_rate`` while the robot
            avoids and for ``settle_time`` after, and ``h_d_dot`` with it).
        **scan_fields
            ``angle_min``, ``angle_increment``, ``range_min``, ``range_max`` of
            the LaserScan message, when not the LDS-01's (any beam count:
            :func:`check_scan`), and ``frame``: the scan frame's pose in the frame the rule was tuned in, when
            they differ (:func:`scan_features`, :func:`scan_frame`).

        Returns
        -------
        (u, w) : floats
            Linear [m/s] and angular [rad/s] velocity command.
        """
        # A reference that waits: its clock slowed over the last period if the law was not settled.
        rate = float(reference_rate(NP, self._P, reference_runs(NP, self._P, self._mem["t_wait"], self._mem["mode"])))
        if self._t_prev is not None and rate < 1.0 and float(t) > self._t_prev:
            self._t_lost += (1.0 - rate) * (float(t) - self._t_prev)
        if reference is None:
            if self.reference is None:
                raise ValueError("no reference: pass reference= to step() or to the constructor")
            reference = self.reference(float(t) - self._t_lost if self._t_lost else t)
        hd, hd_dot = reference
        hd_dot = (hd_dot[0] * rate, hd_dot[1] * rate)
        x, y, psi = (float(v) for v in pose)
        vals = (float(t), x, y, psi, float(hd[0]), float(hd[1]), float(hd_dot[0]), float(hd_dot[1]))
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"step() needs finite time, pose and reference, got t={t}, pose={tuple(pose)}, "
                             f"reference={tuple(hd)}, {tuple(hd_dot)}")
        c, s = math.cos(psi), math.sin(psi)
        a = self.settings.a
        e = (float(hd[0]) - (x + a * c), float(hd[1]) - (y + a * s))
        dt = self.settings.period if self._t_prev is None else float(t) - self._t_prev
        if dt <= 0:
            raise ValueError(f"time must increase between steps (dt = {dt})")
        av = self.settings.avoidance
        if scan is None or not av.enabled:
            feat = (np.float64(BIG_RANGE), np.float64(0.0), np.float64(0.0))
        else:
            fields = dict(scan_fields)
            frame = fields.pop("frame", None)
            check_scan(len(scan), **fields)
            if frame is not None:
                frame = check_frame(frame)
            feat = scan_features(scan, av, **fields, frame=frame)
        u, w, mem, info = law_update(
            NP, self._P, self._mem, e, (float(hd_dot[0]), float(hd_dot[1])), (c, s), dt,
            feat, sig=self.settings.sig, invalid=av.invalid, avoidance=av.enabled,
        )
        self._mem = mem
        self._t_prev = float(t)
        self.last = {**{k: float(v) for k, v in info.items()},
                     **dict(zip(("d_near", "theta_near", "invalid_any"), (float(v) for v in feat)))}
        return float(u), float(w)

    def to_dict(self) -> dict:
        """Gains and settings as plain data."""
        return {"gains": dataclasses.asdict(self.gains), "settings": dataclasses.asdict(self.settings)}

    def __repr__(self) -> str:
        g = self.gains
        return (f"SMCController(lambda_p={g.lambda_p:g}, lambda_i={g.lambda_i:g}, "
                f"lambda_d={g.lambda_d:g}, k={g.k:g}, sig={self.settings.sig!r})")


# ---------------------------------------------------------------------------
# Settings <-> the deployment parameter file (smc_tune.model.params)
# ---------------------------------------------------------------------------

def parameters_of(gains: Gains, settings: ControllerSettings, reference=None, start=(0.0, 0.0, 0.0),
                  lidar=None, path: dict | None = None) -> dict:
    """Flat ``dotted name -> value`` of everything in :data:`~smc_tune.model.params.PARAMETERS`.

    The one mapping between the file and the records: a gain or a controller
    setting under its own name, an avoidance setting under ``avoidance.``
    (``avoidance.release`` resolved: R_o without hysteresis), the reference's
    coefficients and start under ``reference.`` (:func:`settings_from_parameters`
    reads them back), and the LiDAR the rule was tuned with under ``lidar.`` (``lidar``: a mapping or record
    with ``offset_x`` and ``range_min``; default the Burger's LDS-01), which a deployment reads to place a scan
    from another frame (:func:`scan_frame`) and to floor its returns.
    """
    av = settings.avoidance
    ref = reference if reference is not None else [[0.0] * 5, [0.0] * 5]
    lid = lidar if isinstance(lidar, dict) else (dataclasses.asdict(lidar) if lidar is not None else {})
    special = {"avoidance.release": av.release_distance, "reference.x": [float(v) for v in ref[0]],
               "reference.y": [float(v) for v in ref[1]], "reference.start": [float(v) for v in start],
               "lidar.offset_x": float(lid.get("offset_x", -0.032)),
               "lidar.range_min": float(lid.get("range_min", 0.12))}
    pth = path or {}  # (a path reference's spline; without one, the file's "no path")
    special.update({"reference.path.knots": [float(v) for v in pth.get("knots", [0.0])],
                    "reference.path.coef_x": [float(v) for v in pth.get("coef_x", [0.0])],
                    "reference.path.coef_y": [float(v) for v in pth.get("coef_y", [0.0])],
                    "reference.path.speed": float(pth.get("speed", 0.0)),
                    "reference.path.u_limit": float(pth.get("u_limit", 0.19)),
                    "reference.path.w_limit": float(pth.get("w_limit", 2.37)),
                    "reference.path.closed": bool(pth.get("closed", False))})
    out = {}
    for name, typ, _ in PARAMETERS:
        group, _, field_name = name.rpartition(".")
        if name in special:
            v = special[name]
        elif group == "avoidance":
            v = getattr(av, field_name)
        else:
            v = getattr(gains if name in GAIN_NAMES else settings, name)
        out[name] = float(v) if typ is float else (bool(v) if typ is bool else v)
    return out


def gains_from_parameters(flat: dict) -> Gains:
    """The gains of a flat parameter dictionary (as :func:`parameters_of` writes it)."""
    return Gains(*(flat[n] for n in GAIN_NAMES))


def settings_from_parameters(flat: dict) -> ControllerSettings:
    """The controller settings of a flat parameter dictionary (as :func:`parameters_of` writes it; other groups,
    such as ``reference.`` or a node's ``safety.``, are not settings and are left out)."""
    av = AvoidanceSettings(**{n.partition(".")[2]: v for n, v in flat.items() if n.startswith("avoidance.")})
    fields = {f.name for f in dataclasses.fields(ControllerSettings)} - {"avoidance"}
    return ControllerSettings(**{n: v for n, v in flat.items() if n in fields}, avoidance=av)


def load_gains(path, with_settings: bool = False):
    """Read gains (and, with ``with_settings``, the controller settings) from an exported file.

    >>> import tempfile, os
    >>> from smc_tune.model.controller import Gains, ControllerSettings, parameters_of
    >>> from smc_tune.model.params import write_ros2
    >>> p = os.path.join(tempfile.mkdtemp(), "g.yaml")
    >>> _ = write_ros2(p, parameters_of(Gains(1, 0.5, 1e-6, 0.01), ControllerSettings()))
    >>> load_gains(p)
    Gains(lambda_p=1.0, lambda_i=0.5, lambda_d=1e-06, k=0.01)
    """
    flat = read_parameters(path)
    try:
        gains = gains_from_parameters(flat)
        return (gains, settings_from_parameters(flat)) if with_settings else gains
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None
