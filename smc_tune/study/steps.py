"""The steps of a study, each a small record with the steps it needs named, and :func:`declare`, the graph.

What a study computes, step by step (each step's value in brackets):

- ``start`` (the gains tuned on the training set's obstacle-free cases), with ``start: free_paths`` only;
- ``baseline <set>`` and ``baseline ideal <set>`` (the paper's gains scored on a set, on the study's plant and
  on the ideal one);
- ``own <case>`` (the law tuned on one obstacle-free case: the bound's headroom);
- ``search <optimizer>`` (its runs, each with its candidates' validation), after ``start``;
- ``polish <optimizer>`` (its runs from its source's row), after ``search <source>``;
- ``test <optimizer>`` (its row on the test set, with intervals against the baseline), after its runs;
- ``choice`` (every optimizer's row through the gate, the best, the combinations, the trade-off), after every
  search and polish;
- ``held-out`` (the combinations on every set, the optimizers' validation intervals), after ``choice``;
- ``sweep <name>`` (before the search when its rule is known then, else after ``choice``);
- ``bound baseline <case>`` and ``bound <case>`` (the optimal-control bound on a free case);
- ``traces`` and ``sensitivity``, after ``choice``.

:func:`smc_tune.study.graph.run_graph` runs them; :mod:`smc_tune.study.runner` reads their values into the
study's result.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..model.plant import load_profile
from ..model.scenario import scenario_key
from ..runtime.records import GAIN_NAMES, Gains
from ..tuning.baseline import paper_rule
from ..tuning.optimize import METHODS
from . import tasks as T
from .draws import draws_task
from .graph import Step
from .result import Gate, OptimizerRow, PartScore, Row, RunRecord, VsBaseline
from .schema import SET_NAMES, Study, SweepSpec
from .selection import choose, front_point, gate, mark_front, seed_spread, select_runs

__all__ = ["Run", "Choice", "declare", "sweep_chunks", "scores_of", "intervals_of", "fill_baselines",
           "free_cases", "trace_groups"]

#: The phases a step's task times are filed under in the summary.
SEARCH, POLISH, HELD_OUT, START = "search", "polish", "held_out_and_analyses", "start"


# ---------------------------------------------------------------------------
# What every step reads
# ---------------------------------------------------------------------------

@dataclass
class Run:
    """A study being run: its file, folder, sets, clocks and the paper's gains as rows (``base``)."""

    study: Study
    out: Path
    resume: bool
    quiet: bool
    base: dict = field(default_factory=dict)  # "baseline" (and "ideal") -> Row, scores filled as they come in
    t0: float = field(default_factory=time.perf_counter)
    t0_clock: float = field(default_factory=time.time)

    @property
    def sets(self) -> dict:
        """The study's sets: name -> ``[(part label, cases), ...]``."""
        return self.study.sets

    @property
    def gate_set(self) -> str:
        """The set that gates and chooses: validation, or train when there is none."""
        return "validation" if self.sets["validation"] else "train"

    @property
    def train_cases(self) -> list:
        """Every training case, in order (what the searches see)."""
        return [c for _, cs in self.sets["train"] for c in cs]

    @property
    def checks(self) -> list:
        """``[(set name, parts), ...]`` a search's candidates are scored on in its own task: validation, train."""
        return ([("validation", self.sets["validation"])] if self.sets["validation"] else []) + \
            [("train", self.sets["train"])]


@dataclass
class Choice:
    """The gate and the choice: every optimizer's row, the best that passes (or None), the combinations (the
    paper's gains with the best's rule, and the reverse), and the trade-off's points on the gate's set."""

    optimizers: list
    best: OptimizerRow | None
    combinations: list
    front: list


def make_row(name, kind, gains, rule=None, **extra) -> Row:
    return Row(name=name, kind=kind, gains=dict(gains), rule=dict(rule or {}),
               root_margin=Gains(**gains).root_margin, **extra)


