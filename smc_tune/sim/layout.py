"""What a rollout is, as data: the configuration, the kernel's structure and the two flat vectors.

A rollout is described by two flat vectors, laid out by :class:`Layout`:

* a **parameter vector** (gains, controller settings, the plant of
  :class:`~smc_tune.model.plant.PlantConfig`, robot and sensor numbers, the
  reference, the obstacles);
* a **state vector** (true pose, odometry pose, reference oscillators, the
  law's memory, the wheels, the message queues of ``cmd_vel``, odometry and
  scans, the scan under construction and the running metrics).

Every numeric setting is data, so one compiled kernel serves every scenario,
every gain vector and every plant variation; :class:`Structure` holds what must
be fixed before compiling (obstacle slots, switching function, which realism
features exist at all, queue capacities).  The step itself is :mod:`.step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np

from ..model import rng
from ..model.lidar import LidarConfig, sector_beams, snapshot_windows
from ..model.plant import PlantConfig
from ..model.robot import RobotConfig, arc_series_terms, max_turn
from ..model.scenario import scenario_key
from ..runtime import pathref
from ..runtime.law import LAW_MEMORY, law_params, surface_ratios
from ..runtime.ops import NP
from ..runtime.records import BIG_RANGE, ControllerSettings

__all__ = ["SimConfig", "Structure", "Layout", "METRICS", "check_timing"]


HUGE = 1.0e9  # stands in for "no limit" (finite: keeps the compiled code branch-free)
FAR = 1.0e4  # where padding obstacles live [m]
NEVER = -1.0e9  # arrival time of the messages a queue starts with [s]
EPS_T = 1e-9  # time tolerance of event comparisons [s]
REJOIN_RADIUS = 0.05  # back on the path: the tracked point within this of the reference [m]
W_RESOLUTION = 0.01  # w's sign switches count commands of at least this [rad/s]: the firmware's 0.01 steps
DETOUR_FAR = 0.35  # a detour that takes the tracked point farther than this from the path is a wide one [m]
#: The largest Newton step of the contour's path parameter per control period: [s] on a closed form, [m] on a path.
CONTOUR_STEP = (2.0, 0.2)
CONTOUR_NEWTON = 2  # Newton steps of the contour's path parameter per control period


#: The most physics steps one rollout may take (an hour at 555 Hz): beyond it a simulation is a mistake in the
#: rate or the duration, not a run that should take hours.
MAX_STEPS = 2_000_000


@dataclass(frozen=True)
class SimConfig:
    """Robot, sensor, controller and plant settings of a simulation (everything but gains and scenario)."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    plant: PlantConfig = field(default_factory=PlantConfig)

    def __post_init__(self):
        for name, cls in (("robot", RobotConfig), ("lidar", LidarConfig), ("controller", ControllerSettings),
                          ("plant", PlantConfig)):
            v = getattr(self, name)
            if isinstance(v, dict):
                object.__setattr__(self, name, cls(**v))
        check_timing(self.controller, self.plant, self.lidar)

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self.controller.period

    @property
    def physics_rate(self) -> float:
        """[Hz]"""
        return self.plant.physics_hz(self.controller.control_rate)

    @property
    def physics_dt(self) -> float:
        """[s]"""
        return 1.0 / self.physics_rate

    @property
    def steps_per_control(self) -> int:
        """Physics steps per control period."""
        return _whole(self.physics_rate / self.controller.control_rate)

    def with_plant(self, plant: PlantConfig) -> "SimConfig":
        """The same configuration on another plant."""
        return replace(self, plant=plant)


def _whole(ratio: float) -> int:
    return int(round(ratio))


def _is_whole(ratio: float) -> bool:
    return abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1


