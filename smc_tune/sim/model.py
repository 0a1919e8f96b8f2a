"""The closed loop on a physics grid, written once for every engine.

A rollout is described by two flat vectors:

* a **parameter vector** (gains, controller settings, the plant of
  :class:`~smc_tune.model.plant.PlantConfig`, robot and sensor numbers, the
  reference, the obstacles), laid out by :class:`Layout`;
* a **state vector** (true pose, odometry pose, reference oscillators, the
  law's memory, the wheels, the message queues of ``cmd_vel``, odometry and
  scans, the scan under construction and the running metrics).

Every numeric setting is data, so one compiled kernel serves every scenario,
every gain vector and every plant variation; :class:`Structure` holds what must
be fixed before compiling (obstacle slots, switching function, which realism
features exist at all, queue capacities).

One **physics step** at ``t = kp * dt_physics`` is, in this order:

1. :func:`sensor_events`: odometry is published on its period into its
   queue (arriving ``odom_latency`` later); the LiDAR takes the beams of this
   step (``scan_rolling``) or a snapshot at a scan instant, and a finished scan
   is queued (arriving ``scan_latency`` later) unless it is dropped;
2. :func:`control_event` at a control instant: the law reads the newest
   odometry and scan that have arrived by ``t + jitter`` and queues its
   command, truncated and clipped as the firmware does, to arrive
   ``cmd_latency`` later;
3. :func:`plant_step`: the wheels take the newest command that has arrived,
   through their lag; contact is checked at the true pose (the rollout stops
   where it touched); the metrics of the instant are accumulated; the true pose
   moves with the true wheel radii, track and slip, the odometry with the
   nominal ones.

The engines (:mod:`.engines`) evaluate these on numpy arrays (reference) or
compile them to C, running the expensive parts (the law, each obstacle's scan
window and clearance) only where they can change something.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np

from ..model import pathref, rng
from ..model.controller import (BIG_RANGE, LAW_MEMORY, ControllerSettings, law_params, law_update, reference_rate,
                                reference_runs, settled, surface_ratios)
from ..model.geometry import footprint_clearance
from ..model.lidar import (
    LidarConfig,
    beam_features,
    beam_range,
    box_features,
    circle_features,
    combine_features,
    finish_features,
    sector_beams,
    sensor_pose,
    snapshot_windows,
    step_beams,
)
from ..model.ops import NP
from ..model.plant import PlantConfig
from ..model.robot import RobotConfig, arc_series_terms, integrate_arc, max_turn, wheel_speeds
from ..model.scenario import scenario_key

__all__ = ["SimConfig", "Structure", "Layout", "METRICS", "sensor_events", "control_event", "plant_step"]

HUGE = 1.0e9  # stands in for "no limit" (finite: keeps the compiled code branch-free)
FAR = 1.0e4  # where padding obstacles live [m]
NEVER = -1.0e9  # arrival time of the messages a queue starts with [s]
EPS_T = 1e-9  # time tolerance of event comparisons [s]
REJOIN_RADIUS = 0.05  # back on the path: the tracked point within this of the reference [m]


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
        if _whole(f / pl.scan_rate) < 4:
            raise ValueError(f"scan_rolling needs at least 4 physics steps per rotation: raise plant.physics_rate "
                             f"(now {f} Hz) to at least {4 * pl.scan_rate} Hz")
        width = lid.n_beams / _whole(f / pl.scan_rate) * lid.angle_increment_deg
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
    """> 0: the smooth avoidance blend of :func:`~smc_tune.model.controller.law_update` (gradients only)."""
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
              "wait_rate")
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
REF_PARAMS = tuple(f"{n}_{ax}" for ax in "xy" for n in ("p0", "v", "A", "Aw", "w", "rc", "rs", "rcw", "rsw"))
BOX_FIELDS = ("cx", "cy", "hx", "hy", "c", "s", "rb")  # rb: radius of the bounding circle
CIRCLE_FIELDS = ("cx", "cy", "r")

#: Settings a search may vary per candidate (name in studies -> parameter name).
TUNABLE = {
    "r_o": "r_o",            # trigger distance [m]
    "release": "release",    # hysteresis release distance [m]
    "hold_time": "hold",     # minimum avoidance episode [s]
    "u_avoid": "u_avoid",    # [m/s]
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
                "t_lost", "ise_tr", "path_r", "rj_on", "rj_cur", "rj_max", "w_sw")
OSC_STATE = tuple(f"{n}_{ax}" for ax in "xy" for n in ("C", "S"))
SCAN_ACC = ("sa_d", "sa_th", "sa_b", "sa_n")

#: Metrics reported per rollout (see :data:`smc_tune.sim.metric_docs`).
METRICS = ("ise", "ise_x", "ise_y", "ise_odom", "iae", "itae", "max_error", "ss_rms", "effort", "tv_u", "tv_w",
           "chattering", "collided", "collision_time", "collision_x", "collision_y", "min_clearance",
           "time_avoiding", "n_avoid", "diverged", "divergence_time",
           "ise_track", "time_lost", "progress", "extra_path", "rejoin_time", "w_switches")


def _queue_fields(prefix: str, payload, q: int) -> list:
    return [f"{prefix}{f}{i}" for i in range(q) for f in (*payload, "t")]


CMD_PAYLOAD = ("vr", "vl")
ODOM_PAYLOAD = ("x", "y", "c", "s")
SCAN_PAYLOAD = ("d", "th", "inv")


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
                p0, v, A, w, _ = row
                slow = w * dtp * cs.avoidance.wait_rate
                vals.update({f"p0_{ax}": p0, f"v_{ax}": v, f"A_{ax}": A, f"Aw_{ax}": A * w, f"w_{ax}": w,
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
    out = dict(
        ru_max=min(pl.u_max, HUGE), rw_max=min(pl.w_max, HUGE),
        wheel_max=HUGE if pl.wheel_max is None else pl.wheel_max,
        lag_alpha=pl.lag_alpha(dtp),
        dtp=dtp, n_odom=float(_whole(f / pl.odom_rate)) if pl.odom_rate else 1.0,
        n_scan=float(pl.scan_steps(f)[0]), cmd_lat=pl.cmd_latency, odom_lat=pl.odom_latency,
        scan_lat=pl.scan_latency, cmd_jit=pl.cmd_latency_jitter, scan_jit=pl.scan_latency_jitter,
        jitter=pl.control_jitter, drop=pl.scan_drop, sigma=pl.noise_sigma,
        slip_l=pl.slip_left, slip_r=pl.slip_right, slip_sigma=pl.slip_sigma, scale_l=pl.wheel_scale_left,
        scale_r=pl.wheel_scale_right, inv_track_true=1.0 / (track * pl.track_scale),
        bps=n_beams / _whole(f / pl.scan_rate), reach_noise=rng.NORMAL_BOUND * pl.noise_sigma,
    )
    step = math.radians(360.0 / _whole(f / pl.scan_rate))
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


# ---------------------------------------------------------------------------
# Helpers shared by the steps
# ---------------------------------------------------------------------------

def obstacle_slots(S: Structure):
    """``(kind, index)`` of every obstacle slot, boxes first."""
    return [("box", i) for i in range(S.n_box)] + [("circle", i) for i in range(S.n_circle)]


def _obstacle(P, kind, i):
    return P.boxes[i] if kind == "box" else P.circles[i]


def _obstacle_radius(ops, ob, kind):
    return ob.rb if kind == "box" else ob.r


def _count(ops, c, n):
    """A counter of physics steps that wraps at ``n``: ``(c + 1) mod n`` and whether it wrapped."""
    c1 = c + 1.0
    wrap = c1 > n - 0.5
    return ops.where(wrap, 0.0, c1), wrap


def _path_view(P, S: Structure):
    """The path numbers of a case (:mod:`smc_tune.model.pathref`), as the kernel's parameters."""
    return pathref.numbers(lambda n: getattr(P, f"pth_{n}"), S.path)