def baseline_rows(run: Run) -> dict:
    """The paper's gains as rows: on the study's plant, and on the ideal plant when the study's is another."""
    spec = run.study.spec
    g = run.study.baseline_gains()
    gains = {n: getattr(g, n) for n in GAIN_NAMES}
    rule = paper_rule()  # (the paper's as written, not the study's starting rule)
    rows = {"baseline": make_row("baseline", "baseline", gains, rule, source=str(spec.baseline))}
    if spec.plant() != load_profile("ideal"):
        rows["ideal"] = make_row("baseline (ideal plant)", "baseline", gains, rule, source=str(spec.baseline),
                                 profile="ideal")
    return rows


def spec_of(row) -> tuple:
    """``(name, gains, rule)`` of a row, as the scoring tasks take it."""
    return row.name, np.array([row.gains[n] for n in GAIN_NAMES]), row.rule


def scores_of(parts: dict) -> dict:
    """Part results from a task as records (each part's intervals against the baseline set apart)."""
    return {label: PartScore.model_validate({k: v for k, v in p.items() if k != "vs_baseline"})
            for label, p in parts.items()}


def intervals_of(parts: dict) -> dict:
    """The intervals against the baseline that a scoring task computed with the part results (those that have
    them), as records."""
    return {label: VsBaseline.model_validate(p["vs_baseline"]) for label, p in parts.items() if "vs_baseline" in p}


def score_task(run: Run, row: Row, set_name: str, against: dict | None = None) -> T.Task:
    """The task that scores one row on one set (with ``against``, the baseline's raw part results: the
    intervals against it are computed in the task)."""
    parts = run.sets[set_name]
    return T.Task(f"score {set_name}", T.score_rows, (run.study, [spec_of(row)], parts, None, against),
                  cost=float(sum(len(cs) for _, cs in parts)))


def fill_baselines(run: Run, values: dict) -> None:
    """The baseline rows' scores from the ``baseline`` steps' values in ``values`` (those done), and their
    gates."""
    for key, row in run.base.items():
        for s in SET_NAMES:
            got = values.get(BaselineScores(run, key, s).name)
            if got is not None:
                setattr(row, s, scores_of(got))
    for row in run.base.values():
        row.gate = gate(row.scores(run.gate_set), run.gate_set)


def raw_baseline(run: Run) -> dict:
    """The baseline's part results, by set, as the plain dictionaries the tasks compute intervals with."""
    return {s: {label: p.model_dump() for label, p in run.base["baseline"].scores(s).items()} for s in SET_NAMES}


def obstacle_free(run: Run, sets=SET_NAMES) -> list:
    """``(set, part, case)`` of the obstacle-free cases of ``sets``, once each by scenario content and set-up
    (its first draw)."""
    seen, out = set(), []
    for s in sets:
        for label, cs in run.sets[s]:
            for c in cs:
                key = (scenario_key(c.scenario), c.setup)
                if not c.scenario.obstacle_list() and key not in seen:
                    seen.add(key)
                    out.append((s, label, c))
    return out


def free_cases(run: Run) -> list:
    """The obstacle-free cases of every set, once each by scenario (for the bound and the law's own tuning)."""
    return [c for _, _, c in obstacle_free(run)] if run.study.spec.analysis.bound else []


# ---------------------------------------------------------------------------
# The steps
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Start(Step):
    """The gains tuned on the training set's obstacle-free cases, where the searches start."""

    run: Run
    name = "start"
    phase = START

    def tasks(self, values):
        study = self.run.study
        free = [c for c in self.run.train_cases if not c.scenario.obstacle_list()]
        budget = study.spec.analysis.own_budget
        return {"start": T.Task("start on the free paths", T.tune_on_cases, (study, free, budget, study.spec.seed),
                                float(budget * len(free)))}

    def value(self, values, results):
        return results["start"]


