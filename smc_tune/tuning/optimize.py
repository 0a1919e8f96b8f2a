"""Gain searches behind one front door: ``minimize(objective, y0, method=...)``.

Methods (a registry, scipy-style): ``nelder-mead`` (scipy.optimize),
``cma-es`` (pycma, whole populations per batched simulator call, optional
IPOP/BIPOP restarts) and ``casadi`` (exact gradients of a smooth closed loop by
automatic differentiation, IPOPT, multi-start; see :mod:`smc_tune.tuning.gradient`).
Every method works in the coordinates of :class:`~smc_tune.tuning.space.SearchSpace`,
sees infeasible candidates repaired by projection, and returns an immutable
:class:`OptimizeResult` whose gains satisfy the bounds and the root condition.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from pydantic import Field, ValidationError

from .. import errors
from ..errors import BudgetExhausted, Stagnated
from ..model.strict import StrictModel
from ..runtime.records import GAIN_NAMES, N_GAINS
from .gradient import gradient_search
from .objective import Evaluation, Objective

__all__ = ["minimize", "OptimizeResult", "Search", "Method", "METHODS", "describe_methods", "presample_start"]


@dataclass(frozen=True)
class OptimizeResult:
    """Outcome of one search (immutable)."""

    method: str
    """registry name"""
    seed: int
    """seed of the method's randomness"""
    x: dict
    """best feasible candidate (physical units), or the least bad one if none is feasible"""
    y: np.ndarray
    """its search coordinates"""
    fun: float
    """its objective J (unpenalized)"""
    feasible: bool
    """whether any evaluated candidate was feasible"""
    reason: str
    """why the returned candidate is infeasible ('' if feasible)"""
    n_evaluations: int
    """simulator evaluations charged to the budget (cached ones included)"""
    wall_time: float
    """[s]"""
    stop_reason: str
    """why the method stopped"""
    root_margin: float
    """1 - 4 lambda_d lambda_i / lambda_p^2 of the result"""
    history: list = field(default_factory=list)
    """(evaluations, best feasible J so far, its physical vector) at every improvement."""
    message: str = ""
    """extra information from the back-end"""

    def gains(self) -> list:
        """The result's gains ``[lambda_p, lambda_i, lambda_d, k]``."""
        return [self.x[n] for n in GAIN_NAMES]