def _with_path(ops, P, S: Structure, hd: list, vd: list | None, u, run_rate, at=None):
    """The closed form's ``hd`` (and ``vd``) replaced by the path's at parameter ``u`` where the case has one
    (``at``: :func:`~smc_tune.model.pathref.local` at ``u``, when the caller has it)."""
    pos, der, k = pathref.local(ops, _path_view(P, S), u) if at is None else at
    on = P.is_path > 0.5
    hd = [ops.where(on, pos[0], hd[0]), ops.where(on, pos[1], hd[1])]
    if vd is not None:
        k = k * run_rate
        vd = [ops.where(on, der[0] * k, vd[0]), ops.where(on, der[1] * k, vd[1])]
    return hd, vd


def time_of(ops, P, st):
    return st["kp"] * P.dtp


def odometry_pose(st, S):
    if S.odometry:
        return st["xo"], st["yo"], st["co"], st["so"]
    return st["x"], st["y"], st["c"], st["s"]


def _push(ops, st: dict, new: dict, prefix: str, payload, values, t_arrive, q: int, when) -> None:
    """Shift a message into a queue (slot 0 newest) where ``when`` holds (``None``: always)."""

    def pick(a, b):
        return a if when is None else ops.where(when, a, b)

    for i in range(q - 1, 0, -1):
        for f in (*payload, "t"):
            new[f"{prefix}{f}{i}"] = pick(st[f"{prefix}{f}{i - 1}"], st[f"{prefix}{f}{i}"])
    for f, v in zip((*payload, "t"), (*values, t_arrive)):
        new[f"{prefix}{f}0"] = pick(v, st[f"{prefix}{f}0"])


def _in_order(ops, st: dict, prefix: str, t_arrive):
    """A message's arrival held back to its predecessor's (slot 0): a link that delivers in order."""
    return ops.fmax(t_arrive, st[f"{prefix}t0"])


def _newest(ops, st: dict, prefix: str, payload, q: int, t):
    """The newest message of a queue that has arrived by ``t`` (the oldest slot if none has)."""
    out = [st[f"{prefix}{f}{q - 1}"] for f in payload]
    for i in range(q - 2, -1, -1):
        arrived = st[f"{prefix}t{i}"] <= t + EPS_T
        out = [ops.where(arrived, st[f"{prefix}{f}{i}"], o) for f, o in zip(payload, out)]
    return out


# ---------------------------------------------------------------------------
# 1. Sensors
# ---------------------------------------------------------------------------

def scan_timing(ops, P, st):
    """``(step in rotation, rotation number)`` of the current physics step."""
    return st["ks"], st["rr"]


def rolling_window(ops, P, st):
    """The front-sector window of the beams taken in this physics step: ``L`` for the features.

    Beam ``j`` of a rotation is taken at ``j / n_beams`` of it; the beams of
    step ``i`` are ``ceil(i bps) .. ceil((i + 1) bps) - 1``.  Their bearings,
    ``j inc`` counter-clockwise from the heading, are clipped to the sector
    ``[-half, half]`` (a window never holds beams on both sides of the rear gap).
    """
    i, _ = scan_timing(ops, P, st)
    j0, j1 = step_beams(ops, i, P.bps)
    A, B = j0 * P.l_inc, j1 * P.l_inc
    front = A <= P.l_half
    back = B >= 360.0 - P.l_half
    lo = ops.where(front, A, ops.fmax(A, 360.0 - P.l_half) - 360.0)
    hi = ops.where(front, ops.fmin(B, P.l_half), B - 360.0)
    valid = ops.or_(front, back)
    return SimpleNamespace(inc=P.l_inc, lo=lo, hi=hi, valid=valid, rmin=P.l_rmin, rmax=P.l_rmax,
                           n_sector=P.l_nsector, j0=j0, j1=j1)