@dataclass(frozen=True, eq=False)
class BaselineScores(Step):
    """The paper's gains (``row``: "baseline", or "ideal" for the ideal plant) scored on one set."""

    run: Run
    row: str
    set_name: str

    @property
    def name(self):
        return f"baseline {self.row} {self.set_name}"

    def tasks(self, values):
        run = self.run
        r = run.base[self.row]
        if self.row == "baseline":
            return {"score": score_task(run, r, self.set_name)}
        ideal = load_profile("ideal")
        on_ideal = [(lb, [_on_plant(c, ideal) for c in cs]) for lb, cs in run.sets[self.set_name]]
        return {"score": T.Task(f"ideal {self.set_name}", T.score_rows, (run.study, [spec_of(r)], on_ideal),
                                float(sum(len(cs) for _, cs in on_ideal)))}

    def value(self, values, results):
        return results["score"][self.run.base[self.row].name]


def _on_plant(case, plant):
    return replace(case, plant=replace(plant))


@dataclass(frozen=True, eq=False)
class OwnTuning(Step):
    """The law's own best on one obstacle-free case (the headroom of its bound)."""

    run: Run
    case: Any

    @property
    def name(self):
        return f"own {self.case.scenario.name}"

    def tasks(self, values):
        study = self.run.study
        budget = study.spec.analysis.own_budget
        return {"own": T.Task(f"tune on {self.case.scenario.name}", T.tune_on_case,
                              (study, self.case, budget, study.spec.seed), float(budget))}

    def value(self, values, results):
        return results["own"]


@dataclass(frozen=True, eq=False)
class Search(Step):
    """An optimizer under every rule variant and seed, each run followed by its candidates' validation; its
    value is the runs' results, in order."""

    run: Run
    opt: Any

    @property
    def name(self):
        return f"search {self.opt.label}"

    @property
    def needs(self):
        return ("start",) if self.run.study.spec.start == "free_paths" else ()

    def tasks(self, values):
        run, study, o = self.run, self.run.study, self.opt
        start = values.get("start")
        x0 = None if start is None else Gains(*start.gains)
        n = len(run.train_cases)
        first = study.spec.seed if o.seed is None else o.seed
        tasks = {}
        for vname, fixed in study.variants(o):
            for s in range(first, first + o.seeds):
                job = T.SearchJob(o, vname, fixed, s, run.train_cases, run.out, run.resume, tuple(run.checks), x0)
                tasks[job.name] = T.Task(job.name, T.search_and_check, (study, job),
                                         METHODS[o.method].cost(o.budget, o.options) * n, watch=str(job.journal),
                                         per_line=float(n))
        return tasks

    def value(self, values, results):
        return list(results.values())


@dataclass(frozen=True, eq=False)
class Polish(Step):
    """A second stage: an optimizer's runs (one per seed) from the row its source chose, under that row's rule;
    none if the source chose nothing."""

    run: Run
    opt: Any
    phase = POLISH

    @property
    def name(self):
        return f"polish {self.opt.label}"

    @property
    def needs(self):
        return (f"search {self.opt.polish}",)

    def tasks(self, values):
        run, study, o = self.run, self.run.study, self.opt
        src = {r.name: r for r in rows_of(run, values[self.needs[0]])[0]}.get(o.polish)
        if src is None:
            return {}
        x0 = Gains(**{n: src.gains[n] for n in GAIN_NAMES})
        first = study.spec.seed if o.seed is None else o.seed
        n = len(run.train_cases)
        tasks = {}
        for s in range(first, first + o.seeds):
            job = T.SearchJob(o, "", dict(src.rule), s, run.train_cases, run.out, run.resume, tuple(run.checks), x0)
            tasks[job.name] = T.Task(job.name, T.search_and_check, (study, job), float(o.budget * n),
                                     watch=str(job.journal), per_line=float(n))
        return tasks

    def value(self, values, results):
        return list(results.values())


def runs_step(o) -> str:
    """The name of the step whose value is an optimizer's runs."""
    return f"polish {o.label}" if o.polish is not None else f"search {o.label}"


def _baseline_steps(run: Run) -> tuple:
    return tuple(BaselineScores(run, key, s).name for key in run.base for s in SET_NAMES if run.sets[s])


