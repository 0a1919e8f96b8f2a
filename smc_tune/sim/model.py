"""The closed loop of one control period, written once for every engine.

A rollout is described by two flat vectors:

* a **parameter vector** (gains, settings, robot and sensor numbers, the
  reference, the obstacles), laid out by :class:`Layout`;
* a **state vector** (pose, reference oscillators, the law's memory, the
  actuator, the delay line and the running metrics).

:func:`control_step` advances the state by one control period and
:func:`scan_step` computes the held LiDAR features at a scan instant.  Both
take an ``ops`` back-end, so the numpy engine evaluates them on arrays of
rollouts and the CasADi engine compiles them to C.  Structural choices
(number of obstacles, switching function, delay length, ...) are in
:class:`Structure`; everything numeric is data, so one compiled kernel
serves every scenario and every gain vector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from ..controller import BIG_RANGE, LAW_MEMORY, ControllerSettings, law_params, law_update
from ..geometry import footprint_clearance
from ..lidar import (LidarConfig, box_features, circle_features, combine_features, finish_features,
                     sector_numbers, sensor_pose)
from ..robot import RobotConfig, actuate, arc_series_terms, integrate_arc, max_turn

__all__ = ["SimConfig", "Structure", "Layout", "control_step", "scan_step", "METRICS"]

HUGE = 1.0e9  # stands in for "no limit" (finite: keeps the compiled code branch-free)
FAR = 1.0e4  # where padding obstacles live [m]


@dataclass(frozen=True)
class SimConfig:
    """Robot, sensor and controller settings of a simulation (everything but gains and scenario)."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    controller: ControllerSettings = field(default_factory=ControllerSettings)

    def __post_init__(self):
        for name, cls in (("robot", RobotConfig), ("lidar", LidarConfig), ("controller", ControllerSettings)):
            v = getattr(self, name)
            if isinstance(v, dict):
                object.__setattr__(self, name, cls(**v))
        ratio = self.controller.control_rate / self.lidar.scan_rate
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"controller.control_rate ({self.controller.control_rate} Hz) must be a whole "
                f"multiple of lidar.scan_rate ({self.lidar.scan_rate} Hz)")

    @property
    def steps_per_scan(self) -> int:
        return int(round(self.controller.control_rate / self.lidar.scan_rate))

    @property
    def dt(self) -> float:
        return self.controller.period


@dataclass(frozen=True)
class Structure:
    """What must be fixed before compiling a kernel."""

    n_box: int
    n_circle: int
    sig: str
    invalid: str
    avoidance: bool
    quantize: bool
    delay: int
    footprint: str
    steps_per_scan: int
    arc_terms: int
    """Taylor terms of the arc functions (0: libm sin/cos), from the largest turn per period."""
    lag: bool = False
    """First-order actuator lag on (robot.lag_tau > 0)."""
    blend: float = 0.0
    """> 0: the smooth avoidance blend of :func:`~smc_tune.controller.law_update` (gradients only)."""

    @classmethod
    def of(cls, cfg: SimConfig, n_box: int, n_circle: int) -> "Structure":
        cs = cfg.controller
        return cls(n_box=n_box, n_circle=n_circle, sig=cs.sig, invalid=cs.avoidance.invalid,
                   avoidance=cs.avoidance.enabled, quantize=cfg.robot.quantize,
                   delay=int(cfg.robot.delay_steps), footprint=cfg.robot.footprint,
                   steps_per_scan=cfg.steps_per_scan,
                   arc_terms=arc_series_terms(max_turn(cfg.robot, cfg.dt)),
                   lag=cfg.robot.lag_tau > 0)


LAW_PARAMS = ("lp", "li", "ld", "k", "ki", "kd", "inv_a", "a", "phi", "u_max", "w_max", "deriv_alpha", "anti_windup",
              "r_o", "release", "hold", "u_avoid", "w_avoid", "turn_away")
ROBOT_PARAMS = ("ru_max", "rw_max", "wheel_max", "track", "half_track", "inv_track", "lag_alpha")
MISC_PARAMS = ("dt", "inv_dt", "t_end", "t_stop", "settle", "settle_from", "fp_radius", "fp_hl", "fp_hw", "fp_off",
               "fp_rb", "lidar_off",
               "l_inc", "l_half", "l_rmin", "l_rmax", "l_nsector")