def check_timing(cs: ControllerSettings, pl: PlantConfig, lid: LidarConfig) -> None:
    """Rates that must divide each other on the physics grid (raises ``ValueError``)."""
    f = pl.physics_hz(cs.control_rate)
    if not _is_whole(f / cs.control_rate):
        raise ValueError(f"plant.physics_rate ({f} Hz) must be a whole multiple of controller.control_rate "
                         f"({cs.control_rate} Hz)")
    if not _is_whole(f / pl.scan_rate):
        what = "plant.physics_rate" if pl.physics_rate is not None else "controller.control_rate"
        raise ValueError(f"{what} ({f} Hz) must be a whole multiple of plant.scan_rate ({pl.scan_rate} Hz)")
    if pl.odom_rate is not None and not _is_whole(f / pl.odom_rate):
        raise ValueError(f"plant.physics_rate ({f} Hz) must be a whole multiple of plant.odom_rate "
                         f"({pl.odom_rate} Hz)")
    if pl.control_jitter >= 1.0 / f:
        raise ValueError(f"plant.control_jitter ({pl.control_jitter} s) must be below one physics step "
                         f"({1.0 / f:g} s); raise plant.physics_rate")
    if pl.scan_rolling:
        if pl.scan_steps(f)[0] < 4:
            raise ValueError(f"scan_rolling needs at least 4 physics steps per rotation: raise plant.physics_rate "
                             f"(now {f} Hz) to at least {4 * pl.scan_rate} Hz")
        width = lid.n_beams / pl.scan_steps(f)[0] * lid.angle_increment_deg
        sector = cs.avoidance.sector_deg
        if sector < 360.0 and sector > 360.0 - 2.0 * width:
            raise ValueError(f"with scan_rolling, avoidance.sector_deg must be 360 or at most "
                             f"{360.0 - 2.0 * width:g} deg (the beams of one physics step span {width:g} deg)")


def _pow2(n: int) -> int:
    q = 1
    while q < n:
        q *= 2
    return q


@dataclass(frozen=True)
class Structure:
    """What must be fixed before compiling a kernel."""

    n_box: int
    n_circle: int
    sig: str
    invalid: str
    avoidance: bool
    footprint: str
    arc_terms: int
    """Taylor terms of the arc functions (0: libm sin/cos), from the largest turn per physics step."""
    quantize: bool = False
    lag: bool = False  #: a wheel lag exists
    rolling: bool = False  #: the scan is taken beam by beam over a rotation
    raycast: bool = False  #: beams are cast one by one (range noise needs it)
    beam_slots: int = 0  #: beams cast per window evaluation (raycast)
    beam_inc: float = 1.0  #: beam increment [deg]
    windows: tuple = ()  #: snapshot windows ((lo, hi), ...) [deg]
    odometry: bool = False  #: odometry can differ from the true pose
    jitter: bool = False
    slip_random: bool = False
    drop: bool = False
    lat_jitter: bool = False  #: per-message latency jitter (cmd_vel, scans) exists
    wait: bool = False  #: a reference that waits can occur (else its clock is the time itself)
    q_cmd: int = 1  #: capacity of the cmd_vel queue
    q_odom: int = 1
    q_scan: int = 1
    blend: float = 0.0
    """> 0: the smooth avoidance blend of :func:`~smc_tune.runtime.law.law_update` (gradients only)."""
    path: int = 0  #: spline segment slots of path references (0: every reference is a closed form)

    @classmethod
    def of(cls, cfg: SimConfig, n_box: int, n_circle: int, plants=None, lidar: str = "auto",
           waiting: bool = False, path: int = 0) -> "Structure":
        """The structure that covers ``cfg`` with every plant of ``plants`` (default: ``cfg.plant``).

        ``lidar``: ``raycast`` casts every beam of the sector one by one (range
        noise needs it: ``auto`` takes it then), ``geometric`` uses the exact
        geometric query of :mod:`smc_tune.model.lidar`.  ``waiting``: a search may set a reference that waits
        per candidate (the configuration's ``avoidance.wait`` counts too).
        """
        cs, lid = cfg.controller, cfg.lidar
        plants = list(plants) if plants else [cfg.plant]
        for p in plants:
            check_timing(cs, p, lid)
        rolling = {p.scan_rolling for p in plants}
        if len(rolling) > 1:
            raise ValueError("plants of one batch must all or none have scan_rolling")
        rolling = rolling.pop()
        if lidar not in ("auto", "geometric", "raycast"):
            raise ValueError(f"lidar must be 'auto', 'geometric' or 'raycast', got {lidar!r}")
        raycast = any(p.noise_sigma > 0 for p in plants)
        if lidar == "geometric" and raycast:
            raise ValueError("range noise needs the beams cast one by one: lidar='raycast' (or 'auto')")
        raycast = raycast or lidar == "raycast"
        sector = min(cs.avoidance.sector_deg, 360.0)
        windows = () if rolling else tuple(snapshot_windows(lid, sector))
        if raycast:
            if rolling:
                slots = max(math.ceil(lid.n_beams * p.scan_rate / p.physics_hz(cs.control_rate) - 1e-9)
                            for p in plants)
            else:
                slots = max(_window_beams(lid, w) for w in windows)
        else:
            slots = 0
        T = cs.period

        def in_flight(lat, period):  # messages sent but not yet arrived, at most
            return max(0, math.ceil(lat / period - 1e-9))

        q_cmd = _pow2(max(in_flight(p.cmd_latency + p.cmd_latency_jitter + p.control_jitter, T) for p in plants) + 1)
        q_odom = _pow2(max(in_flight(p.odom_latency, 1.0 / (p.odom_rate or p.physics_hz(cs.control_rate)))
                           for p in plants) + 1)
        q_scan = _pow2(max(in_flight(p.scan_latency + p.scan_latency_jitter, 1.0 / p.scan_rate) for p in plants) + 1)
        return cls(n_box=n_box, n_circle=n_circle, sig=cs.sig, invalid=cs.avoidance.invalid,
                   avoidance=cs.avoidance.enabled, footprint=cfg.robot.footprint,
                   arc_terms=arc_series_terms(max(_max_turn(cfg, p) for p in plants)),
                   quantize=any(p.quantize for p in plants), lag=any(p.lag_tau > 0 for p in plants),
                   rolling=rolling, raycast=raycast, beam_slots=slots, beam_inc=lid.angle_increment_deg,
                   windows=windows,
                   odometry=any(p.odometry_differs for p in plants),
                   jitter=any(p.control_jitter > 0 for p in plants),
                   slip_random=any(p.slip_sigma > 0 for p in plants),
                   drop=any(p.scan_drop > 0 for p in plants),
                   lat_jitter=any(p.cmd_latency_jitter > 0 or p.scan_latency_jitter > 0 for p in plants),
                   wait=bool(waiting) or (cs.avoidance.enabled and cs.avoidance.wait != "off"),
                   q_cmd=q_cmd, q_odom=q_odom, q_scan=q_scan, path=int(path))


