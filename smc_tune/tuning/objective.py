"""Objectives: rollouts over a set of cases turned into one number per candidate.

``J(candidate) = aggregate_m cost_m`` with ``cost_m = ISE_m + sum_i w_i metric_{i,m}``
over the cases ``m`` of a set (scenarios, or members of a family, each with its
plant and random draws), and the aggregate ``mean``, ``worst`` (max) or ``cvar``
(the mean of the worst ``1 - alpha`` fraction).

Feasibility is a **chance constraint** over the set: at most ``epsilon`` of the
cases may touch an obstacle (default 0: none), no case may diverge, the
``clearance_quantile`` of the clearances of the collision-free cases must be at
least ``min_clearance``, and, where set, the smoothness limits hold: the total
variation of ``w`` per second driven (``max_tv_w_rate``) and the avoidance
episodes per obstacle met (``max_avoid_per_obstacle``), so that a rule that
toggles at every scan does not win.  A case that touched an obstacle stopped
there and has no tracking score: ``J`` aggregates the collision-free cases only
and is NaN when there are none.  The optimizers see ``penalty * (1 + violation)``
(plus J where it exists) for an infeasible candidate: large, finite, and still
ordered by how badly the constraints are broken -- a contact counts 1 plus the
share of the case it cut off, so a later contact is less bad.  Never inf or NaN.

Objectives are picklable top-level classes so that they cross process
boundaries (joblib, Dask).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model.family import case_columns
from ..model.scenario import scenario_key
from ..runtime.records import N_GAINS
from ..sim import SimConfig, Simulator, StopRule
from .space import SearchSpace

__all__ = ["CostSpec", "Objective", "Evaluation", "Verdict", "aggregate", "judge", "case_costs", "derived_metrics",
           "set_statistics", "quantile", "reference_metrics", "reference_on", "draw_groups"]

#: Metrics an objective may weight (``tv_w_rate`` and ``avoid_per_obstacle`` are derived per case).
#: Base costs a study can name (per-case metrics of the simulator).
COSTS = ("ise", "ise_track", "ise_odom", "iae", "itae", "max_error", "ss_rms", "contour_ise")
WEIGHTABLE = ("effort", "chattering", "time_avoiding", "iae", "itae", "ss_rms", "tv_w_rate", "avoid_per_obstacle",
              "ise", "extra_path", "rejoin_time", "time_lost", "contour_ise", "contour_max", "detour_distance",
              "detours_per_obstacle")


@dataclass(frozen=True)
class CostSpec:
    """How rollouts become a number."""

    cost: str = "ise"
    """base metric per scenario"""
    weights: dict = field(default_factory=dict)
    """extra metric -> weight"""
    aggregate: str = "mean"
    """'mean', 'worst' or 'cvar'"""
    alpha: float = 0.8
    """CVaR level: the mean of the worst (1 - alpha) share of scenarios"""
    min_clearance: float = 0.0
    """the clearance quantile must be at least this [m]"""
    penalty: float = 1.0e3
    """added to J for an infeasible candidate"""
    epsilon: float = 0.0
    """largest share of cases allowed to touch an obstacle (chance constraint)"""
    clearance_quantile: float = 0.0
    """which quantile of the clearances is held to min_clearance (0: the least)"""
    max_tv_w_rate: float | None = None
    """total variation of w per second driven, mean over cases [rad/s^2]"""
    max_avoid_per_obstacle: float | None = None
    """avoidance episodes per obstacle, mean over cases"""
    max_wide_share: float | None = None
    """On the cases with obstacles, the share of detours (an avoidance episode until the tracked point is back
    within 5 cm of the path) that take the tracked point farther than 0.35 m from the path may be at most this
    (0.05: 95 % of detours stay within 0.35 m)"""
    max_looped_share: float | None = None
    """On the cases with obstacles, the share of detours in which the robot turns a full turn beyond the
    path's own (a loop) may be at most this"""
    search_margin: float = 0.0
    """Clearance [m] the search demands beyond ``min_clearance`` on the training set only, so that what
    it finds keeps ``min_clearance`` on cases it has not seen (validation and test are judged without it)."""
    max_track_ratio: float | None = None
    """On every obstacle-free case, the cost may be at most this multiple of the reference controller's (the
    study's baseline, the paper's gains) on the same case, plant and draws: tracking is judged where tracking
    is asked, and a controller that avoids well but tracks worse than the paper's is not a result."""
    max_smooth_ratio: float | None = None
    """On every obstacle-free case, w's total variation per second may be at most this multiple of the
    reference controller's there: chattering measured where w moves for the law alone (on an obstacle case
    the avoidance rule moves it, which ``max_avoid_per_obstacle`` bounds)."""
    stop_clearance: float = 1.0
    """A search ends a candidate's rollouts once its clearance quantile is certainly below this share of
    ``min_clearance`` (1: as soon as the limit is certainly missed, the fastest; 0: never on clearance).  Below
    1, near misses run to the end and keep their score, so that the search can rank them: measured on
    a tracking version of the paper study, 0.5 made both CMA-ES seeds feasible where 1 left one with nothing
    (every near miss stopped at the same point scores the same), at about twice the search time."""
    min_progress: float | None = None
    """On every case, the share of the path's own clock a reference that waits must reach (1 - time_lost /
    duration): a controller that creeps, or waits behind an obstacle for ever, is not a result."""
    max_switch_ratio: float | None = None
    """On every obstacle-free case, the sign switches of w per second may be at most this multiple of the
    reference controller's there (chattering as the count of reversals, beside ``max_smooth_ratio``'s size),
    with ``switch_allowance`` added to the reference's count."""
    switch_allowance: float = 0.0
    """Sign switches of w per run added to the reference controller's before ``max_switch_ratio`` compares:
    the limit is ``switches <= max_switch_ratio * (reference's + switch_allowance)``, so that a few reversals
    where the reference has none (at a goal point, at the start) are not read as chattering."""
    race: bool = False
    """Race a search's candidates on the common random numbers: a candidate whose mean cost so far (the ISE only
    grows) has passed the best feasible one's is stopped, since it can no longer win; the search ranks it by
    its cost extrapolated over the run.  Exact (it never stops a candidate that would have won) with
    ``cost: ise`` or ``ise_track``, ``aggregate: mean``, no ``weights`` and no contact allowed; otherwise it
    does nothing."""
    search_ratio_tighten: float = 0.0
    """Share by which the search lowers ``max_track_ratio`` and ``max_smooth_ratio`` on the training set (the
    best gains track the shipped free paths only 1-3 % better than the paper's: a small share, not
    ``search_tighten``'s)."""
    search_tighten: float = 0.0
    """Share by which the search lowers the smoothness limits (``max_tv_w_rate``, ``max_avoid_per_obstacle``)
    on the training set, for the same reason: a search ends on its constraints' edge, and what sits on the
    edge of the training set is over it on some other set."""

    def __post_init__(self):
        for n in ("alpha", "min_clearance", "penalty", "epsilon", "clearance_quantile", "max_tv_w_rate",
                  "max_avoid_per_obstacle", "max_wide_share", "max_looped_share", "max_track_ratio",
                  "max_smooth_ratio", "search_margin",
                  "search_ratio_tighten", "search_tighten", "stop_clearance", "min_progress", "max_switch_ratio",
                  "switch_allowance"):
            v = getattr(self, n)
            if v is None and (n.startswith("max_") or n == "min_progress"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"objective.{n} must be a finite number, got {v!r}")
        if not isinstance(self.race, (bool, np.bool_)):
            raise ValueError(f"objective.race must be true or false, got {self.race!r}")
        if self.cost not in COSTS:
            raise ValueError(f"objective.cost: unknown cost {self.cost!r}; known: {', '.join(COSTS)}")
        if not isinstance(self.weights, dict):
            raise ValueError("objective.weights must map metric names to numbers")
        for k, w in self.weights.items():
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w < 0:
                raise ValueError(f"objective.weights.{k} must be a finite number >= 0, got {w!r}")
        if self.min_clearance < 0:
            raise ValueError(f"objective.min_clearance must be >= 0 [m], got {self.min_clearance}")
        if self.aggregate not in ("mean", "worst", "cvar"):
            raise ValueError(f"objective.aggregate must be mean, worst or cvar, got {self.aggregate!r}")
        if not 0 <= self.alpha < 1:
            raise ValueError(f"objective.alpha must be in [0, 1), got {self.alpha}")
        for k in self.weights:
            if k not in WEIGHTABLE:
                raise ValueError(f"objective.weights: unknown metric {k!r}; known: {', '.join(WEIGHTABLE)}")
        if self.penalty <= 0:
            raise ValueError("objective.penalty must be > 0")
        if not 0 <= self.epsilon < 1:
            raise ValueError(f"objective.epsilon must be in [0, 1), got {self.epsilon}")
        if not 0 <= self.clearance_quantile < 1:
            raise ValueError(f"objective.clearance_quantile must be in [0, 1), got {self.clearance_quantile}")
        if self.search_margin < 0:
            raise ValueError(f"objective.search_margin must be >= 0, got {self.search_margin}")
        if not 0 <= self.stop_clearance <= 1:
            raise ValueError(f"objective.stop_clearance must be in [0, 1], got {self.stop_clearance}")
        if self.switch_allowance < 0:
            raise ValueError(f"objective.switch_allowance must be >= 0, got {self.switch_allowance}")
        for n in ("search_tighten", "search_ratio_tighten"):
            if not 0 <= getattr(self, n) < 1:
                raise ValueError(f"objective.{n} must be in [0, 1), got {getattr(self, n)}")
        for n in ("max_tv_w_rate", "max_avoid_per_obstacle", "max_track_ratio", "max_smooth_ratio",
                  "max_switch_ratio"):
            v = getattr(self, n)
            if v is not None and v <= 0:
                raise ValueError(f"objective.{n} must be > 0, got {v}")
        if self.min_progress is not None and not 0 < self.min_progress <= 1:
            raise ValueError(f"objective.min_progress must be in (0, 1], got {self.min_progress}")

    @property
    def needs_reference(self) -> bool:
        """Whether :func:`judge` compares with the reference controller (``max_track_ratio`` or
        ``max_smooth_ratio`` set)."""
        return any(v is not None for v in (self.max_track_ratio, self.max_smooth_ratio, self.max_switch_ratio))

    def for_search(self) -> "CostSpec":
        """The spec the optimizers see: ``min_clearance`` raised by ``search_margin``, the absolute smoothness
        limits lowered by ``search_tighten``, the ratios to the reference by ``search_ratio_tighten``."""
        from dataclasses import replace

        keep = 1.0 - self.search_tighten

        def tight(v):
            return None if v is None else v * keep

        def ratio(v):
            return None if v is None else v * (1.0 - self.search_ratio_tighten)

        return replace(self, min_clearance=self.min_clearance + self.search_margin, search_margin=0.0,
                       max_tv_w_rate=tight(self.max_tv_w_rate), max_avoid_per_obstacle=tight(self.max_avoid_per_obstacle),
                       max_track_ratio=ratio(self.max_track_ratio), max_smooth_ratio=ratio(self.max_smooth_ratio),
                       max_switch_ratio=ratio(self.max_switch_ratio), search_tighten=0.0, search_ratio_tighten=0.0)

    def race_rows(self, n_cases: int) -> tuple | None:
        """The simulator's state rows whose sum is a case's cost, when racing is exact for this spec (else None)."""
        if not self.race or self.aggregate != "mean" or self.weights or self.allowed_contacts(n_cases) > 0:
            return None
        return {"ise": ("ise_x", "ise_y"), "ise_track": ("ise_tr",)}.get(self.cost)

    def allowed_contacts(self, n_cases: int) -> int:
        """Cases of ``n_cases`` that may touch an obstacle: ``floor(epsilon * n)``."""
        return int(math.floor(self.epsilon * n_cases + 1e-9))


