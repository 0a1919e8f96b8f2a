"""Tasks and their parallel execution (joblib processes, or a Dask cluster).

Every task is a top-level function of picklable arguments and deterministic
given its seed, so ``n_jobs`` changes the wall time only.
"""

from __future__ import annotations

import json
import math
import pickle
import sys
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from tqdm import tqdm

from ..pool import run_lanes
from ..runtime.law import rule_values
from ..runtime.records import GAIN_NAMES, N_GAINS, Gains
from ..sim import Simulator
from ..tuning.analysis import OCPBound, Sensitivity, guess_from_traces, ocp_bound, sensitivity
from ..tuning.objective import CostSpec, Objective, draw_groups, judge, reference_on
from ..tuning.optimize import minimize
from .journal import Journal, order_journal, read_journal
from .result import Bound, OwnTuning
from .schema import Study
from .selection import bootstrap_differences

__all__ = ["Task", "After", "parallel", "Shared", "SearchPoint", "SearchOutcome", "SearchJob", "run_optimizer",
           "search_and_check", "score_rows", "intervals", "sweep_chunk",
           "traces_task", "LawOnBound", "bound_law", "bound_of", "sensitivity_task", "CASE_METRICS", "TRACE_COLUMNS"]

#: Per-case metrics kept in the summary (lists over the cases of a part).
CASE_METRICS = ("ise", "ise_odom", "iae", "max_error", "ss_rms", "effort", "chattering", "chattering_rate",
                "tv_w_rate", "n_avoid", "time_avoiding", "collided", "collision_time", "collision_x",
                "collision_y", "min_clearance", "diverged", "contour_ise", "detours", "detours_wide",
                "detours_looped", "detour_distance")

TRACE_COLUMNS = ("t", "x", "y", "psi", "hx", "hy", "hdx", "hdy", "ex", "ey", "u", "w", "mode", "d_near",
                 "clearance")


class Task(NamedTuple):
    """A call for :func:`parallel`: ``fn(*args)``, shown as ``label``; ``cost`` (rough, in rollouts) orders the
    dispatch (the longest first) and is what the progress bar counts; ``watch``, a file the task appends a line
    to per step of ``per_line`` rollouts (a search's journal), moves the bar while the task runs; ``filler``
    marks a share of divisible work (a sweep's chunks), dispatched after every task that is not, so that what
    cannot be divided starts first and the chunks even out the lanes' ends."""

    label: str
    fn: Callable
    args: tuple
    cost: float = 1.0
    watch: str | None = None
    per_line: float = 0.0
    filler: bool = False


class _Progress:
    """The bar of a :func:`parallel` call, in rollouts: finished tasks count their whole cost, running ones the
    lines their ``watch`` file has grown (polled twice a second), so that the ETA means something from the first
    seconds on."""

    def __init__(self, bar, items):
        self.bar, self.items = bar, items
        self.done, self.finished = 0.0, set()
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.base = {i: _lines(t.watch) for i, t in enumerate(items) if t.watch}  # (a resume's replayed lines)
        self.thread = threading.Thread(target=self._poll, daemon=True) if self.base and not bar.disable else None
        if self.thread:
            self.thread.start()

    def _running(self) -> float:
        out = 0.0
        for i, n0 in self.base.items():
            if i not in self.finished:
                t = self.items[i]
                out += min(t.cost * 0.99, max(0, _lines(t.watch) - n0) * t.per_line)
        return out

    def _poll(self):
        while not self.stop.wait(0.5):
            with self.lock:
                self.bar.n = min(self.bar.total, self.done + self._running())
                self.bar.refresh()

    def added(self, new):
        """Tasks ``new`` (indices into the items, which the caller has extended) join the bar's total."""
        if new:
            with self.lock:
                for i in new:
                    t = self.items[i]
                    self.bar.total += t.cost
                    if t.watch:
                        self.base[i] = _lines(t.watch)
                self.bar.refresh()

    def finished_task(self, i):
        with self.lock:
            self.finished.add(i)
            self.done += self.items[i].cost
            self.bar.n = min(self.bar.total, self.done + self._running())
            self.bar.set_postfix_str(self.items[i].label, refresh=False)
            self.bar.refresh()

    def close(self):
        self.stop.set()
        if self.thread:
            self.thread.join()
        self.bar.close()


def _lines(path) -> int:
    """Lines in a file (0 if it is not there yet)."""
    try:
        with open(path, "rb") as fh:
            return sum(chunk.count(b"\n") for chunk in iter(lambda: fh.read(1 << 16), b""))
    except OSError:
        return 0