def snapshot_window(P, w):
    lo, hi = w
    return SimpleNamespace(inc=P.l_inc, lo=lo, hi=hi, valid=1.0, rmin=P.l_rmin, rmax=P.l_rmax,
                           n_sector=P.l_nsector)


def scan_now(ops, P, st, S):
    """Whether this physics step takes beams: every step when rolling, the scan instants otherwise."""
    if S.rolling:
        return st["kp"] >= 0.0
    return st["ks"] < 0.5


def obstacle_seen(ops, P, st, kind, i):
    """False only if no point of the obstacle is within the release distance of the sensor (plus noise).

    Then every beam that hits it reads farther than ``max(R_o, release)`` and
    the obstacle cannot change a decision of the ('ignore') rule.
    """
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    ob = _obstacle(P, kind, i)
    dx, dy = sx - ob.cx, sy - ob.cy
    reach = ops.fmax(P.r_o, P.release) + _obstacle_radius(ops, ob, kind) + P.reach_noise + 1e-6
    return dx * dx + dy * dy <= reach * reach


def in_wedge(ops, P, st, kind, i):
    """False only if no point of the obstacle lies in the wedge of this step's beams (rolling scans).

    The wedge runs from ``(wa_c, wa_s)`` (heading frame, carried in the state
    and turned by a constant each step) through its width; an obstacle whose
    bounding circle is beyond either edge cannot be hit by a beam of the step.
    """
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    ob = _obstacle(P, kind, i)
    c, s = st["c"], st["s"]
    dx, dy = ob.cx - sx, ob.cy - sy
    vx, vy = c * dx + s * dy, -s * dx + c * dy
    ax, ay = st["wa_c"], st["wa_s"]
    bx, by = ax * P.wwid_c - ay * P.wwid_s, ay * P.wwid_c + ax * P.wwid_s
    rho = _obstacle_radius(ops, ob, kind) + 1e-6
    return ops.and_(ax * vy - ay * vx >= -rho, vx * by - vy * bx >= -rho)


def obstacle_window_features(ops, P, st, S, kind, i, w=None):
    """Exact features ``(d, theta, blind, count)`` of one obstacle in this step's window (geometric query)."""
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    ob = _obstacle(P, kind, i)
    L = rolling_window(ops, P, st) if S.rolling else snapshot_window(P, w)
    fn = box_features if kind == "box" else circle_features
    return fn(ops, sx, sy, st["c"], st["s"], ob, L)


FAR_FEATURES = (BIG_RANGE, 0.0, 0.0, 0.0)


def _carry_names(S: Structure) -> tuple:
    """What one beam of :func:`raycast_beam` reads and passes on, in order."""
    names = ["d", "th", "b", "n", "dx", "dy", "j", "j1", "sx", "sy", "g", "sigma", "rmin", "rmax", "half", "inc",
             "rot_c", "rot_s", "n_beams"]
    for q, (kind, _) in enumerate(obstacle_slots(S)):
        names += [f"seen{q}"] + [f"o{q}_{f}" for f in (BOX_FIELDS if kind == "box" else CIRCLE_FIELDS)]
    return tuple(names)


def raycast_start(ops, P, st, S: Structure, seen, w=None) -> list:
    """The carry of the first beam of this step's window (see :func:`raycast_beam`)."""
    if S.rolling:
        L = rolling_window(ops, P, st)
        j0, j1 = L.j0, L.j1
    else:
        inc = S.beam_inc
        j0 = float(math.ceil(w[0] / inc - 1e-9))
        j1 = float(math.floor(w[1] / inc + 1e-9))
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    c, s = st["c"], st["s"]
    first = j0 * P.l_inc * (math.pi / 180.0)
    c0, s0 = ops.cos(first), ops.sin(first)
    _, r_no = scan_timing(ops, P, st)
    inc_rad = S.beam_inc * math.pi / 180.0
    v = {"d": BIG_RANGE, "th": 0.0, "b": 0.0, "n": 0.0, "dx": c * c0 - s * s0, "dy": s * c0 + c * s0,
         "j": j0, "j1": j1, "sx": sx, "sy": sy, "g": rng.mix(ops, P.h_noise, ops.fmax(r_no, 0.0), 13.0),
         "sigma": P.sigma, "rmin": P.l_rmin, "rmax": P.l_rmax, "half": P.l_half, "inc": P.l_inc,
         "rot_c": math.cos(inc_rad), "rot_s": math.sin(inc_rad), "n_beams": round(360.0 / S.beam_inc)}
    for q, (kind, i) in enumerate(obstacle_slots(S)):
        ob = _obstacle(P, kind, i)
        v[f"seen{q}"] = ops.as_float(seen[q])
        for f in (BOX_FIELDS if kind == "box" else CIRCLE_FIELDS):
            v[f"o{q}_{f}"] = getattr(ob, f)
    return [v[n] for n in _carry_names(S)]