def aggregate(costs: np.ndarray, how: str, alpha: float = 0.8) -> np.ndarray:
    """Aggregate per-scenario costs (B, M) over scenarios -> (B,).

    >>> aggregate(np.array([[1.0, 2.0, 3.0, 10.0]]), "cvar", 0.75)
    array([10.])
    >>> aggregate(np.array([[1.0, 3.0]]), "mean")
    array([2.])
    """
    costs = np.atleast_2d(np.asarray(costs, dtype=float))
    if not np.isnan(costs).any():
        if how == "mean":
            return costs.mean(axis=1)
        if how == "worst":
            return costs.max(axis=1)
        M = costs.shape[1]
        n_tail = max(1, int(math.ceil((1 - alpha) * M - 1e-12)))
        return np.sort(costs, axis=1)[:, -n_tail:].mean(axis=1)
    # NaN marks a case with no score (a contact): aggregate the others, NaN if none.
    out = np.full(costs.shape[0], np.nan)
    for b, row in enumerate(costs):
        ok = row[~np.isnan(row)]
        if ok.size:
            out[b] = aggregate(ok[None, :], how, alpha)[0]
    return out


def quantile(values, q: float) -> float:
    """The ``q`` quantile of a sample as an order statistic (``inverted_cdf``): a value of the sample.

    ``q = 0`` is the minimum; NaN entries are left out; NaN for an empty sample.

    >>> quantile([3.0, 1.0, 2.0, 4.0], 0.05), quantile([3.0, 1.0, 2.0, 4.0], 0.5)
    (1.0, 2.0)
    """
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return math.nan
    if q <= 0:
        return float(v.min())
    return float(np.quantile(v, q, method="inverted_cdf"))