class After(NamedTuple):
    """Tasks for :func:`parallel` that can only be made from other tasks' results: once every name in
    ``needs`` is done, ``make(results)`` (in the main process; ``results``: ``{key: result}`` of every task
    done so far, to read) returns them as ``{key: Task}`` and they join the queue.  A name is a task's key, or
    another :class:`After`'s, which is done once every task it made is."""

    needs: tuple
    make: Callable


class _Queue:
    """The tasks of one :func:`parallel` call (keys and tasks in the order they joined) and the work its
    :class:`After`\\ s make as their needs come in."""

    def __init__(self, tasks: dict, after: dict | None):
        self.keys, self.items = list(tasks), list(tasks.values())
        self.results: dict = {}
        self.waiting = dict(after or {})
        self.made: dict = {}  # After name -> the keys of the tasks it made

    def order(self, i):
        """The dispatch order: what cannot be divided first, the longest first."""
        return self.items[i].filler, -self.items[i].cost

    def done(self, name) -> bool:
        return all(self.done(k) for k in self.made[name]) if name in self.made else name in self.results

    def ready(self) -> list:
        """The indices of the tasks the Afters now ready make (an After that makes none is done at once)."""
        new = []
        fired = True
        while fired:
            fired = False
            for name, a in list(self.waiting.items()):
                if all(self.done(n) for n in a.needs):
                    del self.waiting[name]
                    ts = a.make(self.results)
                    self.made[name] = list(ts)
                    for k, t in ts.items():
                        self.keys.append(k)
                        self.items.append(t)
                        new.append(len(self.items) - 1)
                    fired = True
        return sorted(new, key=self.order)


def parallel(study, tasks: dict, quiet: bool, desc: str = "search", times: list | None = None,
             after: dict | None = None) -> dict:
    """Run ``{key: Task}`` on ``n_jobs`` lanes, with a progress bar in rollouts (:class:`_Progress`);
    ``{key: result}``, of the given tasks and of every task an :class:`After` made.

    On the local backend the lanes are this process and ``n_jobs - 1`` joblib
    (loky) workers (:func:`smc_tune.pool.run_lanes`); on Dask, the cluster's
    workers.  Tasks are dispatched longest first (``Task.cost``), so that a long
    task does not start last and leave the other lanes idle, the fillers
    (``Task.filler``) after the others; each result comes back under its task's
    key.  ``after``, ``{name: After}``, is the work made from results: its tasks
    join the queue as soon as what they need is in, while the others still run,
    ahead of the waiting fillers and of any waiting task shorter than they are.
    ``times``, if given, receives ``(key, label, start, seconds)`` of each task as
    it ends (``start`` on the :func:`time.time` clock, the same in every local
    process).
    """
    q = _Queue(tasks, after)
    items = q.items
    first = sorted(range(len(items)), key=q.order) + q.ready()
    n_jobs = study.spec.n_jobs if q.waiting else min(study.spec.n_jobs, max(1, len(items)))
    bar = tqdm(total=sum(t.cost for t in items), desc=f"{study.name} {desc}", unit=" rollouts", unit_scale=True,
               disable=quiet, file=sys.stderr, bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt}{unit} "
                                                          "[{elapsed}<{remaining}{postfix}]")
    progress = _Progress(bar, items)
    sent: dict = {}  # id -> Shared: the study and the case lists are pickled once, not once per task

    def call(i, shared: bool = False):
        args = _shared_args(items[i].args, sent) if shared else items[i].args
        return _indexed, (i, items[i].fn, *args)

    def record(i, r, start, took) -> list:
        """Task ``i``'s result in; the indices of the tasks that it makes ready."""
        q.results[q.keys[i]] = r
        if times is not None:
            times.append((q.keys[i], items[i].label, start, took))
        progress.finished_task(i)
        new = q.ready()
        progress.added(new)
        return new

    try:
        if study.spec.backend == "dask":
            _on_dask(study, n_jobs, [call(i, True) for i in first], lambda *out: [call(i, True) for i in record(*out)])
        else:
            queued = list(first)  # run_lanes' call k is task queued[k]

            def more(k, out):
                new = record(*out)
                queued.extend(new)
                return [call(i) for i in new]

            run_lanes([call(i) for i in first], n_jobs, more, for_workers=lambda a: a[:2] + _shared_args(a[2:], sent),
                      rank=lambda k: q.order(queued[k]))
    finally:
        progress.close()
    if q.waiting:
        raise RuntimeError(f"work never made (what it needs never finished): {sorted(map(str, q.waiting))}")
    return {k: q.results[k] for k in q.keys}