@dataclass(frozen=True, eq=False)
class TestScores(Step):
    """An optimizer's row on the test set, with its intervals against the baseline: it needs its own runs and
    the baseline only, so it runs while the other searches go on."""

    run: Run
    opt: Any
    phase = HELD_OUT

    @property
    def name(self):
        return f"test {self.opt.label}"

    @property
    def needs(self):
        return (runs_step(self.opt),) + _baseline_steps(self.run)

    def tasks(self, values):
        run = self.run
        if not run.sets["test"]:
            return {}
        fill_baselines(run, values)
        rows, _ = rows_of(run, values[runs_step(self.opt)])
        against = raw_baseline(run)["test"]
        return {(row.name, "test"): score_task(run, row, "test", against) for row in rows}


@dataclass(frozen=True, eq=False)
class ChoiceStep(Step):
    """Every optimizer's row through the gate, and the best among them (:class:`Choice`)."""

    run: Run
    name = "choice"

    @property
    def needs(self):
        opts = self.run.study.spec.optimizers
        return tuple(runs_step(o) for o in opts) + _baseline_steps(self.run)

    def value(self, values, results) -> Choice:
        run = self.run
        fill_baselines(run, values)
        opts = run.study.spec.optimizers
        runs = [r for o in opts if o.polish is None for r in values[runs_step(o)]] + \
            [r for o in opts if o.polish is not None for r in values[runs_step(o)]]
        return gate_and_choose(run, runs)


class _AfterChoice(Step):
    """A step of the held-out phase that needs the choice alone."""

    needs = ("choice",)
    phase = HELD_OUT


@dataclass(frozen=True, eq=False)
class HeldOut(_AfterChoice):
    """The combinations on every set (the test's with intervals), and the optimizers' validation intervals."""

    run: Run
    name = "held-out"

    def tasks(self, values):
        run, chosen = self.run, values["choice"]
        raw = raw_baseline(run)
        tasks = {}
        for row in chosen.combinations:
            if run.sets["test"]:
                tasks[(row.name, "test")] = score_task(run, row, "test", raw["test"])
            if run.sets["validation"]:
                tasks[(row.name, "validation")] = score_task(run, row, "validation", raw["validation"])
            tasks[(row.name, "train")] = score_task(run, row, "train")
        pairs = validation_parts(chosen)
        if pairs:
            tasks["intervals"] = T.Task("intervals", T.intervals, (run.study, [
                (row.scores("validation")[label].model_dump(), raw["validation"][label]) for row, label in pairs]))
        return tasks


def validation_parts(chosen: Choice) -> list:
    """``(optimizer row, part)`` of every validation part, in the order of the ``intervals`` task's results."""
    return [(row, label) for row in chosen.optimizers for label in row.scores("validation")]


def sweep_chunks(study: Study, n: int) -> list:
    """The row indices of a sweep's tasks: four chunks per lane, the fillers that even out the lanes' ends.

    Their sizes fall linearly from 1.75 to 0.25 times the mean: dispatched longest first, a study ends on
    its smallest chunks (a seventh of the largest), so the lanes run out of work at nearly the same time."""
    m = max(1, min(n, 4 * study.spec.n_jobs))
    w = np.linspace(1.75, 0.25, m)  # (one chunk: all n)
    edges = np.round(np.concatenate([[0], np.cumsum(w)]) / w.sum() * n).astype(int)
    for i in range(1, m):  # (every chunk has a point: m <= n)
        edges[i] = max(edges[i], edges[i - 1] + 1)
    for i in range(m - 1, 0, -1):
        edges[i] = min(edges[i], edges[i + 1] - 1)
    return [np.arange(a, b) for a, b in zip(edges[:-1], edges[1:])]


def early_sweep(study: Study, sw: SweepSpec) -> bool:
    """Whether a sweep's rule is known before the search, so that it runs beside the searches rather than after
    them: the paper's literal rule, or the best's when no optimizer tunes the rule (every result's is then the
    study's own)."""
    return sw.rule == "literal" or not any(o.tune_rule for o in study.spec.optimizers)