def _max_turn(cfg: SimConfig, p: PlantConfig) -> float:
    """An upper bound of |w| dt over one physics step of the true motion [rad]."""
    wheel = HUGE if p.wheel_max is None else p.wheel_max
    w_enc = max_turn(min(p.w_max, HUGE), wheel, cfg.robot.track, 1.0)
    # Scale errors and slip (|slip| < 0.5, random slip bounded) can only add this much.
    grow = max(p.wheel_scale_left, p.wheel_scale_right) * (1.5 + rng.NORMAL_BOUND * p.slip_sigma) / p.track_scale
    return w_enc * grow / p.physics_hz(cfg.controller.control_rate)


def _window_beams(lid: LidarConfig, w) -> int:
    inc = lid.angle_increment_deg
    return math.floor(w[1] / inc + 1e-9) - math.ceil(w[0] / inc - 1e-9) + 1


LAW_PARAMS = ("lp", "li", "ld", "k", "ki", "kd", "inv_a", "a", "phi", "u_max", "u_min", "w_max", "deriv_alpha",
              "anti_windup",
              "r_o", "release", "hold", "u_avoid", "w_avoid", "turn_away", "wait", "settle",
              "wait_rate", "style", "gamma", "offset", "offset_time")
ROBOT_PARAMS = ("ru_max", "rw_max", "wheel_max", "half_track", "inv_track", "lag_alpha")
PLANT_PARAMS = ("dtp", "n_ctrl", "n_odom", "n_scan", "scan_phase", "cmd_lat", "odom_lat", "scan_lat", "jitter",
                "drop", "sigma", "slip_l", "slip_r", "slip_sigma", "scale_l", "scale_r", "inv_track_true",
                "h_noise", "h_drop", "h_jitter", "h_slip_r", "h_slip_l", "h_cmd_lat", "h_scan_lat", "bps",
                "cmd_jit", "scan_jit",
                "wa0_c", "wa0_s", "wrot_c", "wrot_s", "wwid_c", "wwid_s")
MISC_PARAMS = ("dt", "inv_dt", "t_end", "t_stop", "settle_from", "fp_radius", "fp_hl", "fp_hw", "fp_off",
               "fp_rb", "lidar_off", "l_inc", "l_half", "l_rmin", "l_rmax", "l_nsector", "reach_noise")