def _on_dask(study, n_jobs: int, calls, record) -> None:
    """Run ``(fn, args)`` calls on a Dask cluster (the study's scheduler, or a local one), ``record``-ing each
    result as it ends; the calls ``record`` returns are submitted at once.  (distributed is imported here: an
    optional dependency.)"""
    from distributed import Client, LocalCluster, as_completed

    if study.spec.dask_scheduler:
        client, cluster = Client(study.spec.dask_scheduler), None
    else:
        cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    tag = uuid.uuid4().hex

    def submit(n, fn, args):
        return client.submit(fn, *args, key=f"smc_tune-{tag}-{n}", pure=False)

    try:
        futures = as_completed([submit(n, f, a) for n, (f, a) in enumerate(calls)])
        n = len(calls)
        for fut in futures:
            for f, a in record(*fut.result()) or ():
                futures.add(submit(n, f, a))
                n += 1
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


class Shared:
    """An argument that many tasks of one :func:`parallel` call receive: pickled once in the main process,
    unpickled once per worker process.

    The study (about 300 kB pickled) and its lists of cases go to every task;
    pickling them for each task cost the main process 60 ms a task (time taken
    from the two busy workers on two cores) and each worker 30 ms to read them
    back.  A worker keeps the last few it read (:data:`_KEPT`), by a key that is
    new for every :func:`parallel` call, so a task never sees another call's
    object; within a call the tasks of one worker share it, as they share the
    main process's objects when ``n_jobs`` is 1.
    """

    __slots__ = ("key", "blob")

    def __init__(self, obj):
        self.key = uuid.uuid4().hex
        self.blob = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)

    def __reduce__(self):
        return _receive, (self.key, self.blob)


_KEPT: OrderedDict = OrderedDict()  # key -> object, in a worker (the newest last)
_KEEP = 16


def _receive(key: str, blob: bytes):
    obj = _KEPT.get(key)
    if obj is None:
        obj = pickle.loads(blob)
        _KEPT[key] = obj
        while len(_KEPT) > _KEEP:
            _KEPT.popitem(last=False)
    else:
        _KEPT.move_to_end(key)
    return obj


def _shared_args(args, sent: dict) -> tuple:
    """``args`` with the study and every list or tuple argument replaced by one :class:`Shared` per object."""
    out = []
    for a in args:
        if isinstance(a, Study) or (isinstance(a, (list, tuple)) and a):
            if id(a) not in sent:  # (the task list holds the object, so its id stays its own meanwhile)
                sent[id(a)] = Shared(a)
            a = sent[id(a)]
        out.append(a)
    return tuple(out)


def _indexed(i, fn, *args):
    """Task ``i``: ``(i, result, start, seconds)``."""
    start, t0 = time.time(), time.perf_counter()
    r = fn(*args)
    return i, r, start, time.perf_counter() - t0


def _objective(study, space, cases, rule=None, spec: CostSpec | None = None, stop_early=False,
               n_threads: int = 1) -> Objective:
    return Objective.from_cases(space, cases, study.spec.sim_config(rule=rule), spec or study.spec.objective,
                                n_threads=n_threads, seed=study.spec.seed, stop_early=stop_early,
                                reference=study.baseline_gains().as_array())



def run_name(label: str, variant: str, seed: int, n_seeds: int) -> str:
    """``cma-es``, ``cma-es[away]``, ``cma-es[away]#3`` (the seed shown when there are several)."""
    return label + (f"[{variant}]" if variant else "") + (f"#{seed}" if n_seeds > 1 else "")


@dataclass(frozen=True)
class SearchPoint:
    """A point a search found: the evaluation that found it, its training J, its gains and its rule (a
    candidate for validation, or where the search ended)."""

    n_eval: int
    fun: float | None
    gains: Gains
    rule: dict

    def row(self, name: str) -> tuple:
        """``(name, gains, rule)``, as the scoring tasks take a row."""
        return name, self.gains.as_array(), self.rule