def _beams(ops, v: dict, dx, dy, j, S: Structure):
    """Features ``(d, theta, blind, count)`` of beams along ``(dx, dy)`` with indices ``j`` in this step's
    window (scalars, or arrays of beams that broadcast with the carry ``v``): each the nearest hit over the
    obstacles flagged as seen, plus its range noise keyed on (seed, rollout key, scan, beam index)."""
    r = None
    for q, (kind, _) in enumerate(obstacle_slots(S)):
        fields = BOX_FIELDS[:6] if kind == "box" else CIRCLE_FIELDS
        ob = SimpleNamespace(**{f: v[f"o{q}_{f}"] for f in fields})
        rq = ops.where(v[f"seen{q}"] > 0.5, beam_range(ops, v["sx"], v["sy"], dx, dy, ob, kind), BIG_RANGE)
        r = rq if r is None else ops.fmin(r, rq)
    if r is None:
        r = dx * 0.0 + BIG_RANGE
    return _beam_features(ops, v, r, j)


def _beam_features(ops, v: dict, r, j):
    """Features of beams ``j`` with nearest noise-free ranges ``r``: the range noise keyed on (seed, rollout
    key, scan, beam index) added, the driver's validity test, the window."""
    ang = j * v["inc"]
    rel = ang - 360.0 * ops.as_float(ang > 180.0)
    inside = ops.and_(j <= v["j1"] + 0.5, ops.fabs(rel) <= v["half"] + 1e-9)
    index = j + v["n_beams"] * ops.as_float(j < 0.0)
    noise = v["sigma"] * rng.normal(ops, None, None, index, state=v["g"])
    return beam_features(ops, r, noise, rel, inside, SimpleNamespace(rmin=v["rmin"], rmax=v["rmax"]))


def raycast_beam(ops, carry: list, S: Structure) -> list:
    """Cast one beam of the window and pass on to the next (bearing one increment further)."""
    names = _carry_names(S)
    v = dict(zip(names, carry))
    j = v["j"]
    d, th, b, n = combine_features(ops, (v["d"], v["th"], v["b"], v["n"]), _beams(ops, v, v["dx"], v["dy"], j, S))
    return beam_turn(ops, carry, S, dict(d=d, th=th, b=b, n=n))


def beam_may_hit(ops, carry: list, S: Structure) -> list:
    """Per obstacle slot: False only if this beam cannot meet it (not seen, or its ray passes its bounding
    circle by more than a micrometre), so that it reads a miss there whatever is cast."""
    v = dict(zip(_carry_names(S), carry))
    out = []
    for q, (kind, _) in enumerate(obstacle_slots(S)):
        mx, my = v[f"o{q}_cx"] - v["sx"], v[f"o{q}_cy"] - v["sy"]
        rho = v[f"o{q}_rb" if kind == "box" else f"o{q}_r"] + 1e-6
        cross = v["dx"] * my - v["dy"] * mx
        ahead = v["dx"] * mx + v["dy"] * my
        out.append(ops.and_(v[f"seen{q}"] > 0.5, ops.and_(ops.fabs(cross) <= rho, ahead >= -rho)))
    return out


def beam_obstacle_range(ops, carry: list, S: Structure, q: int):
    """This beam's noise-free first-hit range on obstacle slot ``q`` (``BIG_RANGE``: it misses)."""
    v = dict(zip(_carry_names(S), carry))
    kind = obstacle_slots(S)[q][0]
    fields = BOX_FIELDS[:6] if kind == "box" else CIRCLE_FIELDS
    ob = SimpleNamespace(**{f: v[f"o{q}_{f}"] for f in fields})
    return beam_range(ops, v["sx"], v["sy"], v["dx"], v["dy"], ob, kind)


def beam_own_features(ops, carry: list, S: Structure, r):
    """This beam's own features ``(d, theta, blind, count)`` given its nearest noise-free range ``r``; a miss
    (``r = BIG_RANGE``) leaves merged features as they are (:func:`~smc_tune.model.lidar.combine_features`)."""
    v = dict(zip(_carry_names(S), carry))
    return _beam_features(ops, v, r, v["j"])


def beam_turn(ops, carry: list, S: Structure, feats: dict | None = None) -> list:
    """The carry passed on to the next beam: bearing one increment further (features ``feats``, or unchanged)."""
    names = _carry_names(S)
    v = dict(zip(names, carry))
    v.update(feats or {})
    v.update(j=v["j"] + 1.0, dx=v["dx"] * v["rot_c"] - v["dy"] * v["rot_s"],
             dy=v["dy"] * v["rot_c"] + v["dx"] * v["rot_s"])
    return [v[k] for k in names]


def window_raycast(ops, P, st, S, seen, w=None):
    """Features ``(d, theta, blind, count)`` of this step's beams, cast one by one, with range noise.

    ``seen``: per obstacle slot, whether it may be within reach (the others
    read as misses).  The compiled engine runs :func:`raycast_beam` as a loop.
    """
    carry = raycast_start(ops, P, st, S, seen, w)
    if ops is NP:
        return _window_raycast_np(carry, S)
    for _ in range(S.beam_slots):
        carry = raycast_beam(ops, carry, S)
    return tuple(carry[:4])


def _window_raycast_np(carry: list, S: Structure):
    """:func:`raycast_beam` over the window's beams at once (numpy): the directions turned one increment at
    a time and the features merged beam by beam, as the loop does, so the result is the same to the last
    bit; only the ranges and the noise (:func:`_beams`) are computed for all beams in one array operation."""
    v = dict(zip(_carry_names(S), carry))
    n = S.beam_slots
    dx, dy = [v["dx"]], [v["dy"]]
    for _ in range(n - 1):
        dx, dy = dx + [dx[-1] * v["rot_c"] - dy[-1] * v["rot_s"]], dy + [dy[-1] * v["rot_c"] + dx[-1] * v["rot_s"]]
    shape = (n,) + np.shape(v["sx"])
    j = v["j"] + np.arange(n, dtype=float).reshape((n,) + (1,) * (len(shape) - 1))
    feats = [np.broadcast_to(f, shape) for f in _beams(NP, v, np.broadcast_to(np.array(dx), shape),
                                                      np.broadcast_to(np.array(dy), shape), j, S)]
    acc = (v["d"], v["th"], v["b"], v["n"])
    for k in range(n):
        acc = combine_features(NP, acc, tuple(f[k] for f in feats))
    return acc