class Tracker:
    """Counts evaluations, keeps the best, journals, and replays a journal on resume."""

    def __init__(self, objective: Objective, budget: int, journal=None, cache: dict | None = None,
                 stall: tuple | None = None):
        self.objective = objective
        self.budget = int(budget)
        self.journal = journal
        self.cache = cache or {}
        self.stall = stall  # (evaluations, relative tolerance) or None
        self._mark = None  # (evaluation, value) of the last improvement by more than the stall tolerance
        self.n = 0
        self.best_feasible = None  # (value, y, x, reason)
        self.best_any = None  # (penalized, y, x, reason, value)
        self.history = []
        self.notes = []  # what a method says of its progress (IPOPT's status per start): the result's message

    @staticmethod
    def key(y) -> str:
        return ",".join(f"{v:.12e}" for v in np.asarray(y, dtype=float))

    def evaluate(self, Y) -> np.ndarray:
        """Penalized values of the rows of Y; raises BudgetExhausted past the budget."""
        if errors.interrupted:  # an interrupt a library swallowed: end here (see smc_tune.errors)
            raise KeyboardInterrupt
        Y = np.atleast_2d(np.asarray(Y, dtype=float))
        if self.n >= self.budget:
            raise BudgetExhausted()
        short = len(Y) > self.budget - self.n
        if short:
            # Spend what is left on the first candidates, then stop: a method never
            # receives fewer values than it asked for.
            Y = Y[: self.budget - self.n]
        out = np.empty(len(Y))
        # Each row's record, from the journal (a resume) or simulated; recorded in the rows' order whichever it
        # is, so that a resumed or repaired run numbers and races every evaluation as the uninterrupted one did.
        recs = [self.cache.get(self.key(y)) for y in Y]
        todo = [i for i, r in enumerate(recs) if r is None]
        if todo:
            # Racing (if the objective races): candidates that can no longer beat the best so far (before this
            # batch) stop early.
            self.objective.race_bound = self.best_feasible[0] if self.best_feasible else None
            ev: Evaluation = self.objective.evaluate(Y[todo])
            for j, i in enumerate(todo):
                recs[i] = {"y_eval": ev.y[j], "x": ev.x[j], "value": float(ev.value[j]),
                           "penalized": float(ev.penalized[j]), "feasible": bool(ev.feasible[j]),
                           "reason": ev.reason[j], "new": True}
        for i, (y, r) in enumerate(zip(Y, recs)):
            out[i] = r["penalized"]
            self._record(y, r["y_eval"], r["x"], r["value"], r["penalized"], r["feasible"], r["reason"],
                         journal=r.get("new", False))
        if short:
            raise BudgetExhausted()
        self._check_stall()
        return out

    def _check_stall(self) -> None:
        """Stagnated once the best feasible value has not improved by more than the tolerance (a share of it)
        for ``stall[0]`` evaluations; before anything feasible is found the search goes on to its budget."""
        if self.stall is None or self.best_feasible is None:
            return
        period, tol = self.stall
        best = self.best_feasible[0]
        if self._mark is None or best < self._mark[1] - tol * abs(self._mark[1]):
            n_at = next(n for n, v, _ in reversed(self.history) if v == best)  # (where it was found)
            self._mark = (n_at, best)
        if self.n - self._mark[0] >= period:
            raise Stagnated(f"stagnated: no gain of more than {100 * tol:g} % in the best feasible J for "
                            f"{self.n - self._mark[0]} evaluations (best at evaluation {self._mark[0]})")

    def _record(self, y_asked, y_eval, x, value, penalized, feasible, reason, journal):
        self.n += 1
        if feasible and (self.best_feasible is None or value < self.best_feasible[0]):
            self.best_feasible = (value, np.array(y_eval), np.array(x), "")
        if self.best_any is None or penalized < self.best_any[0]:
            self.best_any = (penalized, np.array(y_eval), np.array(x), reason, value)
        best = self.best_feasible[0] if self.best_feasible else math.nan
        prev = self.history[-1][1] if self.history else None
        if prev is None or (best != prev and not (math.isnan(best) and math.isnan(prev))):
            x_best = list(map(float, self.best_feasible[2])) if self.best_feasible else None
            self.history.append((self.n, best, x_best))
        if journal and self.journal is not None:
            self.journal({"eval": self.n, "y_asked": list(map(float, y_asked)),
                          "y": list(map(float, y_eval)), "x": list(map(float, x)), "value": value,
                          "penalized": penalized, "feasible": feasible, "reason": reason})

    def result(self, method, seed, t0, stop_reason, message="") -> OptimizeResult:
        space = self.objective.space
        if self.best_feasible is not None:
            value, y, x, reason = self.best_feasible
            feasible = True
        elif self.best_any is not None:
            _, y, x, reason, value = self.best_any
            feasible = False
        else:
            raise RuntimeError("no evaluation was made")
        xd = {n: float(v) for n, v in zip(space.names, x)}
        # The history holds the evaluations at which the best feasible value improved.
        hist = [(n, None if math.isnan(b) else float(b), x) for n, b, x in self.history]
        if hist and hist[-1][0] != self.n:
            hist.append((self.n, hist[-1][1], hist[-1][2]))
        return OptimizeResult(method=method, seed=seed, x=xd, y=np.array(y), fun=float(value),
                              feasible=feasible, reason=reason, n_evaluations=self.n,
                              wall_time=time.perf_counter() - t0, stop_reason=stop_reason,
                              root_margin=float(space.root_margin(np.array(x))), history=hist,
                              message=message)


# ---------------------------------------------------------------------------
# Methods
# ---------------------------------------------------------------------------

class Search(Protocol):
    """The contract of a search method (:attr:`Method.run`).

    ``search(tracker, y0, seed, **options) -> (stop_reason, message)``: ``y0`` is a feasible start in the
    search coordinates (:func:`minimize` has projected it, and presampled the rule if asked); every candidate
    is scored through ``tracker.evaluate(Y)`` (rows of search coordinates; penalized values back), which
    journals, replays a resumed run and counts the budget.  When the budget is spent (or the search stalls)
    ``tracker.evaluate`` raises :class:`~smc_tune.errors.BudgetExhausted` and the method lets it go:
    :func:`minimize` catches it, and the stop reason is the exception's.  A method that ends by itself
    returns why; it may leave notes on its progress in ``tracker.notes`` (the result's message).
    """

    def __call__(self, tracker: "Tracker", y0: np.ndarray, seed: int, **options) -> tuple[str, str]: ...