@dataclass(frozen=True)
class SearchOutcome:
    """One search run: an optimizer under one rule variant and one seed (:func:`run_optimizer`), its last
    improvements for validation to choose among, and (:func:`search_and_check`) their scores."""

    name: str
    """the run's name (:func:`run_name`), and its journal's"""
    label: str
    variant: str
    tune_rule: bool
    method: str
    seed: int
    fun: float | None
    """the training J where the search ended"""
    feasible: bool
    n_evaluations: int
    wall_time: float
    stop_reason: str
    message: str
    history: list
    """``(evaluation, best feasible J, its coordinates)`` at each improvement"""
    replayed: int
    """evaluations replayed from the journal (a resume)"""
    end: SearchPoint
    """where the search ended"""
    candidates: tuple
    """its last improvements (:class:`SearchPoint`), the latest first"""
    scores: dict = field(default_factory=dict)
    """set name -> candidate name -> part -> result (:func:`score_rows`)"""

    @property
    def checked(self) -> tuple:
        """The points validation chooses among: the last improvements, or the end when it kept none."""
        return self.candidates or (self.end,)

    def candidate_name(self, c: SearchPoint) -> str:
        """``cma-es#1@420``: a candidate, by the evaluation that found it."""
        return f"{self.name}@{c.n_eval}"


@dataclass(frozen=True)
class SearchJob:
    """One search to run: an optimizer under one rule variant and one seed, on the training cases, from a start;
    its candidates then scored on ``checks`` (:func:`search_and_check`)."""

    opt: Any
    """the optimizer's entry of the study file (:class:`~smc_tune.study.schema.OptimizerSpec`)"""
    variant: str
    """the rule variant's name ('' for none)"""
    fixed: dict
    """the rule settings the variant fixes"""
    seed: int
    cases: list
    """the training cases"""
    out: Path
    """the results folder (the journal is under it)"""
    resume: bool
    """replay the journal of an interrupted run"""
    checks: tuple = ()
    """``((set name, parts), ...)``: where the candidates are scored (the validation and training sets)"""
    x0: Gains | None = None
    """where the search starts (None: the study's start)"""

    @property
    def name(self) -> str:
        """The run's name (:func:`run_name`), and its journal's."""
        return run_name(self.opt.label, self.variant, self.seed, self.opt.seeds)

    @property
    def journal(self) -> Path:
        """The run's journal file."""
        return Path(self.out) / "journal" / f"{self.name}.jsonl"


def run_optimizer(study, job: SearchJob) -> SearchOutcome:
    """One search (:class:`SearchJob`): an optimizer under one rule variant and one seed, on the training cases,
    from the job's start."""
    opt, fixed, seed, cases = job.opt, job.fixed, job.seed, job.cases
    space = study.space(opt.tune_rule, fixed, mixed=opt.mixed, variants=opt.variants)
    obj = _objective(study, space, cases, fixed, study.spec.objective.for_search(), stop_early=True)
    y0 = np.log(study.start_gains() if job.x0 is None else job.x0.as_array())
    if opt.tune_rule:
        cs = study.spec.sim_config(rule=fixed).controller
        # A mixed search starts between the choices of each categorical setting (the coordinate's middle).
        current = {**rule_values(cs), **{n: (len(ch) - 1) / 2.0 for n, ch in space.choices.items()}}
        y0 = np.concatenate([y0, [space._to_y1(n, current[n]) for n in space.rule_names]])
        y0[N_GAINS:] = np.clip(y0[N_GAINS:], 0.0, 1.0)
    name, path = job.name, job.journal
    cache = read_journal(path) if job.resume else {}
    journal = Journal(path, job.resume)
    try:
        res = minimize(obj, y0, opt.method, budget=opt.budget, seed=seed, options=opt.options,
                       stall=opt.stall, stall_tol=opt.stall_tol,
                       journal=journal, cache=cache, presample=opt.presample)
    finally:
        journal.close()
    if job.resume:
        order_journal(path)  # (evaluations made again take their original places)
    history = [list(h) for h in res.history]
    # The last improvements of the search, for validation to choose among (a later one may fit the
    # training cases more closely than it holds on others).
    cands, seen = [], []
    for n_eval, fun, x in reversed(history):
        if x is None or fun is None or any(c.n_eval == n_eval for c in cands) or x in seen:
            continue
        xd = dict(zip(space.names, x))
        cands.append(SearchPoint(n_eval, fun, Gains(*(xd[g] for g in GAIN_NAMES)), {**fixed, **space.rule_of(xd)}))
        seen.append(x)
        if len(cands) >= study.spec.analysis.candidates:
            break
    end = SearchPoint(res.n_evaluations, res.fun, Gains(*(res.x[g] for g in GAIN_NAMES)),
                      {**fixed, **space.rule_of(res.x)})
    return SearchOutcome(name=name, label=opt.label, variant=job.variant, tune_rule=opt.tune_rule, method=res.method,
                         seed=res.seed, fun=res.fun, feasible=res.feasible, n_evaluations=res.n_evaluations,
                         wall_time=res.wall_time, stop_reason=res.stop_reason, message=res.message,
                         history=history, replayed=len(cache), end=end, candidates=tuple(cands))


