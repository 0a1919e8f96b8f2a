"""Batch simulator: B gain vectors x M scenarios in one call.

>>> from smc_tune.sim import simulate
>>> res = simulate([[1.0, 0.5, 1e-6, 0.1]], ["paper_circle_free"])
>>> res.metrics["ise"].shape
(1, 1)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..model.family import case_columns
from ..model.scenario import load_scenario
from ..runtime.records import Gains
from .engines import CasadiEngine, NumpyEngine, StopRule
from .layout import CLEARANCE_CAP, DETOUR_FAR, MAX_STEPS, METRICS, Layout, SimConfig, Structure

DIVERGED_VALUE = 1.0e12
"""Finite stand-in for a metric that a diverged rollout made non-finite."""

__all__ = ["simulate", "default_config", "DEFAULT_PROFILE", "Simulator", "StopRule", "DIVERGED_VALUE", "BatchResult", "SimConfig", "METRICS", "metric_docs",
           "reference_lengths"]

#: What each metric means (units in brackets).
metric_docs = {
    "ise": "integral square error int |e|^2 dt of the true pose [m^2 s] (NaN: the run touched an obstacle)",
    "ise_odom": "the same ISE of the odometry pose, what the robot believes [m^2 s]",
    "ise_x": "int e_x^2 dt [m^2 s]",
    "ise_y": "int e_y^2 dt [m^2 s]",
    "iae": "int |e| dt [m s]",
    "itae": "int t |e| dt [m s^2]",
    "max_error": "max |e| [m]",
    "ss_rms": "RMS of |e| after the scenario's settle_time [m]",
    "effort": "int (u^2 + w^2) dt of the applied velocities [mixed SI]",
    "tv_u": "total variation of the applied u [m/s]",
    "tv_w": "total variation of the applied w [rad/s]",
    "chattering": "tv_u + tv_w",
    "collided": "1 if the footprint touched an obstacle (the run stops there; tracking metrics are NaN)",
    "collision_time": "time of the first contact [s] (NaN: none)",
    "collision_x": "axle x at the first contact [m] (NaN: none)",
    "collision_y": "axle y at the first contact [m] (NaN: none)",
    "min_clearance": f"smallest footprint-obstacle distance [m], exact below {CLEARANCE_CAP} m "
                     f"and reported as {CLEARANCE_CAP} when farther (or no obstacle)",
    "time_avoiding": "time the avoidance rule was in command [s]",
    "n_avoid": "number of avoidance episodes",
    "diverged": "1 if the state became non-finite (the rollout is frozen there)",
    "divergence_time": "time of divergence [s] (NaN: none)",
    "ise_track": "the ISE counted only where the tracking is settled: outside every avoidance episode and "
                 "its settle_time after [m^2 s]",
    "time_lost": "time the reference's clock held (a reference that waits; 0 for one that runs) [s]",
    "progress": "share of the path's own clock the reference reached: 1 - time_lost / duration",
    "extra_path": "path driven by the axle less the path the reference travelled [m]",
    "rejoin_time": "longest time from the end of an avoidance episode until the tracked point is back within "
                   "5 cm of the reference (to the end of the run if never) [s]",
    "w_switches": "sign changes of the commanded w between commands of at least 0.01 rad/s (the firmware's "
                  "resolution: a smaller w is 0 on the robot)",
    "contour_ise": "int d^2 dt at the control instants, d the tracked point's distance from the path (the "
                   "contour or cross-track error: from the nearest point of the path, not the moving reference) "
                   "[m^2 s]",
    "contour_max": "largest distance of the tracked point from the path at a control instant [m]",
    "detours": "detours: from the start of an avoidance episode until the rule has released and the tracked "
               "point is back within 5 cm of the path (the episodes inside one count once)",
    "detours_wide": f"detours that took the tracked point farther than {DETOUR_FAR} m from the path",
    "detours_looped": "detours in which the robot turned a full turn (2 pi) more than the path's tangent: a loop",
    "detour_distance": "largest distance of the tracked point from the path in any detour [m] (0: none)",
}


@dataclass(frozen=True)
class BatchResult:
    """Metrics of ``B x M`` rollouts (immutable).

    Attributes
    ----------
    gains : ndarray (B, 4)
        The gain vectors, rows of ``(lambda_p, lambda_i, lambda_d, k)``.
    scenarios : tuple of str
        Scenario names, the M columns.
    metrics : dict of str -> ndarray (B, M)
        See :data:`metric_docs`.
    engine : str
        ``numpy`` or ``casadi``.
    wall_time : float
        Seconds spent in the engine.
    n_steps : int
        Physics steps simulated per rollout (the longest case).
    traces : dict of str -> ndarray (B, M, n_control), or None
        Sampled at the control instants.
    """

    gains: np.ndarray
    scenarios: tuple
    metrics: dict
    engine: str
    wall_time: float
    n_steps: int
    traces: dict | None = field(default=None, repr=False)

    def row(self, b: int = 0, m: int = 0) -> dict:
        """Metrics of one rollout as plain floats."""
        return {k: float(v[b, m]) for k, v in self.metrics.items()}

    def to_json_dict(self, b: int = 0, m: int = 0) -> dict:
        """One rollout's metrics with NaN as None (valid JSON)."""
        return {k: (None if not math.isfinite(v) else v) for k, v in self.row(b, m).items()}