def _nelder_mead(tracker: Tracker, y0, seed, *, step, xatol, fatol):
    """scipy's Nelder-Mead in search coordinates (deterministic: the seed is unused)."""
    from scipy.optimize import minimize as sp_minimize

    space = tracker.objective.space
    simplex = [y0]
    for j in range(space.dim):
        v = y0.copy()
        v[j] += step if j < N_GAINS else 0.25
        simplex.append(v)
    res = sp_minimize(lambda y: float(tracker.evaluate(y)[0]), y0, method="Nelder-Mead",
                      options={"maxfev": tracker.budget, "xatol": xatol, "fatol": fatol,
                               "initial_simplex": np.array(simplex), "adaptive": space.dim > 4})
    return "converged" if res.success else res.message, str(res.message)


def _cma_es(tracker: Tracker, y0, seed, *, sigma0, popsize, restarts, bipop, incpopsize, tolfun, stagnation,
            rule_scale=0.5, trust=None):
    """pycma: ask/tell with each population scored in one batched simulator call.

    With ``stagnation`` the IPOP restarts (population times ``incpopsize`` each)
    go on until a restart improves the best value by less than that share, or
    the cap (``restarts``, the budget) is reached; the stop reason says which.
    With ``trust`` the log-gains stay within it of the start's (pycma's bounds);
    the rule coordinates keep their whole box.
    """
    import cma

    space = tracker.objective.space
    lower, upper = space.trust_region(y0, trust, gains_only=True)
    opts = {"seed": int(seed) + 1, "bounds": [list(lower), list(upper)],
            "maxfevals": tracker.budget, "verbose": -9, "tolfun": tolfun, "tolx": 1e-8,
            "CMA_stds": [1.0] * N_GAINS + [float(rule_scale)] * (space.dim - N_GAINS)}
    if popsize:
        opts["popsize"] = int(popsize)
    if space.categorical_indices:
        # Mixed-integer: pycma rounds these coordinates and keeps their spread from collapsing, so that
        # every choice (a turn direction) stays in play.
        opts["integer_variables"] = space.categorical_indices

    def batch(X):
        return list(tracker.evaluate(np.array(X)))

    if stagnation is None or bipop:
        _, es = cma.fmin2(None, list(y0), float(sigma0), opts, parallel_objective=batch,
                          restarts=int(restarts), bipop=bool(bipop), incpopsize=incpopsize)
        stop = ", ".join(f"{k}" for k in es.stop()) or "stopped"
        return stop, ""
    best = math.inf
    pop = int(popsize or cma.CMAOptions().eval("popsize", loc={"N": space.dim}))  # pycma's default
    for r in range(int(restarts) + 1):
        es = cma.CMAEvolutionStrategy(list(y0), float(sigma0),
                                      {**opts, "popsize": pop, "seed": int(seed) + 1 + 1000 * r})
        while not es.stop():
            X = es.ask()
            es.tell(X, batch(X))
        new = min(best, float(es.result.fbest))
        if r > 0 and best - new <= stagnation * abs(best):
            return (f"converged: restart {r} (population {pop}) improved the best by less than "
                    f"{stagnation:g}"), ""
        best = new
        pop = int(math.ceil(pop * incpopsize))
    return f"restart cap ({restarts}) reached", ""


def _casadi(tracker: Tracker, y0, seed, **options):
    """Exact gradients by AD of a smooth closed loop, IPOPT, multi-start (see smc_tune.tuning.gradient)."""
    return gradient_search(tracker, y0, seed, **options)


class _Options(StrictModel):
    """An optimizer's options (:data:`~smc_tune.model.strict.STRICT`: an unknown option is an error)."""


class NelderMeadOptions(_Options):
    step: float = Field(0.5, gt=0, le=20)
    """initial simplex edge in log-gains (at most 20: e^20 is 5e8 times)"""
    xatol: float = Field(1e-4, gt=0)
    """stop once the simplex is this small in every coordinate (and ``fatol`` holds)"""
    fatol: float = Field(1e-7, gt=0)
    """stop once the simplex's values differ by at most this (and ``xatol`` holds)"""