def scan_publish_now(ops, P, st, S: Structure):
    """Whether a scan is finished at this step: a rotation ends (rolling) or a snapshot is taken."""
    if S.rolling:
        # Rotation r - 1 ends as rotation r begins; rotation -1 began before t = 0 and is never published.
        return ops.and_(st["ks"] < 0.5, st["rr"] > 0.5)
    return st["ks"] < 0.5


def scan_publish(ops, P, st: dict, S: Structure, window_feats) -> dict:
    """Queue the finished scan (arriving ``scan_latency`` later) unless it is dropped.

    Call it only where :func:`scan_publish_now` holds.
    """
    new = dict(st)
    t = time_of(ops, P, st)
    _, r = scan_timing(ops, P, st)
    if S.rolling:
        done = finish_features(ops, tuple(st[k] for k in SCAN_ACC), _sector(P), st["x"])
        number = r - 1.0
    else:
        done = finish_features(ops, window_feats, _sector(P), st["x"])
        number = r
    keep = rng.uniform(ops, P.h_drop, ops.fmax(number, 0.0)) >= P.drop if S.drop else None
    arrive = t + P.scan_lat
    if S.lat_jitter:
        arrive = _in_order(ops, st, "sq_", arrive + P.scan_jit * rng.uniform(ops, P.h_scan_lat, ops.fmax(number, 0.0)))
    _push(ops, st, new, "sq_", SCAN_PAYLOAD, done, arrive, S.q_scan, keep)
    return new


def odometry_publish(ops, P, st: dict, S: Structure) -> dict:
    """Odometry is published every ``n_odom`` steps, arriving ``odom_latency`` later."""
    new = dict(st)
    pub = st["ko"] < 0.5
    _push(ops, st, new, "oq_", ODOM_PAYLOAD, odometry_pose(st, S), time_of(ops, P, st) + P.odom_lat,
          S.q_odom, pub)
    return new


def scan_accumulate(ops, P, st: dict, S: Structure, window_feats) -> dict:
    """(Rolling scans) the beams of this step added to the scan under way, which starts afresh at its first step."""
    if not (S.avoidance and S.rolling):
        return st
    new = dict(st)
    boundary = st["ks"] < 0.5
    base = [ops.where(boundary, v0, st[k]) for k, v0 in zip(SCAN_ACC, FAR_FEATURES)]
    for k, v in zip(SCAN_ACC, combine_features(ops, tuple(base), window_feats)):
        new[k] = v
    return new


def sensor_events(ops, P, st: dict, S: Structure, window_feats) -> dict:
    """Odometry and LiDAR at this physics step, everything computed.

    ``window_feats``: the combined features ``(d, theta, blind, count)`` of the
    beams taken in this step (geometric or cast).  The compiled engine calls
    :func:`scan_publish` under a switch.
    """
    if S.avoidance:
        pub = scan_publish_now(ops, P, st, S)
        published = scan_publish(ops, P, st, S, window_feats)
        st = {k: (ops.where(pub, published[k], v) if k.startswith("sq_") else v) for k, v in st.items()}
    return scan_accumulate(ops, P, odometry_publish(ops, P, st, S), S, window_feats)


def _sector(P):
    return SimpleNamespace(n_sector=P.l_nsector)


# ---------------------------------------------------------------------------
# 2. The controller
# ---------------------------------------------------------------------------

def control_now(ops, P, st):
    """Whether this physics step is a control instant (and the rollout still runs)."""
    return st["kc"] < 0.5