#: Metrics that score the tracking; a rollout that touched an obstacle has none (NaN).
TRACKING_METRICS = ("ise", "ise_x", "ise_y", "ise_odom", "iae", "itae", "max_error", "ss_rms", "effort", "tv_u",
                    "tv_w", "chattering", "ise_track", "extra_path", "rejoin_time", "w_switches", "contour_ise",
                    "contour_max")


def _finalize(layout: Layout, Z: np.ndarray, B: int, M: int, durations, ref_lengths=None) -> dict:
    st = {n: Z[i].reshape(B, M) for i, n in enumerate(layout.state)}
    durations = np.asarray(durations, dtype=float)
    out = {}
    out["ise_x"], out["ise_y"] = st["ise_x"], st["ise_y"]
    out["ise"] = st["ise_x"] + st["ise_y"]
    out["ise_odom"] = st["ise_ox"] + st["ise_oy"] if layout.S.odometry else out["ise"]
    out["iae"], out["itae"], out["max_error"] = st["iae"], st["itae"], st["emax"]
    out["ss_rms"] = np.sqrt(st["ss_sq"] / np.maximum(st["ss_t"], 1e-300))
    out["effort"], out["tv_u"], out["tv_w"] = st["effort"], st["tv_u"], st["tv_w"]
    out["chattering"] = st["tv_u"] + st["tv_w"]
    col = st["collided"] > 0.5
    out["collided"] = col.astype(float)
    out["collision_time"] = np.where(col, st["t_col"], np.nan)
    out["collision_x"] = np.where(col, st["x_col"], np.nan)
    out["collision_y"] = np.where(col, st["y_col"], np.nan)
    out["min_clearance"] = np.minimum(st["clear_min"], CLEARANCE_CAP)
    out["time_avoiding"], out["n_avoid"] = st["t_avoid"], st["n_avoid"]
    div = st["diverged"] > 0.5
    out["diverged"] = div.astype(float)
    out["divergence_time"] = np.where(div, st["t_div"], np.nan)
    out["ise_track"], out["time_lost"] = st["ise_tr"], st["t_lost"]
    out["progress"] = 1.0 - st["t_lost"] / np.maximum(durations[None, :], 1e-300)
    out["extra_path"] = st["path_r"] - ref_lengths(st["t_lost"]) if ref_lengths is not None else np.nan * st["path_r"]
    out["rejoin_time"] = np.maximum(st["rj_max"], st["rj_cur"])
    out["w_switches"] = st["w_sw"]
    out["contour_ise"], out["contour_max"] = st["xte_sq"], st["xte_mx"]
    out["detours"], out["detours_wide"], out["detours_looped"] = st["n_det"], st["n_far"], st["n_loop"]
    out["detour_distance"] = st["det_mx"]
    out = {k: np.array(out[k], dtype=float) for k in METRICS}
    # A rollout that diverged keeps its flag; its metrics are made finite
    # (DIVERGED_VALUE) so that no average is poisoned.
    for k, v in out.items():
        if k in ("collision_time", "collision_x", "collision_y", "divergence_time"):
            continue
        v[~np.isfinite(v)] = DIVERGED_VALUE
    # A rollout that touched an obstacle stopped there: it has a contact, not a tracking score.
    for k in TRACKING_METRICS:
        out[k][col & ~div] = np.nan
    return out