@dataclass(frozen=True, eq=False)
class Sweep(Step):
    """A sweep of the gains on the training cases, in chunks, under the best's rule or the literal one; its
    value is ``(points, objective, feasible)``."""

    run: Run
    sweep: SweepSpec

    @property
    def name(self):
        return f"sweep {self.sweep.name}"

    @property
    def needs(self):
        return () if early_sweep(self.run.study, self.sweep) else ("choice",)

    @property
    def phase(self):
        return SEARCH if early_sweep(self.run.study, self.sweep) else HELD_OUT

    def tasks(self, values):
        run, sw = self.run, self.sweep
        best = values["choice"].best if "choice" in self.needs else None
        if sw.rule == "literal":
            rule = paper_rule()
        else:  # (the best's; before the choice only when no optimizer tunes the rule: every row's is the study's)
            rule = best.rule if best is not None else {}
        X = run.study.sweep_points(sw)  # (drawn once here, not in each lane)
        return {i: T.Task(f"sweep {sw.name}", T.sweep_chunk, (run.study, X[ch], run.train_cases, rule),
                          float(len(ch) * len(run.train_cases)), filler=True)
                for i, ch in enumerate(sweep_chunks(run.study, sw.n_points))}

    def value(self, values, results):
        n = self.sweep.n_points
        X = np.full((n, len(GAIN_NAMES)), np.nan)
        vals, feas = np.full(n, np.nan), np.zeros(n, bool)
        for i, ch in enumerate(sweep_chunks(self.run.study, n)):
            res = results[i]  # (the points come back with the values)
            X[ch], vals[ch], feas[ch] = res["points"], res["value"], res["feasible"]
        return X, vals, feas


@dataclass(frozen=True, eq=False)
class BaselineBound(Step):
    """The paper's gains' part of an obstacle-free case's bound: it needs no search result."""

    run: Run
    case: Any

    @property
    def name(self):
        return f"bound baseline {self.case.scenario.name}"

    def tasks(self, values):
        name, g, rule = spec_of(self.run.base["baseline"])
        return {0: T.Task("bound", T.bound_law, (self.run.study, self.case, name, g, rule), 1000.0)}

    def value(self, values, results):
        return results[0]


@dataclass(frozen=True, eq=False)
class Bound(Step):
    """The optimal-control ISE bound of an obstacle-free case, and the laws' ISE there (the baseline, the best,
    the law tuned on the case)."""

    run: Run
    case: Any
    phase = HELD_OUT

    @property
    def name(self):
        return f"bound {self.case.scenario.name}"

    @property
    def needs(self):
        c = self.case.scenario.name
        return ("choice", f"own {c}", f"bound baseline {c}")

    def tasks(self, values):
        run, c = self.run, self.case
        best, own = values["choice"].best, values[f"own {c.scenario.name}"]
        laws = [spec_of(best)] if best is not None else []
        if own.gains is not None:
            laws.append((f"tuned on {c.scenario.name}", np.array(own.gains), {}))
        return {i: T.Task("bound", T.bound_law, (run.study, c, name, g, rule), 1000.0)
                for i, (name, g, rule) in enumerate(laws, start=1)}

    def value(self, values, results):
        c = self.case.scenario.name
        return T.bound_of([values[f"bound baseline {c}"], *results.values()], values[f"own {c}"])


def trace_groups(run: Run) -> dict:
    """The traced cases by batch structure (whether they have obstacles, and their physics steps per control
    period: ``"obstacles 10"`` -> [(set, part, case)]): every fixed scenario on each set-up (its first draw),
    a family's first member (the test set's first ``analysis.overlay``), once each."""
    spec = run.study.spec
    groups: dict = {}
    if not spec.analysis.traces:
        return groups
    seen = set()
    rate = spec.config.controller.control_rate
    for s in SET_NAMES:
        for label, cs in run.sets[s]:
            fam = any(c.member for c in cs)
            for c in (cs[: (spec.analysis.overlay if s == "test" else 1)] if fam else cs):
                key = (scenario_key(c.scenario), c.setup)
                if key not in seen:
                    seen.add(key)
                    what = "obstacles" if c.scenario.obstacle_list() else "free"
                    steps = round(c.plant.physics_hz(rate) / rate)
                    groups.setdefault(f"{what} {steps}", []).append((s, label, c))
    return groups