# Reference per axis: p0 + v t + A cos(w t + f); the oscillator's one-physics-step rotation (rc, rs).
# (rcw, rsw): the rotation at the clock rate of a reference that waits (wait_rate).
REF_PARAMS = tuple(f"{n}_{ax}" for ax in "xy" for n in ("p0", "v", "A", "Aw", "w", "f", "rc", "rs", "rcw", "rsw"))
BOX_FIELDS = ("cx", "cy", "hx", "hy", "c", "s", "rb")  # rb: radius of the bounding circle
CIRCLE_FIELDS = ("cx", "cy", "r")

#: Settings a search may vary per candidate (name in studies -> parameter name).
TUNABLE = {
    "r_o": "r_o",            # trigger distance [m]
    "release": "release",    # hysteresis release distance [m]
    "hold_time": "hold",     # minimum avoidance episode [s]
    "u_avoid": "u_avoid",    # [m/s]
    "gamma": "gamma",        # the barrier filter's rate [1/s]
    "offset": "offset",      # the detour's offset from the path [m]
    "offset_time": "offset_time",  # the detour offset's time constant [s]
    "w_avoid": "w_avoid",    # [rad/s]
    "phi": "phi",            # boundary layer of sat/tanh
    "turn": "turn_away",     # 0: turn left (the paper), 1: away from the nearest return
    "wait": "wait",          # 0: the reference runs on (the paper), 1: waits after an episode, 2: during it too
    "settle_time": "settle", # settle window after an episode [s]
    "wait_rate": "wait_rate",  # the reference's clock rate while it waits
}

#: Metrics accumulated in the state, in order.
METRIC_STATE = ("ise_x", "ise_y", "ise_ox", "ise_oy", "iae", "itae", "emax", "ss_sq", "ss_t", "effort", "tv_u",
                "tv_w", "up", "wp", "t_avoid", "n_avoid", "clear_min", "collided", "t_col", "x_col", "y_col",
                "diverged", "t_div",
                # the reference's held time; settled ISE; robot's and reference's path; rejoin; w's sign switches
                "t_lost", "ise_tr", "path_r", "rj_on", "rj_cur", "rj_max", "w_sw",
                "w_sg",  # the sign of the last w command of at least W_RESOLUTION
                # the contour: the path parameter nearest the tracked point, the heading and the path's tangent
                # at the last control instant, the squared distance's integral and its largest value; the detour
                # under way (on, largest distance, turn beyond the path's, wide, looped) and the detours so far
                "cu", "hc_p", "hs_p", "tc_p", "ts_p", "xte_sq", "xte_mx",
                "dt_on", "dt_d", "dt_r", "dt_f", "dt_l", "n_det", "n_far", "n_loop", "det_mx")
OSC_STATE = tuple(f"{n}_{ax}" for ax in "xy" for n in ("C", "S"))
SCAN_ACC = ("sa_d", "sa_th", "sa_b", "sa_n")

#: Metrics reported per rollout (see :data:`smc_tune.sim.metric_docs`).
METRICS = ("ise", "ise_x", "ise_y", "ise_odom", "iae", "itae", "max_error", "ss_rms", "effort", "tv_u", "tv_w",
           "chattering", "collided", "collision_time", "collision_x", "collision_y", "min_clearance",
           "time_avoiding", "n_avoid", "diverged", "divergence_time",
           "ise_track", "time_lost", "progress", "extra_path", "rejoin_time", "w_switches",
           "contour_ise", "contour_max", "detours", "detours_wide", "detours_looped", "detour_distance")


def _queue_fields(prefix: str, payload, q: int) -> list:
    return [f"{prefix}{f}{i}" for i in range(q) for f in (*payload, "t")]


CMD_PAYLOAD = ("vr", "vl")
ODOM_PAYLOAD = ("x", "y", "c", "s")
SCAN_PAYLOAD = ("d", "th", "inv")


def nearest_parameter(sc, h, n: int = 2000) -> float:
    """The reference's path parameter nearest the point ``h``, among ``n`` samples of the whole path (a
    closed form's time over the scenario's duration [s], a path's chord length [m]): where the contour's
    local projection starts (:func:`smc_tune.sim.step.contour_event`)."""
    if sc.path is not None:
        from ..runtime.ops import NP

        u = np.linspace(0.0, sc.path.end, n)
        hx, hy, _, _ = pathref.evaluate(NP, sc.path.view(), u)
    else:
        u = np.linspace(0.0, sc.duration, n)
        C = np.asarray(sc.ref_coefficients, dtype=float)
        hx, hy = (C[i, 0] + C[i, 1] * u + C[i, 2] * np.cos(C[i, 3] * u + C[i, 4]) for i in range(2))
    return float(u[int(np.argmin((hx - h[0]) ** 2 + (hy - h[1]) ** 2))])