def _order_statistic(n: int, q: float) -> int:
    """Which order statistic (1-based) :func:`quantile` takes of ``n`` values."""
    return 1 if q <= 0 else int(np.quantile(np.arange(1.0, n + 1.0), q, method="inverted_cdf"))


def derived_metrics(metrics: dict, durations, n_obstacles) -> dict:
    """Per-case smoothness metrics: ``tv_w_rate`` [rad/s^2], ``switch_rate`` (w's sign switches per second
    driven) and ``avoid_per_obstacle``.

    ``tv_w_rate`` is the total variation of the applied w over the time driven
    (up to the contact for a colliding case); ``avoid_per_obstacle`` counts
    avoidance episodes per obstacle of the case (NaN without obstacles).
    """
    dur = np.asarray(durations, dtype=float)[None, :]
    driven = np.where(metrics["collided"] > 0.5, np.nan_to_num(metrics["collision_time"], nan=0.0), dur)
    driven = np.maximum(driven, 1e-9)
    nob = np.asarray(n_obstacles, dtype=float)[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        per_obs = np.where(nob > 0, metrics["n_avoid"] / np.where(nob > 0, nob, 1.0), np.nan)
        det_obs = np.where(nob > 0, metrics["detours"] / np.where(nob > 0, nob, 1.0), np.nan)
    return {"tv_w_rate": metrics["tv_w"] / driven, "chattering_rate": metrics["chattering"] / driven,
            "avoid_per_obstacle": per_obs, "switch_rate": metrics["w_switches"] / driven,
            "detours_per_obstacle": det_obs}


def _nan_rows(a, how=np.mean) -> np.ndarray:
    """``how`` of each row's non-NaN values (NaN for a row of none)."""
    out = np.full(a.shape[0], np.nan)
    for b, row in enumerate(a):
        ok = row[~np.isnan(row)]
        if ok.size:
            out[b] = how(ok)
    return out


def set_statistics(metrics: dict, spec: "CostSpec", costs=None) -> dict:
    """What a set of cases says of each candidate (rows of ``metrics``, (B, M) arrays).

    Keys (each (B,)): ``n_cases``, ``n_collided``, ``n_diverged``, ``collision_rate``,
    ``mean``, ``cvar``, ``worst`` (of the cost over the collision-free cases),
    ``clearance_q`` (the spec's quantile of the collision-free clearances),
    ``clearance_p5`` (their 5th percentile), ``tv_w_rate``, ``chattering_rate`` and
    ``avoid_per_obstacle``, ``switch_rate`` (means over cases); the detour, means over the cases with obstacles:
    ``extra_path`` [m], ``rejoin_time`` [s], ``detours_per_obstacle`` (mean), ``wide_share`` and
    ``looped_share`` (of all the set's detours: NaN where there is none), ``detour_distance`` (the largest);
    ``ise_track``, ``ise_mean`` and ``contour_ise`` (means of those metrics), ``time_lost`` (mean) and
    ``progress_min`` (the least progress of a collision-free case).
    """
    c = metrics[spec.cost] if costs is None else costs
    B, M = c.shape
    col = metrics["collided"] > 0.5
    has_obs = np.isfinite(metrics["avoid_per_obstacle"])
    clear = np.where(col, np.nan, metrics["min_clearance"])
    return {
        "n_cases": np.full(B, M), "n_collided": col.sum(axis=1), "n_diverged": (metrics["diverged"] > 0.5).sum(axis=1),
        "collision_rate": col.mean(axis=1),
        "mean": aggregate(c, "mean"), "cvar": aggregate(c, "cvar", spec.alpha), "worst": aggregate(c, "worst"),
        "clearance_q": np.array([quantile(r, spec.clearance_quantile) for r in clear]),
        "clearance_p5": np.array([quantile(r, 0.05) for r in clear]),
        "tv_w_rate": _nan_rows(metrics["tv_w_rate"]), "chattering_rate": _nan_rows(metrics["chattering_rate"]),
        "avoid_per_obstacle": _nan_rows(metrics["avoid_per_obstacle"]),
        "switch_rate": _nan_rows(metrics["switch_rate"]),
        # The detour on the cases with obstacles; the reference's progress everywhere.
        "ise_track": _nan_rows(metrics["ise_track"]), "ise_mean": _nan_rows(metrics["ise"]),
        "extra_path": _nan_rows(np.where(has_obs, metrics["extra_path"], np.nan)),
        "rejoin_time": _nan_rows(np.where(has_obs, metrics["rejoin_time"], np.nan)),
        "time_lost": _nan_rows(metrics["time_lost"]),
        "progress_min": _nan_rows(np.where(col, np.nan, metrics["progress"]), np.min),
        "contour_ise": _nan_rows(metrics["contour_ise"]),
        "detours_per_obstacle": _nan_rows(metrics["detours_per_obstacle"]),
        "wide_share": _share(metrics["detours_wide"], metrics["detours"], has_obs),
        "looped_share": _share(metrics["detours_looped"], metrics["detours"], has_obs),
        "detour_distance": _nan_rows(np.where(has_obs, metrics["detour_distance"], np.nan), np.max),
    }


def _share(part, whole, where) -> np.ndarray:
    """Per row, ``sum(part) / sum(whole)`` over the cases ``where`` holds (NaN where ``whole`` sums to 0)."""
    num = np.where(where, part, 0.0).sum(axis=1)
    den = np.where(where, whole, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


@dataclass(frozen=True)
class Evaluation:
    """Scores of a batch of candidates."""

    y: np.ndarray
    """coordinates as evaluated (after repair), (n, dim)"""
    x: np.ndarray
    """physical values (n, dim)"""
    value: np.ndarray
    """J (unpenalized), (n,)"""
    penalized: np.ndarray
    """what optimizers see, (n,)"""
    feasible: np.ndarray
    """(n,) bool"""
    reason: list
    """'' or why infeasible, per candidate"""
    per_scenario: dict
    """metric -> (n, M)"""


@dataclass(frozen=True)
class Verdict:
    """What the constraints and the aggregate say of candidates, from their rollouts' metrics."""

    value: np.ndarray
    """J (unpenalized; NaN when no case is collision-free), (n,)"""
    penalized: np.ndarray
    """what optimizers see, (n,)"""
    feasible: np.ndarray
    """(n,) bool"""
    reason: list
    """'' or why infeasible, per candidate"""
    stats: dict
    """:func:`set_statistics`"""
    metrics: dict
    """the simulator's metrics with the derived ones, (n, M) each"""


def case_costs(metrics: dict, spec: CostSpec) -> np.ndarray:
    """``cost_m = metric_m + sum_i w_i metric_{i,m}`` per rollout, (n, M)."""
    c = np.array(metrics[spec.cost], dtype=float)
    for k, w in spec.weights.items():
        c = c + w * metrics[k]
    return c


def reference_metrics(metrics: dict, spec: CostSpec, scenarios) -> dict:
    """What :func:`judge` compares with on the obstacle-free cases: the reference controller's per-case cost,
    w variation rate and w sign-switch rate, from its rollouts' metrics (one row), as ``(M,)`` arrays (NaN on an obstacle case)."""
    m = {k: np.array(v, dtype=float)[:1] for k, v in metrics.items()}
    m.update(derived_metrics(m, [sc.duration for sc in scenarios], [len(sc.obstacle_list()) for sc in scenarios]))
    free = np.array([not sc.obstacle_list() for sc in scenarios])
    return {"cost": np.where(free, case_costs(m, spec)[0], np.nan), "tv_w_rate": np.where(free, m["tv_w_rate"][0], np.nan),
            "switch_rate": np.where(free, m["switch_rate"][0], np.nan)}


def draw_groups(scenarios, plants=None) -> np.ndarray:
    """The group of each case, ``(M,)`` whole numbers: cases that are draws of one world (the same scenario
    content, :func:`~smc_tune.model.scenario.scenario_key`, on the same plant) share one, and the ratios to the
    reference controller are judged on a group's mean over its draws, not draw by draw."""
    seen: dict = {}
    return np.array([seen.setdefault((scenario_key(sc), None if plants is None else repr(plants[m])), len(seen))
                     for m, sc in enumerate(scenarios)], dtype=int)


def _ratios(values, ref, groups=None) -> np.ndarray:
    """``values / ref`` on the cases where ``ref`` is known (NaN elsewhere), (n, M): with ``groups``
    (:func:`draw_groups`), each case holds its group's ratio of means, ``mean(values) / mean(ref)`` over the
    group's cases."""
    values = np.asarray(values, dtype=float)
    ref = np.asarray(ref, dtype=float)
    if groups is None:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(np.isnan(ref)[None, :], np.nan, values / np.maximum(ref, 1e-12)[None, :])
    out = np.full(values.shape, np.nan)
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        known = idx[~np.isnan(ref[idx])]
        if not known.size:
            continue
        v = values[:, known]
        ok = ~np.isnan(v)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(ok.any(axis=1), np.where(ok, v, 0.0).sum(axis=1) / ok.sum(axis=1), np.nan)
        out[:, known] = (mean / max(float(ref[known].mean()), 1e-12))[:, None]
    return out


def _group_weights(groups, M: int) -> np.ndarray:
    """``1 / (cases in its group)`` per case: a sum of per-case values so weighted counts each group once."""
    if groups is None:
        return np.ones(M)
    counts = np.bincount(groups)
    return 1.0 / counts[groups]


def reference_on(cases, config: SimConfig, gains, spec: CostSpec, seed: int = 0) -> dict | None:
    """:func:`reference_metrics` of the reference controller (``gains`` under ``config``) on
    :class:`~smc_tune.model.family.Case` objects: simulated on their obstacle-free ones only, NaN on the others;
    None when ``spec`` compares with no reference."""
    if not spec.needs_reference:
        return None
    out = {k: np.full(len(cases), np.nan) for k in ("cost", "tv_w_rate", "switch_rate")}
    free = [i for i, c in enumerate(cases) if not c.scenario.obstacle_list()]
    if free:
        fc = [cases[i] for i in free]
        sim = Simulator.of_cases(fc, config, seed=seed)
        ref = reference_metrics(sim.run(np.asarray(gains, dtype=float)[None, :]).metrics, spec, sim.scenarios)
        for k in out:
            out[k][free] = ref[k]
    return out


def judge(metrics: dict, spec: CostSpec, scenarios, reference: dict | None = None, groups=None) -> Verdict:
    """Aggregate, chance constraint, clearance quantile and smoothness of (n, M) rollout metrics.

    With ``max_track_ratio`` or ``max_smooth_ratio`` set, ``reference`` (:func:`reference_metrics` of the
    reference controller on the same cases) is needed when the cases include an obstacle-free one.
    ``groups`` (:func:`draw_groups`; default: every case its own): the ratios to the reference are those of a
    group's means over its draws (common random numbers: the reference met the same draws).
    """
    m = {k: np.array(v, dtype=float) for k, v in metrics.items()}
    m.update(derived_metrics(m, [sc.duration for sc in scenarios], [len(sc.obstacle_list()) for sc in scenarios]))
    sp = spec
    costs = case_costs(m, sp)
    # Rollouts a search ended early (the candidate was already certainly infeasible) have no score; their
    # clearance so far bounds the whole run's from above, so it stays in the sample.
    stopped = m["stopped"] > 0.5 if "stopped" in m else np.zeros(costs.shape, bool)
    costs = np.where(stopped, np.nan, costs)
    J = aggregate(costs, sp.aggregate, sp.alpha)
    st = set_statistics(m, sp, costs)
    n, M = costs.shape
    allowed = sp.allowed_contacts(M)
    n_col = st["n_collided"]
    clear_q = st["clearance_q"]
    short = np.where(np.isnan(clear_q), n_col > 0, clear_q < sp.min_clearance)
    tvw = np.nan_to_num(st["tv_w_rate"], nan=0.0)
    apo = np.nan_to_num(st["avoid_per_obstacle"], nan=0.0)
    rough = np.zeros(n)
    if sp.max_tv_w_rate is not None:
        rough += np.maximum(tvw / sp.max_tv_w_rate - 1.0, 0.0)
    if sp.max_avoid_per_obstacle is not None:
        rough += np.maximum(apo / sp.max_avoid_per_obstacle - 1.0, 0.0)
    for key, limit in (("wide_share", sp.max_wide_share), ("looped_share", sp.max_looped_share)):
        if limit is not None:
            rough += np.maximum(np.nan_to_num(st[key], nan=0.0) - limit, 0.0)
    if sp.min_progress is not None:
        prog = np.where(m["collided"] > 0.5, 1.0, m["progress"])
        rough += np.sum(np.maximum(sp.min_progress - prog, 0.0), axis=1) / sp.min_progress
    free = np.array([not sc.obstacle_list() for sc in scenarios])
    durations = np.array([sc.duration for sc in scenarios])
    for key in RATIOS:
        st[key] = np.full(n, np.nan)
    ratios: dict = {}
    if sp.needs_reference and free.any():
        if reference is None:
            raise ValueError("max_track_ratio, max_smooth_ratio and max_switch_ratio need the reference "
                             "controller's metrics on the obstacle-free cases")
        weight = _group_weights(groups, M)[None, :]
        for key, (ref_key, limit) in _ratio_limits(sp).items():
            base = reference[ref_key]
            if key == "switch_ratio" and sp.switch_allowance:
                base = np.asarray(base, dtype=float) + sp.switch_allowance / durations
            r = _ratios(costs if key == "track_ratio" else m[ref_key], base, groups)
            ratios[ref_key] = r
            st[key] = _nan_rows(r, np.max)
            if limit is not None:
                rough += np.nansum(np.maximum(np.nan_to_num(r, nan=0.0) / limit - 1.0, 0.0) * weight, axis=1)
    feasible = ~((n_col > allowed) | (st["n_diverged"] > 0) | short | (rough > 0) | stopped.any(axis=1))
    cut = np.where(m["collided"] > 0.5, 1.0 + 1.0 - np.nan_to_num(m["collision_time"]) / durations, 0.0)
    # Contacts beyond the allowed number count; the least bad ones (the latest) are forgiven.
    cut_sorted = np.sort(cut, axis=1)  # a contact's cut is >= 1, a collision-free case's 0
    cut_excess = np.array([row[M - (int(k) - allowed):].sum() if k > allowed else 0.0
                           for row, k in zip(cut_sorted, n_col)])
    violation = (np.maximum(sp.min_clearance - np.nan_to_num(clear_q, nan=0.0), 0.0) * short
                 + cut_excess + m["diverged"].sum(axis=1) + rough)
    J_known = np.where(np.isfinite(J), J, 0.0)
    pen = np.where(feasible, J, J_known + sp.penalty * (1.0 + violation))
    pen = np.where(np.isfinite(pen), pen, sp.penalty * 1e3)
    raced = np.zeros(n, bool)
    if "raced" in m:
        # Raced out (feasible so far, its cost past the best one's): ranked by its cost extrapolated over the run.
        raced = (m["raced"] > 0.5).any(axis=1) & ~(n_col > allowed) & (st["n_diverged"] == 0)
        part = np.nan_to_num(m[sp.cost], nan=0.0).mean(axis=1)
        frac = np.maximum(m["time_run"].mean(axis=1) / durations.mean(), 1e-3)
        pen = np.where(raced, part / np.minimum(frac, 1.0), pen)
    names = [sc.name for sc in scenarios]
    ref = reference or {}
    reasons = [("raced out: its cost passed the best candidate's so far" if raced[b] else
                (_reason(m, st, sp, names, b, allowed, rough[b] > 0, ratios)
                 or "certainly infeasible (rollouts ended early)")) if not feasible[b] else "" for b in range(n)]
    return Verdict(value=J, penalized=pen, feasible=feasible, reason=reasons, stats=st, metrics=m)


#: Ratios to the reference controller on the obstacle-free cases (statistic -> the metric compared).
RATIOS = {"track_ratio": "cost", "smooth_ratio": "tv_w_rate", "switch_ratio": "switch_rate"}


def _ratio_limits(sp: CostSpec) -> dict:
    limits = {"track_ratio": sp.max_track_ratio, "smooth_ratio": sp.max_smooth_ratio,
              "switch_ratio": sp.max_switch_ratio}
    return {k: (RATIOS[k], limits[k]) for k in RATIOS}


def _reason(m, st, sp: CostSpec, names, b, allowed, rough, ratios=None) -> str:
    M = len(names)
    why = []
    div = [mm for mm in range(M) if m["diverged"][b, mm] > 0.5]
    if div:
        why.append(f"diverged on {len(div)}/{M} (first {names[div[0]]} at {m['divergence_time'][b, div[0]]:.1f} s)")
    col = [mm for mm in range(M) if m["collided"][b, mm] > 0.5]
    if len(col) > allowed:
        mm = col[0]
        where = (f"{names[mm]} at {m['collision_time'][b, mm]:.1f} s "
                 f"(x={m['collision_x'][b, mm]:.3f}, y={m['collision_y'][b, mm]:.3f})")
        why.append(f"collision on {where}" if M == 1 else
                   f"contact in {len(col)}/{M} cases (allowed {allowed}; first: {where})")
    q = st["clearance_q"][b]
    if not math.isnan(q) and q < sp.min_clearance:
        what = "clearance" if sp.clearance_quantile == 0 else f"{sp.clearance_quantile:g}-quantile of the clearance"
        where = ""
        if sp.clearance_quantile == 0:
            clr = np.where(m["collided"][b] > 0.5, np.inf, m["min_clearance"][b])
            where = f" on {names[int(np.argmin(clr))]}"
        why.append(f"{what} {q:.3f} m < {sp.min_clearance} m{where}")
    if rough:
        if sp.max_tv_w_rate is not None and st["tv_w_rate"][b] > sp.max_tv_w_rate:
            why.append(f"w varies {st['tv_w_rate'][b]:.2f} rad/s per s > {sp.max_tv_w_rate}")
        if sp.max_avoid_per_obstacle is not None and st["avoid_per_obstacle"][b] > sp.max_avoid_per_obstacle:
            why.append(f"{st['avoid_per_obstacle'][b]:.1f} avoidance episodes per obstacle > "
                       f"{sp.max_avoid_per_obstacle}")
        for what, key, limit in (("farther than 0.35 m from the path", "wide_share", sp.max_wide_share),
                                 ("with a loop", "looped_share", sp.max_looped_share)):
            if limit is not None and np.nan_to_num(st[key][b], nan=0.0) > limit:
                why.append(f"{st[key][b]:.0%} of the detours {what} > {limit:.0%}")
        if sp.min_progress is not None:
            prog = np.where(m["collided"][b] > 0.5, 1.0, m["progress"][b])
            if prog.min() < sp.min_progress:
                mm = int(np.argmin(prog))
                why.append(f"the reference reached {prog[mm]:.0%} of its path on {names[mm]} "
                           f"(at least {sp.min_progress:.0%})")
        for what, key, limit in (("tracks", "cost", sp.max_track_ratio),
                                 ("w varies", "tv_w_rate", sp.max_smooth_ratio),
                                 ("w reverses", "switch_rate", sp.max_switch_ratio)):
            if limit is None or key not in (ratios or {}):
                continue
            r = ratios[key][b]
            bad = [mm for mm in range(M) if not np.isnan(r[mm]) and r[mm] > limit]
            if bad:
                mm = max(bad, key=lambda i: r[i])
                n_bad = len({names[i] for i in bad})
                whose = ("the reference's" if key != "switch_rate" or not sp.switch_allowance else
                         f"(the reference's + {sp.switch_allowance:g})")
                why.append(f"{what} {r[mm]:.2f}x {whose} on {names[mm]} (allowed {limit:g}x"
                           + (f"; {n_bad} free cases over" if n_bad > 1 else "") + ")")
    return "; ".join(why)


class Objective:
    """``J`` over a set of cases, on the batch simulator.

    Parameters
    ----------
    space : SearchSpace
    scenarios : list of scenario names/paths/objects
    config : SimConfig
    spec : CostSpec
    n_threads : int
        Threads of the compiled engine.
    plants, keys : lists, optional
        Per case: its plant and the key of its random draws (see :class:`~smc_tune.sim.Simulator`).
    stop_early : bool
        End a candidate's remaining rollouts once it is certainly infeasible
        (more contacts than the chance constraint allows, or a clearance or
        smoothness limit already broken: :meth:`stop_rule`): its value is then
        NaN and its penalty measures what was broken so far.  Feasible
        candidates are never affected.  For searches; re-scoring keeps it off.
    reference : array of 4 gains, optional
        The reference controller (the study's baseline) that ``max_track_ratio``
        and ``max_smooth_ratio`` compare with, on the same cases, plants and
        draws (under the simulator's own settings: on an obstacle-free case the
        rule never acts).  Simulated once, at the first evaluation.
    """

    def __init__(self, space: SearchSpace, scenarios, config: SimConfig | None = None,
                 spec: CostSpec | None = None, *, n_threads=1, seed: int = 0,
                 engine: str = "auto", plants=None, keys=None, stop_early: bool = False, reference=None):
        self.space = space
        self.reference_gains = None if reference is None else np.asarray(reference, dtype=float)
        self._reference = None
        self.spec = spec or CostSpec()
        self.stop_early = stop_early
        self.sim = Simulator(scenarios, config, n_threads=n_threads, seed=seed, engine=engine, plants=plants,
                             keys=keys, waiting="wait" in space.categorical)
        #: The cases that are draws of one world (:func:`draw_groups`): judged on their mean.
        self.groups = draw_groups(self.sim.scenarios, plants)
        self.n_evaluations = 0
        #: (racing, with ``spec.race`` and ``stop_early``) the best feasible J so far: a candidate whose cost
        #: passes it stops.  The search's :class:`~smc_tune.tuning.optimize.Tracker` sets it before each batch.
        self.race_bound: float | None = None

    @classmethod
    def from_cases(cls, space: SearchSpace, cases, config: SimConfig, spec: CostSpec | None = None, **kw):
        """An objective over :class:`~smc_tune.model.family.Case` objects (their scenarios, plants and keys)."""
        cols = case_columns(cases)
        return cls(space, cols.pop("scenarios"), config, spec, **cols, **kw)

    @property
    def scenario_names(self) -> tuple:
        """The names of the cases the objective scores, in order."""
        return self.sim.names

    def reference(self) -> dict | None:
        """:func:`reference_metrics` of the reference controller on these cases (None without one, or when
        the spec does not compare with it)."""
        if self._reference is None and self.reference_gains is not None and self.spec.needs_reference:
            res = self.sim.run(self.reference_gains[None, :])
            self._reference = reference_metrics(res.metrics, self.spec, self.sim.scenarios)
        return self._reference

    def stop_rule(self) -> StopRule:
        """What makes a candidate certainly infeasible part-way (see :class:`~smc_tune.sim.StopRule`): the
        same tests as :func:`judge`, on quantities that only grow or shrink as the rollouts go on."""
        sp, scs = self.spec, self.sim.scenarios
        M = len(scs)
        allowed = sp.allowed_contacts(M)
        # The sample of clearances has between M - allowed and M values; the quantile is the k-th smallest.
        below = max(1, max(_order_statistic(n, sp.clearance_quantile) for n in range(max(1, M - allowed), M + 1)))
        clearance = sp.stop_clearance * sp.min_clearance if sp.min_clearance > 0 and sp.stop_clearance > 0 else None
        rows = sp.race_rows(M)
        bound = self.race_bound if rows is not None else None
        return StopRule(allowed=allowed, clearance=clearance, below=below,
                        tv_w_rate=sp.max_tv_w_rate, avoid_per_obstacle=sp.max_avoid_per_obstacle,
                        durations=tuple(sc.duration for sc in scs),
                        n_obstacles=tuple(len(sc.obstacle_list()) for sc in scs),
                        cost_bound=None if bound is None or not math.isfinite(bound) else float(bound),
                        cost_rows=rows or ("ise_x", "ise_y"))

    def evaluate_x(self, x) -> Evaluation:
        """Score physical vectors ``x`` (n, dim) as they are (no repair)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        overrides = {n: self.space.sim_values(n, x[:, j]) for j, n in enumerate(self.space.rule_names, start=N_GAINS)} or None
        res = self.sim.run(x[:, :N_GAINS], overrides=overrides, stop=self.stop_rule() if self.stop_early else None)
        v = judge(res.metrics, self.spec, self.sim.scenarios, self.reference(), self.groups)
        self.n_evaluations += x.shape[0]
        y = np.array([self.space.to_y(row) for row in x])
        return Evaluation(y=y, x=x, value=v.value, penalized=v.penalized, feasible=v.feasible, reason=v.reason,
                          per_scenario=v.metrics)

    def evaluate(self, y) -> Evaluation:
        """Score coordinates ``y`` (n, dim): infeasible ones are repaired by projection first.

        The repair distance is added to what optimizers see (``penalized``),
        so a search is drawn back into the feasible set rather than along its edge.
        """
        Y = np.atleast_2d(np.asarray(y, dtype=float))
        Yp = self.space.project(Y)
        ev = self.evaluate_x(self.space.to_x(Yp))
        moved = np.sum((Y - Yp) ** 2, axis=1)
        return Evaluation(y=Yp, x=ev.x, value=ev.value, penalized=ev.penalized + moved,
                          feasible=ev.feasible, reason=ev.reason, per_scenario=ev.per_scenario)

    def __call__(self, y) -> float:
        """Penalized value of one coordinate vector (scipy-style)."""
        return float(self.evaluate(y).penalized[0])