class CMAOptions(_Options):
    sigma0: float = Field(0.5, gt=0, le=20)
    """initial step size in search coordinates (log-gains)"""
    popsize: int | None = Field(None, ge=2)
    """default: pycma's 4 + 3 ln(dim)"""
    restarts: int = Field(0, ge=0)
    """IPOP restarts (doubling the population)"""
    bipop: bool = False
    """BIPOP: alternate large and small populations over the restarts"""
    incpopsize: float = Field(2.0, ge=1)
    """the factor a restart multiplies the population by"""
    tolfun: float = Field(1e-9, gt=0)
    """pycma's tolfun: stop once the best values of recent iterations differ by less than this"""
    stagnation: float | None = Field(None, gt=0, lt=1)
    """Restart (IPOP) until a restart improves the best by less than this share; None: all ``restarts``."""
    rule_scale: float = Field(0.5, gt=0, le=10)
    """Initial step of the rule coordinates (each in [0, 1]) relative to ``sigma0``'s on the log-gains: a
    search that starts at tuned gains (``start: free_paths``, a small ``sigma0``) still explores the rule."""
    trust: float | None = Field(None, gt=0, le=20)
    """Search the gains only within this distance of the start in log-gains (a trust region; the rule
    coordinates keep their whole box): a search that starts at gains tuned on the free paths
    (``start: free_paths``) stays near the tracking they were tuned for.  None: the whole box."""


class CasadiOptions(_Options):
    starts: int = Field(3, ge=1)
    """IPOPT starts: x0, then random points (from the seed)"""
    smooth: float = Field(0.01, gt=0)
    """width of the smooth sign/min/max"""
    blend: float = Field(0.01, gt=0)
    """width of the avoidance blend [m]"""
    max_iter: int = Field(60, ge=1)
    """IPOPT iterations per start"""
    jit: bool = True
    """compile the NLP to C (cached)"""
    trust: float | None = Field(None, gt=0, le=20)
    """Search only within this distance of the start in every coordinate (log-gains): a polish of another
    search's answer stays where that answer's safety was checked.  None: the whole box."""
    surrogate: Literal["all", "free"] = "all"
    """The cases of the smooth problem: all the training cases, or only the obstacle-free ones (tracking, where
    the smooth avoidance blend is not needed).  The exact re-check is always on every training case."""


@dataclass(frozen=True)
class Method:
    """A search method of :func:`minimize` and what the rest of the toolkit needs to know of it: the one
    registry (:data:`METHODS`) that the study file's checks, the scheduler and the workers read."""

    name: str
    run: Search
    """the search (:class:`Search`: journaled and budgeted through the tracker)"""
    options: type
    """its options' model (each field documented: ``smc-tune optimizers`` prints them)"""
    library: str
    """the library it runs on (what a worker imports as it starts)"""
    summary: str
    """one line on what it does"""
    mixed: bool = False
    """takes the categorical rule settings as integer coordinates (``mixed: true``)"""
    cost_per_start: float | None = None
    """a run's cost per training case in simulator rollouts, per start, where it is not its budget (an IPOPT
    start costs about as much as 600 evaluations of the exact simulator)"""

    def cost(self, budget: int, options: dict) -> float:
        """A run's rough cost per training case, in rollouts (what orders the dispatch, longest first)."""
        if self.cost_per_start is None:
            return float(budget)
        return self.cost_per_start * options.get("starts", self.options.model_fields["starts"].default)


#: The search methods, by name.
METHODS = {m.name: m for m in (
    Method("nelder-mead", _nelder_mead, NelderMeadOptions, "scipy.optimize",
           "scipy's Nelder-Mead simplex in the search coordinates (log-gains, rule in [0, 1])"),
    Method("cma-es", _cma_es, CMAOptions, "cma",
           "pycma's CMA-ES, each population one batched simulator call; IPOP or BIPOP restarts", mixed=True),
    Method("casadi", _casadi, CasadiOptions, "casadi",
           "IPOPT with exact gradients of a smooth surrogate of the simulator (CasADi), multi-start; every "
           "answer re-scored on the exact simulator", cost_per_start=600.0),
)}