def search_and_check(study, job: SearchJob) -> SearchOutcome:
    """One search (:func:`run_optimizer`), then its candidates scored on the job's ``checks`` (the validation
    and training sets) in the same task, in ``scores``.

    A run's validation needs its own candidates only, so it starts as soon as the
    run ends, on the same worker: no phase boundary between the searches and the
    validation, where one worker would wait for the other's last search.
    """
    r = run_optimizer(study, job)
    rows = [c.row(r.candidate_name(c)) for c in r.checked]
    return replace(r, scores={set_name: score_rows(study, rows, parts) for set_name, parts in job.checks})


def _part_result(v, b: int, names) -> dict:
    """Row ``b`` of a verdict on one part: its statistics and per-case metrics."""
    st = {k: float(a[b]) for k, a in v.stats.items()}
    cases = {k: [float(x) for x in v.metrics[k][b]] for k in CASE_METRICS if k in v.metrics}
    return {"objective": float(v.value[b]), "feasible": bool(v.feasible[b]), "reason": v.reason[b],
            "collisions": f"{int(st['n_collided'])}/{int(st['n_cases'])}", **st,
            "case_names": list(names), "cases": cases}


def score_rows(study, rows, parts, spec: CostSpec | None = None, against: dict | None = None) -> dict:
    """Score ``(name, gains, rule)`` rows on ``[(label, cases), ...]``: ``{name: {label: result}}``.

    Each part is judged on its own (the study's objective and constraints over
    its cases); rows that share a rule share one batched simulator call.  With
    ``against = {label: the baseline's result}``, each such part's result also
    holds ``vs_baseline``, its bootstrap intervals against the baseline
    (:func:`~smc_tune.study.selection.bootstrap_differences`, the study's
    resamples and seed), computed here on the worker.
    """
    spec = spec or study.spec.objective
    cases = [c for _, cs in parts for c in cs]
    ref = reference_on(cases, study.spec.sim_config(), study.baseline_gains().as_array(), spec, study.spec.seed)
    bounds, at = [], 0
    for label, cs in parts:
        bounds.append((label, at, at + len(cs)))
        at += len(cs)
    groups: dict = {}
    for name, g, rule in rows:
        groups.setdefault(json.dumps(rule or {}, sort_keys=True), []).append((name, np.asarray(g, dtype=float)))
    out = {}
    for key, members in groups.items():
        rule = json.loads(key)
        sim = Simulator.of_cases(cases, study.spec.sim_config(rule=rule), n_threads=1, seed=study.spec.seed)
        res = sim.run(np.array([g for _, g in members]))
        for label, lo, hi in bounds:
            sl = {k: v[:, lo:hi] for k, v in res.metrics.items()}
            v = judge(sl, spec, sim.scenarios[lo:hi], None if ref is None else {k: r[lo:hi] for k, r in ref.items()},
                      draw_groups(sim.scenarios[lo:hi], [c.plant for c in cases[lo:hi]]))
            for b, (name, _) in enumerate(members):
                out.setdefault(name, {})[label] = _part_result(v, b, sim.names[lo:hi])
    if against:
        parts_vs = [(part, against[label]) for res in out.values() for label, part in res.items() if label in against]
        for (part, _), iv in zip(parts_vs, intervals(study, parts_vs)):
            part["vs_baseline"] = iv
    return out


def intervals(study, pairs) -> list:
    """Bootstrap intervals of ``(row's part result, baseline's part result)`` pairs (see :func:`score_rows`)."""
    n_boot, seed = study.spec.analysis.bootstrap, study.spec.seed
    return [bootstrap_differences(a, b, n_boot, seed) for a, b in pairs]


#: Sweep points per batch of a sweep chunk: a chunk's memory stays bounded (a batch holds every rollout's
#: state), and smaller batches cost more per point (128: 7 %, 64: 10 %, against one batch of 1,500; 256: none).
SWEEP_PIECE = 256