# Reference per axis: p0 + v t + A cos(w t + f); the oscillator's one-step rotation (rc, rs).
REF_PARAMS = tuple(f"{n}_{ax}" for ax in "xy" for n in ("p0", "v", "A", "Aw", "rc", "rs"))
BOX_FIELDS = ("cx", "cy", "hx", "hy", "c", "s", "rb")  # rb: radius of the bounding circle

#: Settings a search may vary per candidate (name in studies -> parameter name).
TUNABLE = {
    "r_o": "r_o",            # trigger distance [m]
    "release": "release",    # hysteresis release distance [m]
    "hold_time": "hold",     # minimum avoidance episode [s]
    "u_avoid": "u_avoid",    # [m/s]
    "w_avoid": "w_avoid",    # [rad/s]
    "phi": "phi",            # boundary layer of sat/tanh
}
CIRCLE_FIELDS = ("cx", "cy", "r")

#: Metrics accumulated in the state, in order.
METRIC_STATE = ("ise_x", "ise_y", "iae", "itae", "emax", "ss_sq", "ss_t", "effort", "tv_u", "tv_w",
                "up", "wp", "t_avoid", "n_avoid", "clear_min", "collided", "t_col", "x_col", "y_col",
                "diverged", "t_div")
OSC_STATE = tuple(f"{n}_{ax}" for ax in "xy" for n in ("C", "S"))

#: Metrics reported per rollout (see :mod:`smc_tune.sim.metrics`).
METRICS = ("ise", "ise_x", "ise_y", "iae", "itae", "max_error", "ss_rms", "effort", "tv_u", "tv_w",
           "chattering", "collided", "collision_time", "collision_x", "collision_y", "min_clearance",
           "time_avoiding", "n_avoid", "diverged", "divergence_time")