class Layout:
    """Names and positions of the parameter and state vectors for a :class:`Structure`."""

    def __init__(self, S: Structure):
        self.S = S
        p = list(LAW_PARAMS) + list(ROBOT_PARAMS) + list(PLANT_PARAMS) + list(MISC_PARAMS) + list(REF_PARAMS)
        for i in range(S.n_box):
            p += [f"box{i}_{f}" for f in BOX_FIELDS]
        for i in range(S.n_circle):
            p += [f"circ{i}_{f}" for f in CIRCLE_FIELDS]
        if S.path:
            p += ["is_path"] + [f"pth_{n}" for n in pathref.number_names(S.path)]
        self.params = tuple(p)
        st = ["x", "y", "c", "s"]
        if S.odometry:
            st += ["xo", "yo", "co", "so"]
        # Physics step; steps into the control period, odometry period and rotation; control
        # instants and rotations so far (whole numbers, so no division decides an event).
        st += ["kp", "kc", "kk", "ko", "ks", "rr", "t_prev"] + list(OSC_STATE)
        if S.path:
            st += ["ru"]  # the path parameter of a path reference (pathref.advance)
        st += list(LAW_MEMORY) + ["wr", "wl", "sr", "sl"]
        st += ["u_cmd", "w_cmd", "d_seen"]  # the law's last command and the nearest return it read
        st += _queue_fields("cq_", CMD_PAYLOAD, S.q_cmd)
        st += _queue_fields("oq_", ODOM_PAYLOAD, S.q_odom)
        st += _queue_fields("sq_", SCAN_PAYLOAD, S.q_scan)
        st += list(SCAN_ACC)
        if S.rolling:
            st += ["wa_c", "wa_s"]  # direction of the start of this step's beam wedge (heading frame)
        st += list(METRIC_STATE)
        # Per obstacle slot: 1 if the bounding circles are within CLEARANCE_CAP
        # at the current pose (the compiled engine computes the exact clearance then).
        st += [f"near{j}" for j in range(S.n_box + S.n_circle)]
        self.state = tuple(st)
        self.pi = {n: i for i, n in enumerate(self.params)}
        self.si = {n: i for i, n in enumerate(self.state)}

    @property
    def n_params(self) -> int:
        """Rows of a parameter column (one per named parameter)."""
        return len(self.params)

    @property
    def n_state(self) -> int:
        """Rows of a state column (one per named state value)."""
        return len(self.state)

    # -- building numbers -----------------------------------------------------
    def param_matrix(self, gains: np.ndarray, cfg: SimConfig, scenarios: list,
                     overrides: dict | None = None, plants=None, keys=None, seed: int = 0) -> np.ndarray:
        """Parameters of the rollouts ``gains x cases``, shape (n_params, B*M).

        Column ``b*M + m`` holds gains ``b`` on case ``m`` (scenario ``m`` under
        plant ``plants[m]``, default ``cfg.plant``; random draws keyed on
        ``keys[m]``, default :func:`scenario_key`, so every gain vector meets the same draws).
        ``overrides`` maps names of :data:`TUNABLE` settings to arrays of B
        values (one per gain row), for searches over the avoidance rule.
        ``seed`` (a whole number below 2**26) seeds every random effect.
        """
        gains = np.atleast_2d(np.asarray(gains, dtype=float))
        B, M = gains.shape[0], len(scenarios)
        cols = np.empty((self.n_params, B * M))
        base = self._case_columns(cfg, scenarios, plants, keys, seed)  # (n_params, M)
        cols[:] = np.tile(base, (1, B))
        for j, name in enumerate(("lp", "li", "ld", "k")):
            cols[self.pi[name]] = np.repeat(gains[:, j], M)
        cols[self.pi["ki"]], cols[self.pi["kd"]] = surface_ratios(cols[self.pi["lp"]], cols[self.pi["li"]],
                                                                  cols[self.pi["ld"]])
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
        if overrides and "wait_rate" in overrides:
            for ax in "xy":
                turn = cols[self.pi[f"w_{ax}"]] * cols[self.pi["dtp"]] * cols[self.pi["wait_rate"]]
                cols[self.pi[f"rcw_{ax}"]], cols[self.pi[f"rsw_{ax}"]] = np.cos(turn), np.sin(turn)
        return cols

    def _case_columns(self, cfg: SimConfig, scenarios: list, plants=None, keys=None, seed: int = 0) -> np.ndarray:
        cs, rb, ld = cfg.controller, cfg.robot, cfg.lidar
        av = cs.avoidance
        T = cfg.dt
        sector = min(av.sector_deg, 360.0)
        unit = SimpleNamespace(lambda_p=1.0, lambda_i=1.0, lambda_d=0.0, k=0.0)
        common = dict(
            **vars(law_params(unit, cs)),
            half_track=rb.track / 2, inv_track=1.0 / rb.track, dt=T, inv_dt=1.0 / T,
            fp_radius=rb.radius, fp_hl=rb.length / 2, fp_hw=rb.width / 2, fp_off=rb.rect_offset,
            fp_rb=math.hypot(rb.length / 2, rb.width / 2), lidar_off=ld.offset_x,
            l_inc=ld.angle_increment_deg, l_half=HUGE if sector >= 360.0 else sector / 2.0,
            l_rmin=ld.range_min, l_rmax=ld.range_max, l_nsector=float(sector_beams(ld, sector)),
        )
        out = np.zeros((self.n_params, len(scenarios)))
        # The states of every case's random streams, all cases at once (the hash is elementwise).
        rkeys = np.array([float(scenario_key(sc) if keys is None else keys[m]) for m, sc in enumerate(scenarios)])
        streams = {n: rng.key(NP, float(seed), rkeys, c) for n, c in rng.STREAMS.items()}
        for m, sc in enumerate(scenarios):
            pl = plants[m] if plants is not None else cfg.plant
            f = pl.physics_hz(cs.control_rate)
            dtp = 1.0 / f
            vals = dict(common, **plant_values(pl, f, rb.track, ld.n_beams))
            vals.update({f"h_{n}": float(h[m]) for n, h in streams.items()})
            vals.update(n_ctrl=float(_whole(f / cs.control_rate)),
                        # Samples at t < t_stop count (the duration's last instant is excluded).
                        t_end=sc.duration, t_stop=sc.duration - 0.5 * dtp, settle_from=sc.settle_time - 1e-9,
                        scan_phase=float(pl.scan_steps(f)[1]))
            if self.S.path:
                if sc.path is not None:
                    nums = pathref.view_numbers(sc.path, self.S.path)
                else:  # (a closed form in a batch with paths: the path's numbers are inert)
                    nums = {n: (pathref.FAR if n.startswith(("lo_", "hi_")) else 0.0)
                            for n in pathref.number_names(self.S.path)}
                    nums.update(end=1.0, closed=1.0, speed=0.0, u_limit=1.0, w_limit=1.0)
                vals.update({f"pth_{n}": v for n, v in nums.items()}, is_path=float(sc.path is not None))
            elif sc.path is not None:
                raise ValueError(f"scenario {sc.name} has a path reference: the structure has no path slots")
            C = sc.ref_coefficients
            for ax, row in zip("xy", C):
                p0, v, A, w, f = row
                slow = w * dtp * cs.avoidance.wait_rate
                vals.update({f"p0_{ax}": p0, f"v_{ax}": v, f"A_{ax}": A, f"Aw_{ax}": A * w, f"w_{ax}": w, f"f_{ax}": f,
                             f"rc_{ax}": math.cos(w * dtp), f"rs_{ax}": math.sin(w * dtp),
                             f"rcw_{ax}": math.cos(slow), f"rsw_{ax}": math.sin(slow)})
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

    def initial_state(self, scenarios: list, B: int, cfg: SimConfig, plants=None) -> np.ndarray:
        """Initial states of the rollouts ``B gains x cases``, shape (n_state, B*M) (``plants`` as in
        :meth:`param_matrix`: the scan phase sets where the first rotation stands)."""
        M = len(scenarios)
        z = np.zeros((self.n_state, M))
        si, S = self.si, self.S
        for m, sc in enumerate(scenarios):
            pl = plants[m] if plants is not None else cfg.plant
            f = pl.physics_hz(cfg.controller.control_rate)
            n_scan, phase = pl.scan_steps(f)
            # The rotation under way at t = 0 began before it (rotation -1), unless the phase is 0.
            z[si["ks"], m] = (-phase) % n_scan
            z[si["rr"], m] = -1.0 if phase > 0 else 0.0
            if S.rolling:
                a0 = math.radians(((-phase) % n_scan) * cfg.lidar.n_beams / n_scan * cfg.lidar.angle_increment_deg
                                  - WEDGE_MARGIN)
                z[si["wa_c"], m], z[si["wa_s"], m] = math.cos(a0), math.sin(a0)
            pose = (sc.start.x, sc.start.y, math.cos(sc.start.psi), math.sin(sc.start.psi))
            for n, v in zip(("x", "y", "c", "s"), pose):
                z[si[n], m] = v
                if S.odometry:
                    z[si[n + "o"], m] = v
                for i in range(S.q_odom):
                    z[si[f"oq_{n}{i}"], m] = v
            for ax, row in zip("xy", sc.ref_coefficients):
                f = row[4]
                z[si[f"C_{ax}"], m], z[si[f"S_{ax}"], m] = math.cos(f), math.sin(f)
            h0 = (sc.start.x + cfg.controller.a * pose[2], sc.start.y + cfg.controller.a * pose[3])
            z[si["cu"], m] = nearest_parameter(sc, h0)
            z[si["hc_p"], m], z[si["hs_p"], m] = pose[2], pose[3]
            z[si["tc_p"], m] = 1.0
        for prefix, q in (("cq_", S.q_cmd), ("oq_", S.q_odom), ("sq_", S.q_scan)):
            for i in range(q):
                z[si[f"{prefix}t{i}"]] = NEVER
        for i in range(S.q_scan):
            z[si[f"sq_d{i}"]] = BIG_RANGE
        z[si["sa_d"]] = BIG_RANGE
        z[si["turn_dir"]] = 1.0
        z[si["clear_min"]] = BIG_RANGE
        for j in range(S.n_box + S.n_circle):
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
        P.robot = SimpleNamespace(u_max=P.ru_max, w_max=P.rw_max, wheel_max=P.wheel_max, half_track=P.half_track)
        return P

    def unpack_state(self, z) -> dict:
        """A state column (or matrix) as ``name -> row``."""
        return {n: z[i] for i, n in enumerate(self.state)}

    def pack_state(self, st: dict) -> list:
        """The rows of ``name -> value`` in the state's order (the inverse of :meth:`unpack_state`)."""
        return [st[n] for n in self.state]