@dataclass(frozen=True, eq=False)
class Traces(_AfterChoice):
    """Per-control-step traces of the baseline and the best on the traced cases; ``[((set, part, case),
    result), ...]``."""

    run: Run
    name = "traces"

    def _runs(self, best) -> list:
        return [spec_of(self.run.base["baseline"])] + ([spec_of(best)] if best is not None else [])

    def tasks(self, values):
        runs = self._runs(values["choice"].best)
        return {k: T.Task("traces", T.traces_task, (self.run.study, [c for _, _, c in g], runs),
                          40.0 * len(g) * len(runs))  # (the one-step traced kernel is slow)
                for k, g in trace_groups(self.run).items()}

    def value(self, values, results):
        return [(item, r) for k, g in trace_groups(self.run).items() for item, r in zip(g, results[k])]


@dataclass(frozen=True, eq=False)
class Sensitivity(_AfterChoice):
    """The sensitivity of the training objective around the best row (None without a best)."""

    run: Run
    name = "sensitivity"

    def tasks(self, values):
        best = values["choice"].best
        if best is None:
            return {}
        return {"s": T.Task("sensitivity", T.sensitivity_task, (self.run.study, best, self.run.train_cases),
                            3000.0)}

    def value(self, values, results):
        return results.get("s")


@dataclass(frozen=True, eq=False)
class PairedFreeDraws(_AfterChoice):
    """The best against the paper's gains over paired draws of every obstacle-free validation and test case
    (``analysis.draws`` of them; nothing without a best)."""

    run: Run
    name = "draws"

    def tasks(self, values):
        best, items = values["choice"].best, obstacle_free(self.run, ("validation", "test"))
        if best is None or not items:
            return {}
        n = self.run.study.spec.analysis.draws
        return {"d": T.Task("paired draws", draws_task, (self.run.study, best, items), 2.0 * n * len(items))}

    def value(self, values, results):
        return results.get("d", [])


def declare(run: Run) -> list[Step]:
    """The graph of a study: its steps, in the order their first tasks are offered to the lanes (the scheduler
    then dispatches what cannot be divided first, the longest first)."""
    spec = run.study.spec
    steps: list[Step] = [Start(run)] if spec.start == "free_paths" else []
    steps += [BaselineScores(run, key, s) for key in run.base for s in SET_NAMES if run.sets[s]]
    cases = free_cases(run)
    steps += [OwnTuning(run, c) for c in cases]
    for o in spec.optimizers:
        steps.append(Polish(run, o) if o.polish is not None else Search(run, o))
    steps += [TestScores(run, o) for o in spec.optimizers]
    steps += [ChoiceStep(run), HeldOut(run)]
    steps += [Sweep(run, sw) for sw in spec.sweeps]
    steps += [BaselineBound(run, c) for c in cases] + [Bound(run, c) for c in cases]
    steps.append(Traces(run))
    if spec.analysis.sensitivity:
        steps.append(Sensitivity(run))
    if spec.analysis.draws:
        steps.append(PairedFreeDraws(run))
    return steps


# ---------------------------------------------------------------------------
# The gate and the choice
# ---------------------------------------------------------------------------

@dataclass
class _Candidate:
    """One of a run's last improvements, scored on the gate's set (and train)."""

    name: str
    search: T.SearchOutcome
    point: T.SearchPoint
    by_set: dict  # set name -> part scores
    gate: Gate

    def scores(self, set_name: str) -> dict:
        return self.by_set.get(set_name) or {}