class Layout:
    """Names and positions of the parameter and state vectors for a :class:`Structure`."""

    def __init__(self, S: Structure):
        self.S = S
        p = list(LAW_PARAMS) + list(ROBOT_PARAMS) + list(MISC_PARAMS) + list(REF_PARAMS)
        for i in range(S.n_box):
            p += [f"box{i}_{f}" for f in BOX_FIELDS]
        for i in range(S.n_circle):
            p += [f"circ{i}_{f}" for f in CIRCLE_FIELDS]
        self.params = tuple(p)
        st = ["x", "y", "c", "s", "k"] + list(OSC_STATE) + list(LAW_MEMORY) + ["ul", "wl"]
        for i in range(S.delay):
            st += [f"qu{i}", f"qw{i}"]
        st += list(METRIC_STATE)
        # Per obstacle slot: 1 if the bounding circles are within CLEARANCE_CAP
        # at the current pose (the compiled engine computes the exact clearance then).
        st += [f"near{j}" for j in range(S.n_box + S.n_circle)]
        self.state = tuple(st)
        self.pi = {n: i for i, n in enumerate(self.params)}
        self.si = {n: i for i, n in enumerate(self.state)}

    @property
    def n_params(self) -> int:
        return len(self.params)

    @property
    def n_state(self) -> int:
        return len(self.state)

    # -- building numbers -----------------------------------------------------
    def param_matrix(self, gains: np.ndarray, cfg: SimConfig, scenarios: list,
                     overrides: dict | None = None) -> np.ndarray:
        """Parameters of the rollouts ``gains x scenarios``, shape (n_params, B*M).

        Column ``b*M + m`` holds gains ``b`` on scenario ``m``.  ``overrides``
        maps names of :data:`TUNABLE` settings to arrays of B values (one per
        gain row), for searches over the avoidance rule beside the gains.
        """
        gains = np.atleast_2d(np.asarray(gains, dtype=float))
        B, M = gains.shape[0], len(scenarios)
        cols = np.empty((self.n_params, B * M))
        base = self._scenario_columns(cfg, scenarios)  # (n_params, M)
        cols[:] = np.tile(base, (1, B))
        for j, name in enumerate(("lp", "li", "ld", "k")):
            cols[self.pi[name]] = np.repeat(gains[:, j], M)
        cols[self.pi["ki"]] = cols[self.pi["li"]] / cols[self.pi["lp"]]
        cols[self.pi["kd"]] = cols[self.pi["ld"]] / cols[self.pi["lp"]]
        for name, values in (overrides or {}).items():
            if name not in TUNABLE:
                raise ValueError(f"unknown tunable setting {name!r}; known: {', '.join(TUNABLE)}")
            v = np.broadcast_to(np.asarray(values, dtype=float), (B,))
            cols[self.pi[TUNABLE[name]]] = np.repeat(v, M)
        if overrides and ("r_o" in overrides or "release" in overrides):
            # The release distance is never below R_o (None in the settings means R_o).
            ro, rel = cols[self.pi["r_o"]], cols[self.pi["release"]]
            if "release" not in overrides and cfg.controller.avoidance.release is None:
                rel = ro
            cols[self.pi["release"]] = np.maximum(rel, ro)
        return cols

    def _scenario_columns(self, cfg: SimConfig, scenarios: list) -> np.ndarray:
        cs, rb, ld = cfg.controller, cfg.robot, cfg.lidar
        av = cs.avoidance
        dt = cfg.dt
        L = sector_numbers(ld, min(av.sector_deg, 360.0))
        # The law's parameters as the deployable controller computes them (gains
        # are filled in per row by param_matrix).
        unit = SimpleNamespace(lambda_p=1.0, lambda_i=1.0, lambda_d=0.0, k=0.0)
        common = dict(
            **vars(law_params(unit, cs)),
            ru_max=min(rb.u_max, HUGE), rw_max=min(rb.w_max, HUGE),
            wheel_max=HUGE if rb.wheel_max is None else rb.wheel_max, track=rb.track,
            half_track=rb.track / 2, inv_track=1.0 / rb.track,
            lag_alpha=rb.lag_alpha(dt), dt=dt, inv_dt=1.0 / dt, fp_radius=rb.radius, fp_hl=rb.length / 2,
            fp_hw=rb.width / 2, fp_off=rb.rect_offset, fp_rb=math.hypot(rb.length / 2, rb.width / 2),
            lidar_off=ld.offset_x, l_inc=L.inc,
            l_half=L.half, l_rmin=L.rmin, l_rmax=L.rmax, l_nsector=L.n_sector,
        )
        out = np.zeros((self.n_params, len(scenarios)))
        for m, sc in enumerate(scenarios):
            # Samples at t < t_stop count (t = k dt: the duration's last sample is excluded).
            vals = dict(common, t_end=sc.duration, t_stop=sc.duration - 0.5 * dt, settle=sc.settle_time,
                        settle_from=sc.settle_time - 1e-9)
            C = sc.ref_coefficients
            for ax, row in zip("xy", C):
                p0, v, A, w, _ = row
                vals.update({f"p0_{ax}": p0, f"v_{ax}": v, f"A_{ax}": A, f"Aw_{ax}": A * w,
                             f"rc_{ax}": math.cos(w * dt), f"rs_{ax}": math.sin(w * dt)})
            boxes = [o for o in sc.obstacle_list() if o.kind == "box"]
            circles = [o for o in sc.obstacle_list() if o.kind == "circle"]
            if len(boxes) > self.S.n_box or len(circles) > self.S.n_circle:
                raise ValueError("structure has too few obstacle slots for scenario " + sc.name)
            for i in range(self.S.n_box):
                if i < len(boxes):
                    b = boxes[i]
                    v6 = (b.center[0], b.center[1], b.size[0] / 2, b.size[1] / 2,
                          math.cos(b.yaw), math.sin(b.yaw), math.hypot(b.size[0] / 2, b.size[1] / 2))
                else:
                    v6 = (FAR + 10.0 * i, FAR, 0.01, 0.01, 1.0, 0.0, math.hypot(0.01, 0.01))
                vals.update({f"box{i}_{f}": v for f, v in zip(BOX_FIELDS, v6)})
            for i in range(self.S.n_circle):
                if i < len(circles):
                    ci = circles[i]
                    v3 = (ci.center[0], ci.center[1], ci.radius)
                else:
                    v3 = (-FAR - 10.0 * i, FAR, 0.01)
                vals.update({f"circ{i}_{f}": v for f, v in zip(CIRCLE_FIELDS, v3)})
            out[:, m] = [vals[n] for n in self.params]
        return out

    def initial_state(self, scenarios: list, B: int) -> np.ndarray:
        """Initial states of the rollouts ``B gains x scenarios``, shape (n_state, B*M)."""
        M = len(scenarios)
        z = np.zeros((self.n_state, M))
        si = self.si
        for m, sc in enumerate(scenarios):
            z[si["x"], m] = sc.start.x
            z[si["y"], m] = sc.start.y
            z[si["c"], m] = math.cos(sc.start.psi)
            z[si["s"], m] = math.sin(sc.start.psi)
            for ax, row in zip("xy", sc.ref_coefficients):
                f = row[4]
                z[si[f"C_{ax}"], m], z[si[f"S_{ax}"], m] = math.cos(f), math.sin(f)
        z[si["turn_dir"]] = 1.0
        z[si["clear_min"]] = BIG_RANGE
        for j in range(self.S.n_box + self.S.n_circle):
            z[si[f"near{j}"]] = 1.0
        return np.tile(z, (1, B))

    # -- views ------------------------------------------------------------------
    def unpack_params(self, p) -> SimpleNamespace:
        """Namespace view of a parameter vector (numpy rows or CasADi entries)."""
        P = SimpleNamespace(**{n: p[i] for i, n in enumerate(self.params)})
        P.boxes = [SimpleNamespace(**{f: getattr(P, f"box{i}_{f}") for f in BOX_FIELDS})
                   for i in range(self.S.n_box)]
        P.circles = [SimpleNamespace(**{f: getattr(P, f"circ{i}_{f}") for f in CIRCLE_FIELDS})
                     for i in range(self.S.n_circle)]
        P.footprint = SimpleNamespace(radius=P.fp_radius, hl=P.fp_hl, hw=P.fp_hw, off=P.fp_off)
        P.robot = SimpleNamespace(u_max=P.ru_max, w_max=P.rw_max, wheel_max=P.wheel_max, track=P.track,
                                  half_track=P.half_track, inv_track=P.inv_track)
        P.L = SimpleNamespace(inc=P.l_inc, half=P.l_half, rmin=P.l_rmin, rmax=P.l_rmax,
                              n_sector=P.l_nsector)
        return P

    def unpack_state(self, z) -> dict:
        return {n: z[i] for i, n in enumerate(self.state)}

    def pack_state(self, st: dict) -> list:
        return [st[n] for n in self.state]