def plant_values(pl: PlantConfig, f: float, track: float, n_beams: int) -> dict:
    """The plant's entries of a parameter column, at physics rate ``f`` [Hz]."""
    dtp = 1.0 / f
    n_scan = pl.scan_steps(f)[0]
    out = dict(
        ru_max=min(pl.u_max, HUGE), rw_max=min(pl.w_max, HUGE),
        wheel_max=HUGE if pl.wheel_max is None else pl.wheel_max,
        lag_alpha=pl.lag_alpha(dtp),
        dtp=dtp, n_odom=float(_whole(f / pl.odom_rate)) if pl.odom_rate else 1.0,
        n_scan=float(n_scan), cmd_lat=pl.cmd_latency, odom_lat=pl.odom_latency,
        scan_lat=pl.scan_latency, cmd_jit=pl.cmd_latency_jitter, scan_jit=pl.scan_latency_jitter,
        jitter=pl.control_jitter, drop=pl.scan_drop, sigma=pl.noise_sigma,
        slip_l=pl.slip_left, slip_r=pl.slip_right, slip_sigma=pl.slip_sigma, scale_l=pl.wheel_scale_left,
        scale_r=pl.wheel_scale_right, inv_track_true=1.0 / (track * pl.track_scale),
        bps=n_beams / n_scan, reach_noise=rng.NORMAL_BOUND * pl.noise_sigma,
    )
    step = math.radians(360.0 / n_scan)
    width = step + 2.0 * math.radians(WEDGE_MARGIN)
    out.update(wa0_c=math.cos(-math.radians(WEDGE_MARGIN)), wa0_s=math.sin(-math.radians(WEDGE_MARGIN)),
               wrot_c=math.cos(step), wrot_s=math.sin(step), wwid_c=math.cos(width), wwid_s=math.sin(width))
    return out


WEDGE_MARGIN = 1.0
"""Margin [deg] of the wedge that holds the beams of one physics step (a conservative gate)."""

CLEARANCE_CAP = 0.15
"""Clearances are reported up to this distance [m]; farther counts as 'far'.

Below it the value is exact; the compiled engine skips the exact computation
for obstacles whose bounding circles are farther apart than this."""
