"""Objectives: rollouts over a scenario set turned into one number per candidate.

``J(candidate) = aggregate_m cost_m`` with ``cost_m = ISE_m + sum_i w_i metric_{i,m}``
and the aggregate over scenarios ``mean``, ``worst`` (max) or ``cvar`` (the mean
of the worst ``1 - alpha`` fraction).  A candidate is *infeasible* if a rollout
collided, diverged, or kept less than ``min_clearance`` from an obstacle.  A
rollout that touched an obstacle stopped there and has no tracking score, so
neither has the candidate (``value`` is NaN); the optimizers see
``penalty * (1 + violation)`` (plus J where it exists): large, finite, and still
ordered by how badly the constraint is broken -- a contact counts 1 plus the
share of the scenario it cut off, so a later contact is less bad.  Never inf or NaN.

Objectives are picklable top-level classes so that they cross process
boundaries (joblib, Dask).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .sim import SimConfig, Simulator
from .space import SearchSpace

__all__ = ["CostSpec", "Objective", "Evaluation", "aggregate"]

WEIGHTABLE = ("effort", "chattering", "time_avoiding", "iae", "itae", "ss_rms")


@dataclass(frozen=True)
class CostSpec:
    """How rollouts become a number."""

    cost: str = "ise"  #: base metric per scenario
    weights: dict = field(default_factory=dict)  #: extra metric -> weight
    aggregate: str = "mean"  #: 'mean', 'worst' or 'cvar'
    alpha: float = 0.8  #: CVaR level: the mean of the worst (1 - alpha) share of scenarios
    min_clearance: float = 0.0  #: hard constraint on the footprint clearance [m]
    penalty: float = 1.0e3  #: added to J for an infeasible candidate

    def __post_init__(self):
        if self.aggregate not in ("mean", "worst", "cvar"):
            raise ValueError(f"objective.aggregate must be mean, worst or cvar, got {self.aggregate!r}")
        if not 0 <= self.alpha < 1:
            raise ValueError(f"objective.alpha must be in [0, 1), got {self.alpha}")
        for k in self.weights:
            if k not in WEIGHTABLE:
                raise ValueError(f"objective.weights: unknown metric {k!r}; known: {', '.join(WEIGHTABLE)}")
        if self.penalty <= 0:
            raise ValueError("objective.penalty must be > 0")


def aggregate(costs: np.ndarray, how: str, alpha: float = 0.8) -> np.ndarray:
    """Aggregate per-scenario costs (B, M) over scenarios -> (B,).

    >>> aggregate(np.array([[1.0, 2.0, 3.0, 10.0]]), "cvar", 0.75)
    array([10.])
    >>> aggregate(np.array([[1.0, 3.0]]), "mean")
    array([2.])
    """
    if how == "mean":
        return costs.mean(axis=1)
    if how == "worst":
        return costs.max(axis=1)
    M = costs.shape[1]
    n_tail = max(1, int(math.ceil((1 - alpha) * M - 1e-12)))
    return np.sort(costs, axis=1)[:, -n_tail:].mean(axis=1)


@dataclass(frozen=True)
class Evaluation:
    """Scores of a batch of candidates."""

    y: np.ndarray  #: coordinates as evaluated (after repair), (n, dim)
    x: np.ndarray  #: physical values (n, dim)
    value: np.ndarray  #: J (unpenalized), (n,)
    penalized: np.ndarray  #: what optimizers see, (n,)
    feasible: np.ndarray  #: (n,) bool
    reason: list  #: '' or why infeasible, per candidate
    per_scenario: dict  #: metric -> (n, M)


class Objective:
    """``J`` over a scenario set, on the batch simulator.

    Parameters
    ----------
    space : SearchSpace
    scenarios : list of scenario names/paths/objects
    config : SimConfig
    spec : CostSpec
    fixed_rule : dict, optional
        Rule settings applied to every candidate (not searched).
    n_threads : int
        Threads of the compiled engine.
    """

    def __init__(self, space: SearchSpace, scenarios, config: SimConfig | None = None,
                 spec: CostSpec | None = None, *, n_threads: int = 1, seed: int = 0,
                 engine: str = "auto", plants=None, keys=None):
        self.space = space
        self.spec = spec or CostSpec()
        self.sim = Simulator(scenarios, config, n_threads=n_threads, seed=seed, engine=engine, plants=plants,
                             keys=keys)
        self.n_evaluations = 0

    @property
    def scenario_names(self) -> tuple:
        return self.sim.names

    def costs(self, metrics: dict) -> np.ndarray:
        c = metrics[self.spec.cost].copy()
        for k, w in self.spec.weights.items():
            c = c + w * metrics[k]
        return c

    def evaluate_x(self, x) -> Evaluation:
        """Score physical vectors ``x`` (n, dim) as they are (no repair)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        overrides = {n: x[:, j] for j, n in enumerate(self.space.rule_names, start=4)} or None
        res = self.sim.run(x[:, :4], overrides=overrides)
        m = res.metrics
        J = aggregate(self.costs(m), self.spec.aggregate, self.spec.alpha)
        collided = m["collided"].max(axis=1) > 0.5
        diverged = m["diverged"].max(axis=1) > 0.5
        clear = m["min_clearance"].min(axis=1)
        short = clear < self.spec.min_clearance
        feasible = ~(collided | diverged | short)
        durations = np.array([sc.duration for sc in self.sim.scenarios])
        cut = np.where(m["collided"] > 0.5, 1.0 + 1.0 - np.nan_to_num(m["collision_time"]) / durations, 0.0)
        violation = (np.maximum(self.spec.min_clearance - clear, 0.0)
                     + cut.sum(axis=1) + m["diverged"].sum(axis=1))
        J_known = np.where(np.isfinite(J), J, 0.0)
        pen = np.where(feasible, J, J_known + self.spec.penalty * (1.0 + violation))
        pen = np.where(np.isfinite(pen), pen, self.spec.penalty * 1e3)
        reasons = []
        names = self.scenario_names
        for b in range(x.shape[0]):
            why = []
            for mm, nm in enumerate(names):
                if m["diverged"][b, mm] > 0.5:
                    why.append(f"diverged on {nm} at {m['divergence_time'][b, mm]:.1f} s")
                elif m["collided"][b, mm] > 0.5:
                    why.append(f"collision on {nm} at {m['collision_time'][b, mm]:.1f} s "
                               f"(x={m['collision_x'][b, mm]:.3f}, y={m['collision_y'][b, mm]:.3f})")
                elif m["min_clearance"][b, mm] < self.spec.min_clearance:
                    why.append(f"clearance {m['min_clearance'][b, mm]:.3f} m < "
                               f"{self.spec.min_clearance} m on {nm}")
            reasons.append("; ".join(why))
        self.n_evaluations += x.shape[0]
        y = np.array([self.space.to_y(row) for row in x])
        return Evaluation(y=y, x=x, value=J, penalized=pen, feasible=feasible, reason=reasons,
                          per_scenario={k: v.copy() for k, v in m.items()})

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