CLEARANCE_CAP = 0.15
"""Clearances are reported up to this distance [m]; farther counts as 'far'.

Below it the value is exact; the compiled engine skips the exact computation
for obstacles whose bounding circles are farther apart than this."""


def obstacle_slots(S: Structure):
    """``(kind, index)`` of every obstacle slot, boxes first."""
    return [("box", i) for i in range(S.n_box)] + [("circle", i) for i in range(S.n_circle)]


def _obstacle(P, kind, i):
    return P.boxes[i] if kind == "box" else P.circles[i]


def _obstacle_radius(ops, ob, kind):
    return ob.rb if kind == "box" else ob.r


def obstacle_features(ops, P, st, kind, i):
    """Exact LiDAR features ``(d, theta, blind, count)`` of one obstacle slot."""
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    ob = _obstacle(P, kind, i)
    fn = box_features if kind == "box" else circle_features
    return fn(ops, sx, sy, st["c"], st["s"], ob, P.L)


def obstacle_seen(ops, P, st, kind, i):
    """False only if no point of the obstacle is within the release distance of the sensor.

    Then every beam that hits it reads farther than ``max(R_o, release)`` and
    the obstacle cannot change a decision of the ('ignore') rule.
    """
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    ob = _obstacle(P, kind, i)
    dx, dy = sx - ob.cx, sy - ob.cy
    reach = ops.fmax(P.r_o, P.release) + _obstacle_radius(ops, ob, kind) + 1e-6
    return dx * dx + dy * dy <= reach * reach


FAR_FEATURES = (BIG_RANGE, 0.0, 0.0, 0.0)


def scan_step(ops, P, st, S: Structure, per_obstacle=None):
    """Scan features at the current pose, by the exact geometric query.

    ``per_obstacle`` may hold precomputed features of each slot (the compiled
    engine passes features computed under a switch).
    """
    if not S.avoidance:
        zero = st["x"] * 0.0
        return (zero + BIG_RANGE, zero, zero)
    acc = None
    for j, (kind, i) in enumerate(obstacle_slots(S)):
        f = per_obstacle[j] if per_obstacle is not None else obstacle_features(ops, P, st, kind, i)
        acc = combine_features(ops, acc, f)
    return finish_features(ops, acc, P.L, st["x"])