def reference_lengths(scenarios, rates) -> callable:
    """``t_lost (B, M) -> (B, M)``: the length of each case's reference up to the clock it reached (its duration
    less the time it lost waiting), by the trapezoid rule on its physics grid of ``rates`` [Hz] (a property of the
    path, not of the run: computed here once, not in the kernel)."""
    grids = []
    for sc, f in zip(scenarios, rates):
        n = max(2, int(round(sc.duration * f)) + 1)
        t = np.linspace(0.0, sc.duration, n)
        _, vd = sc.reference_at(t)
        speed = np.hypot(vd[0], vd[1])
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
        grids.append((t, cum, sc.duration))

    def lengths(t_lost):
        out = np.empty_like(np.asarray(t_lost, dtype=float))
        for m, (t, cum, dur) in enumerate(grids):
            out[:, m] = np.interp(dur - t_lost[:, m], t, cum)
        return out

    return lengths


def _as_gain_matrix(gains) -> np.ndarray:
    if isinstance(gains, Gains):
        gains = [gains.as_array()]
    G = np.atleast_2d(np.asarray(
        [g.as_array() if isinstance(g, Gains) else g for g in gains], dtype=float))
    if G.ndim != 2 or G.shape[1] != 4:
        raise InputError(f"gains must have shape (B, 4), got {G.shape}")
    if not np.all(np.isfinite(G)):
        raise InputError("gains must be finite")
    return G