def control_event(ops, P, st: dict, S: Structure, trace: dict | None = None, scan=None) -> dict:
    """The law at a control instant: read the newest messages, queue the command.

    ``scan``: features to use instead of the scan queue (the smooth gradient surrogate).
    """
    new = dict(st)
    t = time_of(ops, P, st)
    k = st["kk"]
    new["kk"] = k + 1.0
    if S.jitter:
        j = P.jitter * rng.uniform(ops, P.h_jitter, k)
        tau = t + j
    else:
        j, tau = 0.0, t
    xo, yo, co, so = _newest(ops, st, "oq_", ODOM_PAYLOAD, S.q_odom, tau)
    feat = scan if scan is not None else tuple(_newest(ops, st, "sq_", SCAN_PAYLOAD, S.q_scan, tau))
    # The reference at tau on its own clock (t less the time it lost waiting): the oscillators hold it
    # there (turned by w j under jitter, at the clock's rate); it moves at that rate.
    if S.wait:
        rate = reference_rate(ops, P, reference_runs(ops, P, st["t_wait"], st["mode"]))
        t_ref = tau - st["t_lost"] - (1.0 - rate) * j
    else:
        rate, t_ref = None, tau
    hd, vd = [], []
    for ax in "xy":
        C, S_ = st[f"C_{ax}"], st[f"S_{ax}"]
        if S.jitter:
            wj = getattr(P, f"w_{ax}") * j * (rate if S.wait else 1.0)
            cj, sj = ops.cos(wj), ops.sin(wj)
            C, S_ = C * cj - S_ * sj, S_ * cj + C * sj
        hd.append(getattr(P, f"p0_{ax}") + getattr(P, f"v_{ax}") * t_ref + getattr(P, f"A_{ax}") * C)
        v = getattr(P, f"v_{ax}") - getattr(P, f"Aw_{ax}") * S_
        vd.append(rate * v if S.wait else v)
    if S.path:  # a path reference: its parameter moved on by the jitter at the clock's rate
        run = rate if S.wait else 1.0
        u_tau = st["ru"] + j * pathref.rate(ops, _path_view(P, S), st["ru"]) * run if S.jitter else st["ru"]
        hd, vd = _with_path(ops, P, S, hd, vd, u_tau, run)
    ex, ey = hd[0] - (xo + P.a * co), hd[1] - (yo + P.a * so)
    if S.jitter:
        dt = ops.where(k < 0.5, P.dt, tau - st["t_prev"])
        inv_dt = None  # the law divides by dt
    else:
        dt, inv_dt = P.dt, P.inv_dt
    mem = {n: st[n] for n in LAW_MEMORY}
    u_cmd, w_cmd, mem_new, info = law_update(
        ops, P, mem, (ex, ey), (vd[0], vd[1]), (co, so), dt, feat,
        sig=S.sig, invalid=S.invalid, avoidance=S.avoidance, inv_dt=inv_dt,
        blend=S.blend if S.blend > 0 else None)
    new.update(mem_new)
    vr, vl = wheel_speeds(ops, P.robot, u_cmd, w_cmd, quantize=S.quantize)
    arrive = tau + P.cmd_lat
    if S.lat_jitter:
        arrive = _in_order(ops, st, "cq_", arrive + P.cmd_jit * rng.uniform(ops, P.h_cmd_lat, k))
    _push(ops, st, new, "cq_", CMD_PAYLOAD, (vr, vl), arrive, S.q_cmd, None)
    new["t_prev"] = tau
    new["u_cmd"], new["w_cmd"], new["d_seen"] = u_cmd, w_cmd, feat[0]
    if S.slip_random:
        new["sr"] = P.slip_sigma * rng.normal(ops, P.h_slip_r, k)
        new["sl"] = P.slip_sigma * rng.normal(ops, P.h_slip_l, k)
    act = ops.as_float(t < P.t_stop) * (1.0 - st["collided"]) * (1.0 - st["diverged"])
    avoiding = mem_new["mode"]
    new["t_avoid"] = st["t_avoid"] + act * P.dt * avoiding
    new["n_avoid"] = st["n_avoid"] + act * avoiding * (1.0 - st["mode"])
    # The end of an episode starts the rejoin clock (unless one already runs); w's sign switches.
    ended = act * st["mode"] * (1.0 - avoiding)
    new["rj_on"] = ops.fmax(st["rj_on"], ended)
    new["w_sw"] = st["w_sw"] + act * ops.as_float(w_cmd * st["w_cmd"] < 0.0)
    if trace is not None:
        for key, val in (("u_cmd", u_cmd), ("w_cmd", w_cmd), ("mode", avoiding), ("sx", info["sx"]),
                         ("sy", info["sy"]), ("d_near", feat[0]), ("tau", tau)):
            trace[key] = val
    return new


# ---------------------------------------------------------------------------
# 3. The plant
# ---------------------------------------------------------------------------

def obstacle_clearance(ops, P, st, kind, i, S: Structure):
    """Exact clearance [m] between the footprint at the true pose and one obstacle slot."""
    return footprint_clearance(ops, P.footprint, st["x"], st["y"], st["c"], st["s"],
                               _obstacle(P, kind, i), kind, S.footprint)


def robot_circle(ops, P, st, S: Structure):
    """Centre and radius of the smallest circle about the footprint's centre that holds it."""
    if S.footprint == "circle":
        return st["x"], st["y"], P.fp_radius
    return st["x"] + P.fp_off * st["c"], st["y"] + P.fp_off * st["s"], P.fp_rb


def may_be_near(ops, P, st, kind, i, S: Structure):
    """False only if the bounding circles show a clearance of at least CLEARANCE_CAP (no sqrt)."""
    ob = _obstacle(P, kind, i)
    cx, cy, r = robot_circle(ops, P, st, S)
    dx, dy = cx - ob.cx, cy - ob.cy
    reach = CLEARANCE_CAP + r + _obstacle_radius(ops, ob, kind)
    return dx * dx + dy * dy < reach * reach


