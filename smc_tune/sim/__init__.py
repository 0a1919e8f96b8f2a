"""Batch simulator: B gain vectors x M scenarios in one call.

>>> from smc_tune.sim import simulate
>>> res = simulate([[1.0, 0.5, 1e-6, 0.1]], ["paper_circle_free"], engine="numpy")
>>> res.metrics["ise"].shape
(1, 1)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..controller import Gains
from ..errors import InputError
from ..scenario import load_scenario
from .engines import CasadiEngine, NumpyEngine
from .model import CLEARANCE_CAP, METRICS, Layout, SimConfig, Structure

DIVERGED_VALUE = 1.0e12
"""Finite stand-in for a metric that a diverged rollout made non-finite."""

__all__ = ["simulate", "Simulator", "DIVERGED_VALUE", "BatchResult", "SimConfig", "METRICS", "metric_docs"]

#: What each metric means (units in brackets).
metric_docs = {
    "ise": "integral square error int |e|^2 dt [m^2 s]",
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
    "collided": "1 if the footprint touched an obstacle",
    "collision_time": "time of the first contact [s] (NaN: none)",
    "collision_x": "axle x at the first contact [m] (NaN: none)",
    "collision_y": "axle y at the first contact [m] (NaN: none)",
    "min_clearance": f"smallest footprint-obstacle distance [m], exact below {CLEARANCE_CAP} m "
                     f"and reported as {CLEARANCE_CAP} when farther (or no obstacle)",
    "time_avoiding": "time the avoidance rule was in command [s]",
    "n_avoid": "number of avoidance episodes",
    "diverged": "1 if the state became non-finite (the rollout was frozen there)",
    "divergence_time": "time of divergence [s] (NaN: none)",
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
        Control periods simulated per rollout (the longest scenario).
    traces : dict of str -> ndarray (B, M, n_steps), or None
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


def _finalize(layout: Layout, Z: np.ndarray, B: int, M: int, t_scale: float) -> dict:
    st = {n: Z[i].reshape(B, M) for i, n in enumerate(layout.state)}
    out = {}
    out["ise_x"], out["ise_y"] = st["ise_x"], st["ise_y"]
    out["ise"] = st["ise_x"] + st["ise_y"]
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
    out = {k: np.array(out[k], dtype=float) for k in METRICS}
    # A rollout that diverged keeps its flag; its metrics are made finite
    # (DIVERGED_VALUE) so that no average is poisoned.
    for k, v in out.items():
        if k in ("collision_time", "collision_x", "collision_y", "divergence_time"):
            continue
        bad = div & ~np.isfinite(v)
        v[bad] = DIVERGED_VALUE
        v[~np.isfinite(v)] = DIVERGED_VALUE
    return out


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


def geometric_lidar_ok(cfg: SimConfig) -> bool:
    """Whether the exact geometric LiDAR query covers this configuration."""
    return cfg.lidar.noise_sigma == 0 and cfg.controller.avoidance.sector_deg <= 180.0


class Simulator:
    """A prepared batch simulator for a fixed configuration and scenario list.

    Repeated calls (an optimizer's evaluations) skip the set-up that
    :func:`simulate` does each time: scenarios are loaded, the layout and the
    compiled kernel are made once.

    Parameters are those of :func:`simulate`.
    """

    def __init__(self, scenarios, config: SimConfig | None = None, *, engine: str = "auto",
                 lidar: str = "auto", n_threads: int = 2, seed: int = 0):
        cfg = config or SimConfig()
        scs = [load_scenario(s) for s in (scenarios if isinstance(scenarios, (list, tuple)) else [scenarios])]
        if not scs:
            raise InputError("no scenarios to simulate")
        n_box = max(sum(o.kind == "box" for o in sc.obstacle_list()) for sc in scs)
        n_circ = max(sum(o.kind == "circle" for o in sc.obstacle_list()) for sc in scs)
        self.config, self.scenarios, self.seed = cfg, scs, seed
        self.layout = Layout(Structure.of(cfg, n_box, n_circ))
        self.n_steps = max(int(round(sc.duration * cfg.controller.control_rate)) for sc in scs)
        geo_ok = geometric_lidar_ok(cfg)
        if lidar == "auto":
            lidar = "geometric" if geo_ok else "raycast"
        if lidar not in ("geometric", "raycast"):
            raise InputError(f"lidar must be 'auto', 'geometric' or 'raycast', got {lidar!r}")
        if lidar == "geometric" and not geo_ok:
            raise InputError("the geometric LiDAR query needs noise_sigma = 0 and a sector <= 180 deg; "
                             "use lidar='raycast'")
        if engine == "auto":
            engine = "casadi" if lidar == "geometric" else "numpy"
        if engine not in ("numpy", "casadi"):
            raise InputError(f"engine must be 'auto', 'numpy' or 'casadi', got {engine!r}")
        if engine == "casadi" and lidar != "geometric":
            raise InputError("the compiled engine sees obstacles geometrically; use engine='numpy'")
        self.engine_name, self.lidar = engine, lidar
        self.n_threads = n_threads
        self._engine = None

    @property
    def names(self) -> tuple:
        return tuple(sc.name for sc in self.scenarios)

    def _get_engine(self, traces: bool):
        if traces or self.engine_name == "numpy":
            return NumpyEngine(self.layout, lidar=self.lidar)
        if self._engine is None:
            self._engine = CasadiEngine(self.layout, n_threads=self.n_threads)
        return self._engine

    def run(self, gains, *, overrides: dict | None = None, traces: bool = False,
            progress=None) -> BatchResult:
        """Simulate gain rows ``(B, 4)`` on every scenario."""
        G = _as_gain_matrix(gains)
        B, M = G.shape[0], len(self.scenarios)
        L = self.layout
        try:
            Pm = L.param_matrix(G, self.config, self.scenarios, overrides)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        Z0 = L.initial_state(self.scenarios, B)
        t0 = time.perf_counter()
        eng = self._get_engine(traces)
        tr = None
        if isinstance(eng, NumpyEngine):
            out = eng.run(Z0, Pm, self.n_steps, cfg=self.config, scenarios=self.scenarios,
                          scen_index=np.tile(np.arange(M), B), noise_seed=self.seed, traces=traces)
            if traces:
                Z, raw = out
                n = self.n_steps
                tr = {k: np.moveaxis(v.reshape(n, B, M), 0, -1) for k, v in raw.items()}
                tr["psi"] = np.arctan2(tr["s"], tr["c"])
            else:
                Z = out
            if progress is not None:
                progress(self.n_steps)
        else:
            Z = eng.run(Z0, Pm, self.n_steps, progress=progress)
        wall = time.perf_counter() - t0
        return BatchResult(gains=G, scenarios=self.names, metrics=_finalize(L, Z, B, M, self.config.dt),
                           engine=eng.name, wall_time=wall, n_steps=self.n_steps, traces=tr)

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_engine"] = None  # compiled functions are reloaded (from the disk cache) per process
        return d


def simulate(gains, scenarios, config: SimConfig | None = None, *, engine: str = "auto",
             lidar: str = "auto", traces: bool = False, seed: int = 0, n_threads: int = 2,
             progress=None, overrides: dict | None = None) -> BatchResult:
    """Roll out every gain vector on every scenario.

    Parameters
    ----------
    gains : array (B, 4) or list of Gains
        Rows ``(lambda_p, lambda_i, lambda_d, k)``.  They are simulated as
        given (the optimizers enforce the root condition; the simulator just
        reports what happens).
    scenarios : list of Scenario or names/paths
    config : SimConfig, optional
        Robot, LiDAR and controller settings (defaults: the paper's).
    engine : {'auto', 'numpy', 'casadi'}
        ``auto`` takes the compiled engine when it covers the request (no
        traces, no range noise, sector <= 180 deg), else numpy.
    lidar : {'auto', 'geometric', 'raycast'}
        How the numpy engine sees obstacles (the compiled one is always geometric).
    traces : bool
        Record per-step traces (numpy engine).
    seed : int
        Seed of every random effect (range noise); the same call gives the same numbers.
    n_threads : int
        Threads of the compiled engine.
    progress : callable, optional
        Called with the number of control periods just simulated.
    overrides : dict, optional
        Per-row values of avoidance settings (see
        :data:`smc_tune.sim.model.TUNABLE`), each an array of B numbers.

    Returns
    -------
    BatchResult
    """
    if engine == "casadi" and traces:
        raise InputError("the compiled engine records no traces; use engine='numpy'")
    if engine == "auto" and traces:
        engine = "numpy"
    sim = Simulator(scenarios, config, engine=engine, lidar=lidar, n_threads=n_threads, seed=seed)
    return sim.run(gains, overrides=overrides, traces=traces, progress=progress)