def describe_methods() -> str:
    """Every method with its library and options (default and meaning): ``smc-tune optimizers``."""
    out = []
    for m in METHODS.values():
        out.append(f"{m.name} ({m.library}){' - mixed: true' if m.mixed else ''}")
        out.append(f"  {m.summary}")
        for name, f in m.options.model_fields.items():
            default = "none" if f.default is None else repr(f.default)
            out.append(f"    {name} = {default}: {' '.join((f.description or '').split())}")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def check_options(method: str, options: dict) -> dict:
    """Validated options of a method (defaults filled in); ValueError names a bad or unknown one."""
    schema = METHODS[method].options
    accepted = set(schema.model_fields)
    unknown = sorted(set(options) - accepted)
    if unknown:
        raise ValueError(f"optimizer {method!r} does not take option(s) {', '.join(unknown)}; "
                         f"it takes: {', '.join(sorted(accepted))}")
    try:
        return schema.model_validate(options).model_dump()
    except ValidationError as exc:
        err = exc.errors()[0]
        raise ValueError(f"optimizer {method!r}: option {'.'.join(map(str, err['loc']))}: {err['msg']}") from None


def presample_start(tracker: Tracker, y0, n: int, seed: int) -> np.ndarray:
    """The start of a search over gains and rule: ``y0`` and ``n`` Latin-hypercube points of the rule
    coordinates (the gains at ``y0``'s) scored in one batch through ``tracker`` (journaled, counted in the
    budget); the one the optimizers would rank first (the lowest penalized value)."""
    space = tracker.objective.space
    k = space.dim - N_GAINS
    y0 = np.asarray(y0, dtype=float)
    if n <= 0 or k == 0:
        return y0
    from scipy.stats import qmc  # (about 0.4 s to import: only a search that presamples pays it)

    lo, hi = space.lower[N_GAINS:], space.upper[N_GAINS:]
    Y = np.tile(y0, (n + 1, 1))
    Y[1:, N_GAINS:] = lo + qmc.LatinHypercube(d=k, seed=seed).random(n) * (hi - lo)
    return Y[int(np.argmin(tracker.evaluate(Y)))]


def minimize(objective: Objective, y0, method: str = "cma-es", *, budget: int = 500, seed: int = 0,
             options: dict | None = None, journal=None, cache: dict | None = None,
             presample: int = 0, stall: int | None = None, stall_tol: float = 0.005) -> OptimizeResult:
    """Search the objective from ``y0`` (search coordinates) with a registered method.

    Parameters
    ----------
    objective : Objective
    y0 : array (dim,)
        Start point in search coordinates (repaired by projection if infeasible).
    method : str
        A key of :data:`METHODS`.
    budget : int
        Simulator evaluations at most.
    seed : int
        Seed of the method's randomness.
    options : dict
        Method options; an unknown one is an error that names it.
    journal : callable, optional
        Called with a dict per new evaluation.
    cache : dict, optional
        ``Tracker.key(y) -> journal record``: evaluations replayed instead of simulated.
    presample : int
        Start at the best of ``y0`` and this many Latin-hypercube samples of the rule coordinates
        (:func:`presample_start`; part of the budget).
    stall : int, optional
        Stop (stop reason "stagnated: ...") once the best feasible value has not improved by more than
        ``stall_tol`` (a share of it) for this many evaluations; the budget stays the cap.  (The test
        pymoo's single-objective termination makes with ``ftol`` and ``period``.)
    """
    if method not in METHODS:
        raise ValueError(f"unknown optimizer {method!r}; known: {', '.join(METHODS)}")
    fn = METHODS[method].run
    options = check_options(method, dict(options or {}))
    if budget < 1:
        raise ValueError("budget must be >= 1")
    if stall is not None and stall < 1:
        raise ValueError("stall must be >= 1 evaluation")
    tracker = Tracker(objective, budget, journal=journal, cache=cache,
                      stall=None if stall is None else (int(stall), float(stall_tol)))
    t0 = time.perf_counter()
    if presample >= budget:
        raise ValueError(f"presample ({presample}) must be below the budget ({budget})")
    try:
        y0 = presample_start(tracker, objective.space.project(np.asarray(y0, dtype=float)), int(presample),
                             int(seed))
        stop, msg = fn(tracker, y0, int(seed), **options)
    except BudgetExhausted as exc:  # (the budget spent, or the search stalled: the one place it is caught)
        stop, msg = exc.reason, "; ".join(tracker.notes)
    return tracker.result(method, int(seed), t0, stop, msg)