def plant_step(ops, P, st: dict, S: Structure, clearances=None, trace: dict | None = None) -> dict:
    """Wheels, contact, metrics and motion over one physics step.

    ``clearances`` (one per obstacle slot, at the current true pose) may be
    given by the caller; otherwise they are computed exactly here.
    """
    if clearances is None:
        clearances = [obstacle_clearance(ops, P, st, kind, i, S) for kind, i in obstacle_slots(S)]
    new = dict(st)
    t = time_of(ops, P, st)
    dtp = P.dtp
    x, y, c, s = st["x"], st["y"], st["c"], st["s"]

    # Wheels: the newest command that has arrived, through each wheel's lag.
    vr_t, vl_t = _newest(ops, st, "cq_", CMD_PAYLOAD, S.q_cmd, t)
    if S.lag:
        wr = st["wr"] + P.lag_alpha * (vr_t - st["wr"])
        wl = st["wl"] + P.lag_alpha * (vl_t - st["wl"])
    else:
        wr, wl = vr_t, vl_t
    u_e = 0.5 * (wr + wl)  # what the encoders measure
    w_e = (wr - wl) * P.inv_track
    if S.odometry:
        gr = wr * P.scale_r * (1.0 - P.slip_r - st["sr"])
        gl = wl * P.scale_l * (1.0 - P.slip_l - st["sl"])
        u_t, w_t = 0.5 * (gr + gl), (gr - gl) * P.inv_track_true
    else:
        u_t, w_t = u_e, w_e

    # Contact at the true pose ends the run there; a diverged run is frozen too.
    act = ops.as_float(t < P.t_stop)
    live = act * (1.0 - st["collided"]) * (1.0 - st["diverged"])
    if clearances:
        clr = clearances[0]
        for d in clearances[1:]:
            clr = ops.fmin(clr, d)
        new["clear_min"] = ops.fmin(st["clear_min"], ops.where(live > 0.5, clr, BIG_RANGE))
        hit = live * ops.as_float(clr < 0.0)
        new["t_col"] = st["t_col"] + hit * t
        new["x_col"] = st["x_col"] + hit * x
        new["y_col"] = st["y_col"] + hit * y
        new["collided"] = ops.fmax(st["collided"], hit)
        live = live * (1.0 - hit)
    else:
        clr = x * 0.0 + BIG_RANGE

    # Metrics of the instant t (the wheels then act over [t, t + dtp)), against the reference on its clock.
    if S.wait:
        runs = reference_runs(ops, P, st["t_wait"], st["mode"])
        rate = reference_rate(ops, P, runs)
        t_ref = t - st["t_lost"]
    else:
        t_ref = t
    hd = []
    for ax in "xy":
        hd.append(getattr(P, f"p0_{ax}") + getattr(P, f"v_{ax}") * t_ref + getattr(P, f"A_{ax}") * st[f"C_{ax}"])
    if S.path:  # (one look-up at the path parameter: the position here, du/dt for its step below)
        at_ru = pathref.local(ops, _path_view(P, S), st["ru"])
        hd, _ = _with_path(ops, P, S, hd, None, st["ru"], 1.0, at=at_ru)
    ex, ey = hd[0] - (x + P.a * c), hd[1] - (y + P.a * s)
    e2 = ex * ex + ey * ey
    en = ops.sqrt(e2)
    wdt = live * dtp
    new["ise_x"] = st["ise_x"] + wdt * (ex * ex)
    new["ise_y"] = st["ise_y"] + wdt * (ey * ey)
    calm = settled(ops, st["t_wait"])
    new["ise_tr"] = st["ise_tr"] + wdt * calm * e2
    if S.wait:
        new["t_lost"] = st["t_lost"] + live * dtp * (1.0 - rate)
    new["path_r"] = st["path_r"] + wdt * ops.fabs(u_t)
    # Rejoined: back within REJOIN_RADIUS after an episode, not avoiding; the longest time it took.
    rj = st["rj_on"] * live
    back = rj * (1.0 - st["mode"]) * ops.as_float(en < REJOIN_RADIUS)
    cur = st["rj_cur"] + rj * dtp
    new["rj_max"] = ops.where(back > 0.5, ops.fmax(st["rj_max"], st["rj_cur"]), st["rj_max"])
    new["rj_cur"] = ops.where(back > 0.5, 0.0, cur)
    new["rj_on"] = st["rj_on"] * (1.0 - back)
    if S.odometry:
        xo, yo, co, so = odometry_pose(st, S)
        eox, eoy = hd[0] - (xo + P.a * co), hd[1] - (yo + P.a * so)
        new["ise_ox"] = st["ise_ox"] + wdt * (eox * eox)
        new["ise_oy"] = st["ise_oy"] + wdt * (eoy * eoy)
    new["iae"] = st["iae"] + wdt * en
    new["itae"] = st["itae"] + wdt * (t * en)
    new["emax"] = ops.fmax(st["emax"], live * en)
    sdt = wdt * ops.as_float(t >= P.settle_from)
    new["ss_sq"] = st["ss_sq"] + sdt * e2
    new["ss_t"] = st["ss_t"] + sdt
    new["effort"] = st["effort"] + wdt * (u_e * u_e + w_e * w_e)
    started = live * ops.as_float(st["kp"] > 0.5)
    new["tv_u"] = st["tv_u"] + started * ops.fabs(u_e - st["up"])
    new["tv_w"] = st["tv_w"] + started * ops.fabs(w_e - st["wp"])
    new["up"], new["wp"] = u_e, w_e
    new["wr"], new["wl"] = wr, wl

    # Motion: the true pose with the true wheels, odometry with the nominal ones.
    moving = live > 0.5
    xn, yn, cn, sn = integrate_arc(ops, x, y, c, s, u_t, w_t, dtp, terms=S.arc_terms)
    new.update({"x": ops.where(moving, xn, x), "y": ops.where(moving, yn, y),
                "c": ops.where(moving, cn, c), "s": ops.where(moving, sn, s)})
    if S.odometry:
        xo, yo, co, so = st["xo"], st["yo"], st["co"], st["so"]
        a1, a2, a3, a4 = integrate_arc(ops, xo, yo, co, so, u_e, w_e, dtp, terms=S.arc_terms)
        new.update({"xo": ops.where(moving, a1, xo), "yo": ops.where(moving, a2, yo),
                    "co": ops.where(moving, a3, co), "so": ops.where(moving, a4, so)})
    # Divergence: the first non-finite pose, velocity or integral is flagged with its time.
    bad = live * (1.0 - ops.as_float(ops.isfinite(xn + yn + cn + sn + wr + wl + st["ix"] + st["iy"])))
    new["t_div"] = st["t_div"] + bad * t
    new["diverged"] = ops.fmax(st["diverged"], bad)

    # Oscillators advance by one physics step (at the slower rate while the reference waits).
    for ax in "xy":
        Cq, Sq = st[f"C_{ax}"], st[f"S_{ax}"]
        rc, rs = getattr(P, f"rc_{ax}"), getattr(P, f"rs_{ax}")
        if S.wait:
            rc = ops.where(runs > 0.5, rc, getattr(P, f"rcw_{ax}"))
            rs = ops.where(runs > 0.5, rs, getattr(P, f"rsw_{ax}"))
        new[f"C_{ax}"] = Cq * rc - Sq * rs
        new[f"S_{ax}"] = Sq * rc + Cq * rs
    if S.path:  # the path parameter moves on at the reference clock's rate
        new["ru"] = pathref.advance(ops, _path_view(P, S), st["ru"], dtp, rate if S.wait else 1.0, k=at_ru[2])
    new["kp"] = st["kp"] + 1.0
    new["kc"], _ = _count(ops, st["kc"], P.n_ctrl)
    new["ko"], _ = _count(ops, st["ko"], P.n_odom)
    new["ks"], wrap = _count(ops, st["ks"], P.n_scan)
    new["rr"] = st["rr"] + ops.as_float(wrap)
    if S.rolling:
        ac, as_ = st["wa_c"], st["wa_s"]
        new["wa_c"] = ops.where(wrap, P.wa0_c, ac * P.wrot_c - as_ * P.wrot_s)
        new["wa_s"] = ops.where(wrap, P.wa0_s, as_ * P.wrot_c + ac * P.wrot_s)
    for j, (kind, i) in enumerate(obstacle_slots(S)):
        new[f"near{j}"] = ops.as_float(may_be_near(ops, P, new, kind, i, S))

    if trace is not None:
        for key, val in (("t", t), ("x", x), ("y", y), ("c", c), ("s", s), ("hx", x + P.a * c),
                         ("hy", y + P.a * s), ("hdx", hd[0]), ("hdy", hd[1]), ("ex", ex), ("ey", ey),
                         ("u", u_e), ("w", w_e), ("clearance", clr)):
            trace[key] = val
    return new