class Simulator:
    """A prepared batch simulator for a fixed configuration and list of cases.

    Repeated calls (an optimizer's evaluations) skip the set-up that
    :func:`simulate` does each time: scenarios are loaded, the layout and the
    compiled kernel are made once.

    Parameters are those of :func:`simulate`; besides, ``plants`` gives each
    scenario (each case) its own :class:`~smc_tune.model.plant.PlantConfig` (default:
    ``config.plant`` for all) and ``keys`` the key of its random draws
    (default: a hash of its name), so that every gain vector meets the same draws; ``waiting`` compiles the
    kernel for a reference that waits even when ``config`` has none (a search that sets it per candidate).
    """

    @classmethod
    def of_cases(cls, cases, config: SimConfig | None = None, **kw) -> "Simulator":
        """A simulator over :class:`~smc_tune.model.family.Case` objects (their scenarios, plants and keys)."""
        return cls(config=config, **case_columns(cases), **kw)

    def __init__(self, scenarios, config: SimConfig | None = None, *, engine: str = "auto",
                 n_threads: int = 2, seed: int = 0, plants=None, keys=None, lidar: str = "auto",
                 waiting: bool = False):
        cfg = config or SimConfig()
        scs = [load_scenario(s) for s in (scenarios if isinstance(scenarios, (list, tuple)) else [scenarios])]
        if not scs:
            raise InputError("no scenarios to simulate")
        if plants is not None and len(plants) != len(scs):
            raise InputError(f"{len(plants)} plants for {len(scs)} scenarios: give one per scenario")
        if keys is not None and len(keys) != len(scs):
            raise InputError(f"{len(keys)} random keys for {len(scs)} scenarios: give one per scenario")
        if not (isinstance(seed, (int, np.integer)) and 0 <= seed < 2**26):
            raise InputError(f"seed must be a whole number in [0, 2**26), got {seed!r}")
        n_box = max(sum(o.kind == "box" for o in sc.obstacle_list()) for sc in scs)
        n_circ = max(sum(o.kind == "circle" for o in sc.obstacle_list()) for sc in scs)
        self.config, self.scenarios, self.seed = cfg, scs, int(seed)
        self.plants = list(plants) if plants is not None else None
        self.keys = list(keys) if keys is not None else None
        try:
            self.layout = Layout(Structure.of(cfg, n_box, n_circ, self.plants, lidar=lidar, waiting=waiting,
                                              path=path_slots(scs)))
        except ValueError as exc:
            raise InputError(str(exc)) from None
        pl = self.plants or [cfg.plant]
        rates = [p.physics_hz(cfg.controller.control_rate) for p in pl] * (len(scs) if not self.plants else 1)
        self.n_steps = max(int(round(sc.duration * f)) for sc, f in zip(scs, rates))
        if self.n_steps > MAX_STEPS:
            sc, f = max(zip(scs, rates), key=lambda p: p[0].duration * p[1])
            raise InputError(f"a rollout of {sc.name} would take {self.n_steps:,} physics steps ({sc.duration:g} s "
                             f"at {f:g} Hz; limit {MAX_STEPS:,}): lower the control or physics rate, or the "
                             f"duration")
        self.physics_rates = sorted(set(rates))
        if engine == "auto":
            engine = "casadi"
        if engine not in ("numpy", "casadi"):
            raise InputError(f"engine must be 'auto', 'numpy' or 'casadi', got {engine!r}")
        self.engine_name = engine
        self.n_threads = n_threads
        self._engine = None
        self._ref_lengths = None

    @property
    def names(self) -> tuple:
        """The cases' scenario names, in the order of the metrics' columns."""
        return tuple(sc.name for sc in self.scenarios)

    def _get_engine(self, traces: bool):
        if self.engine_name == "numpy":
            return NumpyEngine(self.layout)
        if self._engine is None:
            self._engine = CasadiEngine(self.layout, n_threads=self.n_threads)
        return self._engine

    def run(self, gains, *, overrides: dict | None = None, traces: bool = False,
            progress=None, stop_after_contacts: int | None = None, stop: StopRule | None = None,
            trace_every_step: bool = False) -> BatchResult:
        """Simulate gain rows ``(B, 4)`` on every case (with ``traces``: sampled at the control instants, or
        at every physics step with ``trace_every_step``, as :mod:`smc_tune.recordings.record` records a run).

        With ``stop`` (a :class:`StopRule`), once a gain row is certainly
        infeasible (more contacts than allowed, a clearance, smoothness or
        divergence test already failed) its other rollouts end (checked every
        500 physics steps, so the outcome depends on that row alone): a search
        that only needs to know the row is infeasible saves their cost.  Those
        rollouts are marked in the metric ``stopped`` and their metrics are
        partial.  ``stop_after_contacts = k`` is ``StopRule(allowed=k)``.
        """
        G = _as_gain_matrix(gains)
        B, M = G.shape[0], len(self.scenarios)
        L = self.layout
        try:
            Pm = L.param_matrix(G, self.config, self.scenarios, overrides, plants=self.plants, keys=self.keys,
                                seed=self.seed)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        Z0 = L.initial_state(self.scenarios, B, self.config, self.plants)
        t0 = time.perf_counter()
        eng = self._get_engine(traces)
        tr = None
        try:
            if traces:
                every = 1 if trace_every_step else None
                Z, raw = (eng.run(Z0, Pm, self.n_steps, traces=True, every=every) if isinstance(eng, NumpyEngine)
                          else eng.run_traced(Z0, Pm, self.n_steps, every))
                n = next(iter(raw.values())).shape[0]
                tr = {k: np.moveaxis(v.reshape(n, B, M), 0, -1) for k, v in raw.items()}
                tr["psi"] = np.arctan2(tr["s"], tr["c"])
                tr["psio"] = np.arctan2(tr["so"], tr["co"])
            else:
                if stop is None and stop_after_contacts is not None:
                    stop = StopRule(allowed=int(stop_after_contacts))
                groups = None if stop is None else (B, M, stop)
                Z = eng.run(Z0, Pm, self.n_steps, progress=progress, stop_groups=groups)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        wall = time.perf_counter() - t0
        if self._ref_lengths is None:
            rates = [p.physics_hz(self.config.controller.control_rate) for p in (self.plants or [self.config.plant] * M)]
            self._ref_lengths = reference_lengths(self.scenarios, rates)
        metrics = _finalize(L, Z, B, M, [sc.duration for sc in self.scenarios], self._ref_lengths)
        if stop is not None and not traces:
            metrics["stopped"] = eng.stopped.reshape(B, M).astype(float)
            metrics["raced"] = eng.raced.reshape(B, M).astype(float)
            metrics["time_run"] = (Z[L.si["kp"]] * Pm[L.pi["dtp"]]).reshape(B, M)
        return BatchResult(gains=G, scenarios=self.names, metrics=metrics,
                           engine=eng.name, wall_time=wall, n_steps=self.n_steps, traces=tr)

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_engine"] = None  # compiled functions are reloaded (from the disk cache) per process
        d["_ref_lengths"] = None  # (a closure: made again where it is needed)
        return d