def robot_circle(ops, P, st, S: Structure):
    """Centre and radius of the smallest circle about the footprint's centre that holds it."""
    if S.footprint == "circle":
        return st["x"], st["y"], P.fp_radius
    return st["x"] + P.fp_off * st["c"], st["y"] + P.fp_off * st["s"], P.fp_rb


def obstacle_clearance(ops, P, st, kind, i, S: Structure):
    """Exact clearance [m] between the footprint and one obstacle slot."""
    return footprint_clearance(ops, P.footprint, st["x"], st["y"], st["c"], st["s"],
                               _obstacle(P, kind, i), kind, S.footprint)


def may_be_near(ops, P, st, kind, i, S: Structure):
    """False only if the bounding circles show a clearance of at least CLEARANCE_CAP (no sqrt)."""
    ob = _obstacle(P, kind, i)
    cx, cy, r = robot_circle(ops, P, st, S)
    dx, dy = cx - ob.cx, cy - ob.cy
    reach = CLEARANCE_CAP + r + _obstacle_radius(ops, ob, kind)
    return dx * dx + dy * dy < reach * reach


def control_step(ops, P, st: dict, feat, S: Structure, trace: dict | None = None,
                 clearances=None) -> dict:
    """Advance one rollout (or an array of them) by one control period.

    ``clearances`` (one per obstacle slot, at the current pose) may be given
    by the caller; otherwise they are computed exactly here.
    """
    if clearances is None:
        clearances = [obstacle_clearance(ops, P, st, kind, i, S) for kind, i in obstacle_slots(S)]
    new, _ = core_step(ops, P, st, feat, S, trace, clearances)
    return new


def record_clearance(ops, new: dict, aux, clearances, trace=None) -> dict:
    """Fold this step's clearances into the collision metrics."""
    act, t, x, y = aux
    if not clearances:
        if trace is not None:
            trace.setdefault("clearance", []).append(x * 0.0 + BIG_RANGE)
        return new
    clr = clearances[0]
    for d in clearances[1:]:
        clr = ops.fmin(clr, d)
    new = dict(new)
    new["clear_min"] = ops.fmin(new["clear_min"], ops.where(act > 0.5, clr, BIG_RANGE))
    hit = act * ops.as_float(clr < 0.0)
    first = hit * (1.0 - new["collided"])
    new["t_col"] = new["t_col"] + first * t
    new["x_col"] = new["x_col"] + first * x
    new["y_col"] = new["y_col"] + first * y
    new["collided"] = ops.fmax(new["collided"], hit)
    if trace is not None:
        trace.setdefault("clearance", []).append(clr)
    return new