def scan_features_now(ops, P, st, S: Structure):
    """Features of this step's beams over every obstacle, computed exactly (no switches): the reference."""
    if not S.avoidance:
        return FAR_FEATURES
    windows = [None] if S.rolling else list(S.windows)
    acc = None
    now = scan_now(ops, P, st, S)
    for w in windows:
        if S.raycast:
            seen = [True] * (S.n_box + S.n_circle)
            f = window_raycast(ops, P, st, S, seen, w)
        else:
            f = None
            for kind, i in obstacle_slots(S):
                f = combine_features(ops, f, obstacle_window_features(ops, P, st, S, kind, i, w))
        if f is not None:
            acc = combine_features(ops, acc, f)
    if acc is None:
        zero = st["x"] * 0.0
        return (zero + BIG_RANGE, zero, zero, zero)
    # Outside scan instants (snapshot) this step takes no beams.
    return tuple(ops.where(now, v, v0) for v, v0 in zip(acc, FAR_FEATURES))


def physics_step(ops, P, st: dict, S: Structure, skip_law: bool = False, skip_scan: bool = False) -> dict:
    """One physics step, everything computed (the numpy engine and the scalar reference).

    ``skip_law``, ``skip_scan``: no rollout is at a control instant, or takes
    beams at this step (the caller knows), so that part is not evaluated; the
    result is the same.
    """
    feats = FAR_FEATURES if skip_scan else scan_features_now(ops, P, st, S)
    st1 = sensor_events(ops, P, st, S, feats)
    if not skip_law:
        ctrl = control_now(ops, P, st1)
        st2c = control_event(ops, P, st1, S)
        st1 = {k: ops.where(ctrl, st2c[k], v) if st2c[k] is not v else v for k, v in st1.items()}
    return plant_step(ops, P, st1, S)


#: Columns of a trace, sampled at the control instants.
TRACE_KEYS = ("t", "x", "y", "c", "s", "hx", "hy", "hdx", "hdy", "ex", "ey", "u", "w", "u_cmd", "w_cmd",
              "mode", "sx", "sy", "d_near", "clearance", "xo", "yo", "co", "so", "tau", "t_ref")


def trace_row(P, S: Structure, before: dict, after: dict) -> dict:
    """Trace columns of a control instant from the states before and after its physics step (numpy).

    ``u``, ``w``: the wheels' velocities over the step; ``u_cmd``, ``w_cmd``: the
    law's command; ``sx``, ``sy``: its sliding surface; ``d_near``: the nearest
    front return it read; ``clearance``: of the true pose at the instant.
    """
    ops = NP
    t = before["kp"] * P.dtp
    x, y, c, s = before["x"], before["y"], before["c"], before["s"]
    t_ref = t - before["t_lost"]
    hd = [getattr(P, f"p0_{ax}") + getattr(P, f"v_{ax}") * t_ref + getattr(P, f"A_{ax}") * before[f"C_{ax}"]
          for ax in "xy"]
    if S.path:
        hd, _ = _with_path(ops, P, S, hd, None, before["ru"], 1.0)
    hx, hy = x + P.a * c, y + P.a * s
    clr = [obstacle_clearance(ops, P, before, kind, i, S) for kind, i in obstacle_slots(S)]
    xo, yo, co, so = odometry_pose(before, S)
    row = {"t": t, "x": x, "y": y, "c": c, "s": s, "hx": hx, "hy": hy, "hdx": hd[0], "hdy": hd[1],
           "ex": hd[0] - hx, "ey": hd[1] - hy, "u": after["up"], "w": after["wp"],
           "u_cmd": after["u_cmd"], "w_cmd": after["w_cmd"], "mode": after["mode"],
           "sx": P.lp * after["epx"] + P.li * after["ix"] + P.ld * after["dpx"],
           "sy": P.lp * after["epy"] + P.li * after["iy"] + P.ld * after["dpy"],
           "d_near": after["d_seen"], "clearance": np.minimum.reduce(clr) if clr else x * 0.0 + BIG_RANGE,
           "xo": xo, "yo": yo, "co": co, "so": so, "tau": after["t_prev"], "t_ref": t_ref}
    return {k: np.array(np.broadcast_to(v, np.shape(x)), dtype=float) for k, v in row.items()}