def path_slots(scenarios) -> int:
    """Spline segment slots the batch's path references need (0: none has one); a power of two at least 4, so
    that batches of paths of similar lengths share a kernel."""
    n = max((sc.path.n_segments for sc in scenarios if sc.path is not None), default=0)
    if n == 0:
        return 0
    q = 4
    while q < n:
        q *= 2
    return q


#: The plant profile :func:`simulate` and ``smc-tune simulate`` use when given none.
DEFAULT_PROFILE = "burger"


def default_config() -> SimConfig:
    """The paper's controller on the :data:`DEFAULT_PROFILE` profile: what :func:`simulate` and
    ``smc-tune simulate`` run when told no plant (one default, so that a notebook and the command line agree)."""
    from ..model.plant import load_lidar, load_profile

    return SimConfig(plant=load_profile(DEFAULT_PROFILE), lidar=load_lidar(DEFAULT_PROFILE))


def simulate(gains, scenarios, config: SimConfig | None = None, *, engine: str = "auto",
             traces: bool = False, seed: int = 0, n_threads: int = 2,
             progress=None, overrides: dict | None = None, plants=None, keys=None,
             lidar: str = "auto") -> BatchResult:
    """Roll out every gain vector on every scenario.

    Parameters
    ----------
    gains : array (B, 4) or list of Gains
        Rows ``(lambda_p, lambda_i, lambda_d, k)``.  They are simulated as
        given (the optimizers enforce the root condition; the simulator just
        reports what happens).
    scenarios : list of Scenario or names/paths
    config : SimConfig, optional
        Robot, LiDAR, controller and plant settings.  Default: the paper's controller on the ``burger`` profile
        (its plant and LiDAR), as ``smc-tune simulate`` (:func:`default_config`); ``SimConfig()`` is the
        paper's own reading, the ``ideal`` plant.
    engine : {'auto', 'numpy', 'casadi'}
        ``auto`` takes the compiled engine (traces too).
        Both run every realism option and agree to the last bit.
    traces : bool
        Record traces at the control instants.
    seed : int
        Seed of every random effect (range noise, dropped scans, jitter, slip), a
        whole number below 2**26; the same call gives the same numbers.
    plants, keys : lists, optional
        Per scenario: its plant (:class:`~smc_tune.model.plant.PlantConfig`) and the
        key of its random draws; see :class:`Simulator`.
    lidar : {'auto', 'geometric', 'raycast'}
        How obstacles are seen: the exact geometric query, or every beam cast
        one by one (range noise needs it; ``auto`` picks).  They agree.
    n_threads : int
        Threads of the compiled engine.
    progress : callable, optional
        Called with the number of control periods just simulated.
    overrides : dict, optional
        Per-row values of avoidance settings (see
        :data:`smc_tune.sim.layout.TUNABLE`), each an array of B numbers.

    Returns
    -------
    BatchResult
    """
    sim = Simulator(scenarios, default_config() if config is None else config, engine=engine, n_threads=n_threads,
                    seed=seed, plants=plants, keys=keys, lidar=lidar)
    return sim.run(gains, overrides=overrides, traces=traces, progress=progress)