def core_step(ops, P, st: dict, feat, S: Structure, trace: dict | None = None, clearances=()):
    """One control period, given the clearances of each obstacle slot at the current pose.

    Returns the new state (with the ``near`` flags of the new pose) and
    ``aux = (active, t, x, y)`` of the sample.
    """
    x, y, c, s = st["x"], st["y"], st["c"], st["s"]
    dt = P.dt
    t = st["k"] * dt
    # Reference from the rotating oscillator (C, S) = (cos, sin)(w t + f).
    hd, vd = [], []
    for ax in "xy":
        C, S_ = st[f"C_{ax}"], st[f"S_{ax}"]
        hd.append(getattr(P, f"p0_{ax}") + getattr(P, f"v_{ax}") * t + getattr(P, f"A_{ax}") * C)
        vd.append(getattr(P, f"v_{ax}") - getattr(P, f"Aw_{ax}") * S_)
    hx, hy = x + P.a * c, y + P.a * s
    ex, ey = hd[0] - hx, hd[1] - hy

    mem = {n: st[n] for n in LAW_MEMORY}
    u_cmd, w_cmd, mem_new, info = law_update(
        ops, P, mem, (ex, ey), (vd[0], vd[1]), (c, s), dt, feat,
        sig=S.sig, invalid=S.invalid, avoidance=S.avoidance, inv_dt=P.inv_dt,
        blend=S.blend if S.blend > 0 else None)

    new = dict(st)
    # Command delay: a shift register of whole periods.
    if S.delay > 0:
        u_app, w_app = st["qu0"], st["qw0"]
        for i in range(S.delay - 1):
            new[f"qu{i}"], new[f"qw{i}"] = st[f"qu{i + 1}"], st[f"qw{i + 1}"]
        new[f"qu{S.delay - 1}"], new[f"qw{S.delay - 1}"] = u_cmd, w_cmd
    else:
        u_app, w_app = u_cmd, w_cmd
    u_a, w_a = actuate(ops, P.robot, u_app, w_app, quantize=S.quantize)
    if S.lag:
        ul = st["ul"] + P.lag_alpha * (u_a - st["ul"])
        wl = st["wl"] + P.lag_alpha * (w_a - st["wl"])
    else:
        ul, wl = u_a, w_a
    xn, yn, cn, sn = integrate_arc(ops, x, y, c, s, ul, wl, dt, terms=S.arc_terms)

    # Divergence: the first non-finite pose, velocity or integral is flagged with
    # its time (the metrics of such a rollout are made finite when they are read).
    act = ops.as_float(t < P.t_stop)
    new.update({"x": xn, "y": yn, "c": cn, "s": sn, "ul": ul, "wl": wl})
    new.update(mem_new)
    bad = act * (1.0 - ops.as_float(ops.isfinite(xn + yn + cn + sn + ul + wl + mem_new["ix"] + mem_new["iy"])))
    new["t_div"] = st["t_div"] + bad * (1.0 - st["diverged"]) * t
    new["diverged"] = ops.fmax(st["diverged"], bad)

    # Metrics of the sample at t (the command then acts over [t, t + dt)).
    e2 = ex * ex + ey * ey
    en = ops.sqrt(e2)
    wdt = act * dt  # weight of this sample in the time integrals
    new["ise_x"] = st["ise_x"] + wdt * (ex * ex)
    new["ise_y"] = st["ise_y"] + wdt * (ey * ey)
    new["iae"] = st["iae"] + wdt * en
    new["itae"] = st["itae"] + wdt * (t * en)
    new["emax"] = ops.fmax(st["emax"], act * en)
    sdt = wdt * ops.as_float(t >= P.settle_from)
    new["ss_sq"] = st["ss_sq"] + sdt * e2
    new["ss_t"] = st["ss_t"] + sdt
    new["effort"] = st["effort"] + wdt * (ul * ul + wl * wl)
    started = act * ops.as_float(st["k"] > 0.5)
    new["tv_u"] = st["tv_u"] + started * ops.fabs(ul - st["up"])
    new["tv_w"] = st["tv_w"] + started * ops.fabs(wl - st["wp"])
    new["up"], new["wp"] = ul, wl
    avoiding = mem_new["mode"]
    new["t_avoid"] = st["t_avoid"] + wdt * avoiding
    new["n_avoid"] = st["n_avoid"] + act * avoiding * (1.0 - st["mode"])

    # Oscillators advance by one period.
    for ax in "xy":
        Cq, Sq = st[f"C_{ax}"], st[f"S_{ax}"]
        rc, rs = getattr(P, f"rc_{ax}"), getattr(P, f"rs_{ax}")
        new[f"C_{ax}"] = Cq * rc - Sq * rs
        new[f"S_{ax}"] = Sq * rc + Cq * rs
    new["k"] = st["k"] + 1.0

    if trace is not None:
        for key, val in (("t", t), ("x", x), ("y", y), ("c", c), ("s", s), ("hx", hx), ("hy", hy),
                         ("hdx", hd[0]), ("hdy", hd[1]), ("ex", ex), ("ey", ey), ("u", ul),
                         ("w", wl), ("u_cmd", u_cmd), ("w_cmd", w_cmd), ("mode", avoiding),
                         ("sx", info["sx"]), ("sy", info["sy"]), ("d_near", feat[0])):
            trace.setdefault(key, []).append(val)
    aux = (act, t, x, y)
    new = record_clearance(ops, new, aux, list(clearances), trace)
    for j, (kind, i) in enumerate(obstacle_slots(S)):
        new[f"near{j}"] = ops.as_float(may_be_near(ops, P, new, kind, i, S))
    return new, aux