def sweep_chunk(study, X, cases, rule) -> dict:
    """Objective and feasibility of the sweep points ``X`` (rows of :meth:`Study.sweep_points`) on the training
    cases under a fixed rule; the points too."""
    X = np.asarray(X, dtype=float)
    obj = _objective(study, study.space(False), cases, rule)
    value, feasible = [], []
    for piece in np.array_split(X, max(1, -(-len(X) // SWEEP_PIECE))):
        ev = obj.evaluate_x(piece)
        value += ev.value.tolist()
        feasible += ev.feasible.tolist()
    return {"points": X, "value": value, "feasible": feasible}


def traces_task(study, cases, runs) -> list:
    """Per-control-step traces of ``(name, gains, rule)`` runs on cases: one batched call per rule."""
    out = [{"scenario": c.scenario.name, "traces": {}} for c in cases]
    for name, g, rule in runs:
        sim = Simulator.of_cases(cases, study.spec.sim_config(rule=rule), seed=study.spec.seed)
        tr = sim.run(np.asarray(g, dtype=float)[None, :], traces=True).traces
        for m in range(len(cases)):
            out[m]["traces"][name] = {k: tr[k][0, m] for k in TRACE_COLUMNS}
    return out


class LawOnBound(NamedTuple):
    """One law's ISE on an obstacle-free case, and the bound solved from its trace (:func:`bound_law`)."""

    name: str
    ise: float
    ocp: OCPBound


def bound_law(study, case, name: str, g, rule) -> LawOnBound:
    """One law's ISE on an obstacle-free case and the optimal-control ISE bound solved from its trace (a part
    of :func:`bound_of`: the laws are parts so that the lanes share the solves, and the baseline's runs beside
    the searches)."""
    cfg = study.spec.sim_config(plant=case.plant, rule=rule)
    sim = Simulator.of_cases([case], cfg, seed=study.spec.seed)
    tr = sim.run(np.asarray(g, dtype=float)[None, :], traces=True)
    guess = guess_from_traces({k: v[0, 0] for k, v in tr.traces.items()})
    return LawOnBound(name, float(tr.metrics["ise"][0, 0]),
                      ocp_bound(case.scenario, study.spec.sim_config(plant=case.plant), guess=guess))


def bound_of(parts: list, own: OwnTuning | None = None) -> Bound:
    """Optimal-control ISE bound of an obstacle-free case, and the laws' ISE there, from the :func:`bound_law`
    parts of its laws (in the order of the laws: the first of equal bounds is kept); ``own``: the law tuned on
    the case, kept with it."""
    laws = {p.name: p.ise for p in parts}
    results = [p.ocp for p in parts]
    ok = [r for r in results if r.status == "optimal"] or results
    b = min(ok, key=lambda r: r.ise)
    mine = [n for n in laws if n.startswith("tuned on ")]
    law = mine[0] if mine else min(laws, key=laws.get)
    return Bound(ise=b.ise, status=b.status, laws=laws, best_law=law,
                 ratio=laws[law] / b.ise if b.ise > 0 else math.inf, limits=b.limits, own_tuning=own)


def tune_on_case(study, case, budget: int, seed: int) -> OwnTuning:
    """The law's own best on one obstacle-free case (CMA-ES over the gains), for the headroom."""
    return tune_on_cases(study, [case], budget, seed)


def tune_on_cases(study, cases, budget: int, seed: int) -> OwnTuning:
    """The law's own best on obstacle-free cases (CMA-ES over the gains, the study's objective and
    constraints): the headroom of the bound, and the ``free_paths`` start of the searches."""
    obj = _objective(study, study.space(False), cases)
    res = minimize(obj, np.log(study.start_gains()), "cma-es", budget=budget, seed=seed,
                   options={"popsize": 12, "sigma0": 0.5, "restarts": 2, "stagnation": 1e-3})
    return OwnTuning(gains=[res.x[n] for n in GAIN_NAMES], fun=res.fun, stop_reason=res.stop_reason)


def sensitivity_task(study, best, cases) -> Sensitivity:
    """The sensitivity of the training objective around the best row (an ``OptimizerRow``): its gains and the
    rule settings it searched (:func:`smc_tune.tuning.analysis.sensitivity`)."""
    fixed = {k: v for k, v in best.rule.items() if k not in study.spec.search.rule or not best.tune_rule}
    space = study.space(best.tune_rule, fixed)
    obj = _objective(study, space, cases, fixed)
    x = np.array([best.gains[n] for n in GAIN_NAMES] + [best.rule[n] for n in space.rule_names])
    sens = sensitivity(obj, x, loss=study.spec.analysis.sensitivity_loss, seed=study.spec.seed)
    return replace(sens, around=best.name)