def _run_record(r: T.SearchOutcome, mine: list, gate_set: str) -> RunRecord:
    """One run: its candidate that passes with the lowest objective on the gate's set, and every candidate."""
    pick = select_runs(mine, gate_set)
    brief = {lb: {k: getattr(p, k) for k in ("objective", "collisions", "clearance_p5", "feasible")}
             for lb, p in pick.scores(gate_set).items()}
    return RunRecord(
        name=r.name, seed=r.seed, variant=r.variant, fun=pick.point.fun,
        feasible=bool(r.candidates) or r.feasible, n_evaluations=r.n_evaluations, wall_time=r.wall_time,
        stop_reason=r.stop_reason, rule=pick.point.rule, gains=pick.point.gains.as_dict(), final_fun=r.fun,
        final_feasible=r.feasible, candidate=pick.name, n_eval=pick.point.n_eval, gate=pick.gate,
        candidates=[{"n_eval": c.point.n_eval, "fun": c.point.fun, "gate": c.gate,
                     gate_set: {lb: p.collisions for lb, p in c.scores(gate_set).items()}} for c in mine],
        **{gate_set: brief})


def _optimizer_row(o, runs: list, cands: dict, gate_set: str) -> OptimizerRow:
    """An optimizer's row: the run its gate chose (that run's chosen candidate), with every run beside it."""
    chosen = select_runs(runs, gate_set)
    c = cands[chosen.candidate]
    r = c.search
    g = c.gate
    return OptimizerRow(
        **make_row(o.label, "optimizer", c.point.gains.as_dict(), c.point.rule).model_dump(
            include={"name", "kind", "gains", "rule", "root_margin"}),
        **c.by_set, gate=g,
        method=r.method, seed=r.seed, n_evaluations=sum(x.n_evaluations for x in runs),
        wall_time=sum(x.wall_time for x in runs), stop_reason=r.stop_reason, history=r.history,
        message=r.message, replayed=r.replayed, tune_rule=r.tune_rule, label=r.label,
        variant=r.variant, run_name=r.name, final_fun=r.fun, final_feasible=r.feasible,
        n_eval=c.point.n_eval, fun=c.point.fun, feasible=chosen.feasible, candidate=chosen.candidate,
        candidates=chosen.candidates, run=chosen.name, spread=seed_spread(runs), runs=runs,
        verdict=f"passes {gate_set}" if g.passed else f"fails {gate_set}: {g.reason}")


def rows_of(run: Run, results: list) -> tuple[list, dict]:
    """Every run's candidates through the gate; per run the candidate, and per optimizer (each with runs in
    ``results``) the run, that pass with the lowest objective on the gate's set.  ``(optimizer rows,
    {name: candidate})``: an optimizer's row depends on its own runs only."""
    on = run.gate_set
    cands, by_run = {}, {}
    for r in results:
        for c in r.checked:
            name = r.candidate_name(c)
            by_set = {s: scores_of(got[name]) for s, got in r.scores.items()}
            cands[name] = _Candidate(name, r, c, by_set, gate(by_set.get(on), on))
            by_run.setdefault(r.name, []).append(cands[name])
    runs = {r.name: _run_record(r, by_run[r.name], on) for r in results}
    optimizers = []
    for o in run.study.spec.optimizers:
        mine = [runs[r.name] for r in results if r.label == o.label]
        if mine:  # (a polish whose source chose nothing has no run)
            optimizers.append(_optimizer_row(o, mine, cands, on))
    return optimizers, cands


def gate_and_choose(run: Run, results: list) -> Choice:
    """The optimizers' rows (:func:`rows_of`) and overall the row that passes with the lowest objective on the
    gate's set."""
    on = run.gate_set
    optimizers, cands = rows_of(run, results)
    best = choose(optimizers, on)
    baseline = run.base["baseline"]
    points = [front_point(0, baseline.name, baseline.gains, baseline.rule, baseline.scores(on),
                          bool(baseline.gate and baseline.gate.passed))]
    for c in cands.values():  # (every validated candidate, in the order found, each numbered)
        points.append(front_point(len(points), c.name, c.point.gains.as_dict(), c.point.rule, c.scores(on),
                                  c.gate.passed))
    combos = []
    if best is not None and best.rule:
        combos = [make_row("paper gains + tuned rule", "combination", baseline.gains, best.rule, from_=best.name),
                  make_row("tuned gains + literal rule", "combination", best.gains, paper_rule(), from_=best.name)]
    return Choice(optimizers, best, combos, mark_front(points))
