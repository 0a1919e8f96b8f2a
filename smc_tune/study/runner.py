"""The study runner, as its phases: searches (each run with its validation), the gate and the choice,
held-out scoring and the analyses, then the files.

Each phase takes and returns named values.  The results of a parallel call come
back under the keys their tasks were given (:func:`smc_tune.study.tasks.parallel`),
never by position or by label.  The phases after the start run as one parallel
call whose later tasks are made from earlier results as soon as those are in
(:class:`~smc_tune.study.tasks.After`): a lane never waits for a phase to end
that its next task does not need, and each task's time is filed under its
phase.  The runner writes ``summary.json`` (from the
:class:`~smc_tune.study.result.StudyResult` it returns), the journal, the sweeps
and the traces; the report and the export are made from the folder afterwards
(:func:`smc_tune.workflow.run_study`).
"""

from __future__ import annotations

import csv
import datetime as _dt
import functools
import re
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from .. import errors
from .._version import __version__
from ..errors import InputError, Interrupted, replaced_whole
from ..model.controller import GAIN_NAMES, Gains
from ..model.plant import load_profile
from ..pool import shutdown_workers
from . import tasks as T
from .journal import Lock, check_identity, identity, read_journal, repair_journal, write_identity
from .result import SCHEMA_VERSION, Gate, OptimizerRow, PartScore, Row, RunRecord, StudyResult, VsBaseline
from .schema import SET_NAMES, Study, SweepSpec, load_study
from .selection import choose, front_point, gate, mark_front, seed_spread, select_runs
from .workers import start_lanes

__all__ = ["execute", "study_identity", "OUTPUTS"]

#: What a study writes into its results folder (a run without --resume removes all of it first).
OUTPUTS = ("journal", "sweeps", "traces", "figures", "summary.json", "report.md", "report.html", "gains.yaml",
           "gains.json")
#: The files a study writes in each of its folders: a new run removes these and leaves anything else (a user's
#: notes, a plot of their own) where it is.
FOLDER_FILES = {"journal": ("*.jsonl", "study.json", "*.part"), "sweeps": ("*.csv", "*.png", "*.part"),
                "traces": ("*.csv", "*.part"), "figures": ("*.png", "*.svg", "*.part")}


def study_identity(study: Study) -> dict:
    """What the numbers of a study depend on, for the journal's fingerprint (see :mod:`.journal`)."""
    spec = study.spec
    settings = spec.model_dump(mode="json", exclude={"n_jobs", "backend", "dask_scheduler", "description"})
    cases = [[c.key, c.scenario.model_dump(mode="json"), asdict(c.plant)] for s in SET_NAMES
             for _, cs in study.sets[s] for c in cs]
    return identity({"settings": settings, "plant": asdict(spec.plant()), "cases": cases, "version": __version__})


def execute(study, *, resume: bool = False, quiet: bool = False, out=None) -> StudyResult:
    """Run a study (a file, or a :class:`~smc_tune.study.schema.Study` loaded from one) and write its results
    folder (summary, journal, sweeps, traces); its result.

    Without ``resume`` the folder's previous outputs are removed first; with it
    the journal must be this study's (:func:`study_identity`).  A lock keeps a
    second run out of the folder while this one runs.  With ``n_jobs`` above 1
    the worker processes stay up for the next call in this process (joblib's
    convention: :func:`smc_tune.pool.shutdown_workers` stops them), and are
    killed if the study fails or is interrupted.
    """
    if isinstance(study, Study):
        start_lanes(study.spec)  # (a pool already up, as run_study's loader starts it, is kept)
    else:
        study = load_study(study, on_valid=start_lanes)  # (the workers start while the sets are drawn)
    out = Path(out) if out else Path("results") / study.spec.name
    try:
        lock = Lock(out)
    except OSError as exc:
        raise InputError(f"cannot create the results folder {out}: {exc.strerror}") from None
    try:
        return _run_locked(study, out, resume, quiet)
    except BaseException:
        shutdown_workers()  # no worker goes on with a failed or interrupted study's tasks
        raise
    finally:
        lock.release()


# ---------------------------------------------------------------------------
# What the phases share
# ---------------------------------------------------------------------------

@dataclass
class Run:
    """A study being run: its file, folder, sets and clocks (what every phase reads)."""

    study: Study
    out: Path
    resume: bool
    quiet: bool
    t0: float = field(default_factory=time.perf_counter)
    t0_clock: float = field(default_factory=time.time)
    task_times: dict = field(default_factory=dict)  # phase -> [(task, start, seconds)]
    phase_times: dict = field(default_factory=dict)
    phase_of: dict = field(default_factory=dict)  # task key -> its phase, for the work made from results

    @property
    def sets(self) -> dict:
        return self.study.sets

    @property
    def gate_set(self) -> str:
        return "validation" if self.sets["validation"] else "train"

    @property
    def train_cases(self) -> list:
        return [c for _, cs in self.sets["train"] for c in cs]

    def parallel(self, phase: str, tasks: dict, after: dict | None = None) -> dict:
        """Run a call's ``{key: Task}`` and the work its ``after`` (:class:`~smc_tune.study.tasks.After`) makes;
        ``{key: result}``.  Each task's time is filed under its phase (:attr:`phase_of`, else ``phase``), and a
        phase's time is the span from its first task's start to its last task's end."""
        times: list = []
        got = T.parallel(self.study, tasks, self.quiet, desc=phase.replace("_", " "), times=times,
                         after=after) if tasks or after else {}
        spans: dict = {}
        for key, label, start, took in times:
            ph = self.phase_of.get(key, phase)
            self.task_times.setdefault(ph, []).append((label, start, took))
            lo, hi = spans.get(ph, (start, start + took))
            spans[ph] = (min(lo, start), max(hi, start + took))
        for ph, (lo, hi) in spans.items():
            self.phase_times[ph] = hi - lo
        return got


def _row(name, kind, gains, rule=None, **extra) -> Row:
    return Row(name=name, kind=kind, gains=dict(gains), rule=dict(rule or {}),
               root_margin=Gains(**gains).root_margin, **extra)


def _spec(row) -> tuple:
    """``(name, gains, rule)`` of a row, as the scoring tasks take it."""
    return row.name, np.array([row.gains[n] for n in GAIN_NAMES]), row.rule


def _scores(parts: dict) -> dict:
    """Part results from a task as records (each part's intervals against the baseline set apart)."""
    return {label: PartScore.model_validate({k: v for k, v in p.items() if k != "vs_baseline"})
            for label, p in parts.items()}


def _intervals(parts: dict) -> dict:
    return {label: VsBaseline.model_validate(p["vs_baseline"]) for label, p in parts.items() if "vs_baseline" in p}


def _score(run: Run, row: Row, set_name: str, against: dict | None = None) -> T.Task:
    """The task that scores one row on one set (with ``against``, the baseline's raw part results: the
    intervals against it are computed in the task)."""
    parts = run.sets[set_name]
    return T.Task(f"score {set_name}", T.score_rows, (run.study, [_spec(row)], parts, None, against),
                  cost=float(sum(len(cs) for _, cs in parts)))


# ---------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------

def _run_locked(study: Study, out: Path, resume: bool, quiet: bool) -> StudyResult:
    run = Run(study, out, resume, quiet)
    _prepare_folder(run)
    base = _baselines(run)
    found = _search_phase(run, base, _start_phase(run, base))
    files = _write_files(run, found["analyses"], found["chosen"]["best"])
    result = _assemble(run, base, found["chosen"], found["analyses"], files, found["start"])
    result.write(out)
    for stale in ("gains.yaml", "gains.json"):
        (out / stale).unlink(missing_ok=True)  # never leave an older export beside a new summary
    return result


def _prepare_folder(run: Run) -> None:
    """Resume (the journal must be this study's; corrupt records are dropped) or start afresh."""
    ident = study_identity(run.study)
    journal = run.out / "journal"
    if run.resume:
        check_identity(journal, ident)
        for j in sorted(journal.glob("*.jsonl")):
            bad = repair_journal(j)
            if bad:
                shown = ", ".join(map(str, bad[:8])) + (" ..." if len(bad) > 8 else "")
                print(f"smc-tune: {j}: {len(bad)} corrupt record(s) skipped (line {shown}); they are evaluated "
                      f"again", file=sys.stderr)
    else:
        for name in OUTPUTS:  # the folder never mixes two studies' outputs (and keeps what is not theirs)
            p = run.out / name
            try:
                if p.is_dir() and not p.is_symlink():
                    for pattern in FOLDER_FILES.get(name, ()):
                        for f in p.glob(pattern):
                            if f.is_file() or f.is_symlink():
                                f.unlink()
                    if not any(p.iterdir()):
                        p.rmdir()
                else:
                    p.unlink(missing_ok=True)
            except OSError as exc:
                raise InputError(f"cannot clear {p} for the new run: {exc.strerror}") from None
    write_identity(journal, ident)


def _baselines(run: Run) -> dict:
    """The paper's gains as rows: on the study's plant, and on the ideal plant when the study's is another."""
    spec = run.study.spec
    g = run.study.baseline_gains()
    gains = {n: getattr(g, n) for n in GAIN_NAMES}
    rows = {"baseline": _row("baseline", "baseline", gains, source=str(spec.baseline))}
    if spec.plant() != load_profile("ideal"):
        rows["ideal"] = _row("baseline (ideal plant)", "baseline", gains, source=str(spec.baseline), profile="ideal")
    return rows


def _free_cases(run: Run) -> list:
    """The obstacle-free cases of every set, once each by scenario (for the bound and the law's own tuning)."""
    if not run.study.spec.analysis.bound:
        return []
    seen = {}
    for s in SET_NAMES:
        for _, cs in run.sets[s]:
            for c in cs:
                if not c.scenario.obstacle_list():
                    seen.setdefault(c.scenario.name, c)
    return list(seen.values())


def _checks(run: Run) -> list:
    """``[(set name, parts), ...]`` a search's candidates are scored on in its own task: validation, train."""
    return ([("validation", run.sets["validation"])] if run.sets["validation"] else []) + \
        [("train", run.sets["train"])]


def _search_tasks(run: Run, x0=None) -> dict:
    """Every optimizer under every rule variant and seed, each followed by its candidates' validation."""
    study, spec = run.study, run.study.spec
    checks = _checks(run)
    n = len(run.train_cases)
    tasks = {}
    for o in spec.optimizers:
        if o.polish is not None:  # (a second stage: _polish_tasks, once its source has run)
            continue
        first = spec.seed if o.seed is None else o.seed
        # An IPOPT start costs about as much as 600 evaluations of the exact simulator.
        cost = (600.0 * o.options.get("starts", 3) if o.method == "casadi" else float(o.budget)) * n
        for vname, fixed in study.variants(o):
            for s in range(first, first + o.seeds):
                name = T.run_name(o.label, vname, s, o.seeds)
                tasks[("search", name)] = T.Task(name, T.search_and_check, (
                    study, o, vname, fixed, s, run.train_cases, run.out, run.resume, checks, x0), cost,
                    watch=str(run.out / "journal" / f"{name}.jsonl"), per_line=float(n))
    return tasks


def _side_tasks(run: Run, base: dict) -> dict:
    """What runs beside the searches: the baselines on every set, the law tuned on each obstacle-free case."""
    study, ideal = run.study, load_profile("ideal")
    tasks = {}
    for s in SET_NAMES:
        if not run.sets[s]:
            continue
        tasks[("baseline", "baseline", s)] = _score(run, base["baseline"], s)
        if "ideal" in base:
            on_ideal = [(lb, [replace(c, plant=replace(ideal)) for c in cs]) for lb, cs in run.sets[s]]
            tasks[("baseline", "ideal", s)] = T.Task(f"ideal {s}", T.score_rows, (
                study, [_spec(base["ideal"])], on_ideal), float(sum(len(cs) for _, cs in on_ideal)))
    for c in _free_cases(run):
        budget = study.spec.analysis.own_budget
        tasks[("own", c.scenario.name)] = T.Task(f"tune on {c.scenario.name}", T.tune_on_case,
                                                 (study, c, budget, study.spec.seed), float(budget))
    return tasks


def _interruptible(run: Run, phase: str, tasks: dict, after: dict | None = None) -> dict:
    """``run.parallel`` of a phase whose interruption leaves a journal to resume from (one clear message)."""
    try:
        return run.parallel(phase, tasks, after)
    except KeyboardInterrupt:
        n = sum(len(read_journal(p)) for p in (run.out / "journal").glob("*.jsonl"))
        how = "terminated (SIGTERM)" if errors.received_signal == "SIGTERM" else "interrupted"
        raise Interrupted(f"{how}: {n} evaluations are journaled in {run.out / 'journal'}; "
                          f"continue with --resume") from None


def _start_phase(run: Run, base: dict) -> dict:
    """Phase 0, with ``start: free_paths`` only: the gains tuned on the training set's obstacle-free cases
    (where the searches then start), with the side tasks beside it.  ``{key: result}`` (empty without it)."""
    study = run.study
    if study.spec.start != "free_paths":
        return {}
    free = [c for c in run.train_cases if not c.scenario.obstacle_list()]
    budget = study.spec.analysis.own_budget
    tasks = {("start",): T.Task("start on the free paths", T.tune_on_cases, (study, free, budget, study.spec.seed),
                                float(budget * len(free))), **_side_tasks(run, base)}
    return _interruptible(run, "start", tasks)


def _search_phase(run: Run, base: dict, started: dict) -> dict:
    """Phases 1 to 3 in one parallel call, each task dispatched as soon as what it needs is in, so that no lane
    waits for a phase to end that its next task does not need:

    - the searches with their validation, and beside them what needs no search result (the side tasks, when no
      start phase ran them; the sweeps of :func:`_early_sweep`; the baseline's part of each bound);
    - each polish once its source's runs are in (:func:`_polish_tasks`), while the other searches go on;
    - an optimizer's test scores once its own runs (and the baseline's) are in: its row depends on nothing else;
    - once every search and polish is in, the gate and the choice (:func:`_gate_and_choose`) and the rest of the
      held-out scoring and analyses (:func:`_held_out_tasks`, the other sweeps, :func:`_analysis_tasks`);
      while the last optimizer's runs still go on, the part of it that needs the choice is made for the choice
      among the runs in (a guess, kept only if the last runs leave the choice standing);
    - on two lanes or more, once every search run but one is in: each polish whose source still runs, made
      from the source's runs in, then the guess of the choice with it (both kept only if the last run leaves the
      source's row, and then the choice, standing), so that the lane the last run leaves idle does that work.

    Fills the baseline rows' scores and gates; ``{"chosen": the choice, "analyses": :func:`_held_out`'s,
    "start": the start phase's tuning or None}``."""
    study = run.study
    start = started.get(("start",))
    _fill_baselines(run, base, started)
    searches = _search_tasks(run, None if start is None else start["gains"])
    side = {} if started else _side_tasks(run, base)
    tasks = {**searches, **_sweep_tasks(run, None, early=True), **_early_bound_tasks(run, base), **side}
    of: dict = {}  # optimizer label -> the keys of its search tasks
    for k, t in searches.items():
        of.setdefault(t.args[1].label, []).append(k)
    polished: dict = {}  # polish label -> the keys of its tasks (once made)
    early: set = set()  # the held-out tasks made before the choice
    box: dict = {}
    ahead: dict = {}  # polish label -> (its source's row, as _same_row, the keys of the polish made from it)
    taken: list = []  # the labels whose polish made ahead is the polish
    lanes = study.spec.n_jobs > 1 or study.spec.backend == "dask"
    scratch = run.out / "journal" / "ahead"  # (the journals of the polishes made ahead; where workers write)

    def phase(name, ts):
        run.phase_of.update(dict.fromkeys(ts, name))
        return ts

    def polish(o, results):
        src = [results[k] for k in of.get(o.polish, ())]
        row = _polish_source(run, o, src) if o.label in ahead else None
        if row is not None and ahead[o.label][0] == _same_row(row):
            polished[o.label] = ahead[o.label][1]  # (the guessed polish is this one)
            taken.append(o.label)
            return dict.fromkeys(polished[o.label], T.MADE)
        polished[o.label] = phase("polish", _polish_tasks(run, o, src))
        return polished[o.label]

    def polish_ahead(last, results):
        """(Two lanes or more, once every search run but ``last`` is in) each polish whose source has a run
        still going, made from the source's runs in: :func:`polish` takes it if the source's row stands."""
        if "ahead" in box:
            return {}
        ts = {}
        for o in study.spec.optimizers:
            src = [results[k] for k in of.get(o.polish, ()) if k in results]
            if o.polish is None or len(src) == len(of.get(o.polish, ())) or not src:
                continue
            row = _polish_source(run, o, src)
            if row is None:
                continue
            made = {("guess", *k): t for k, t in _polish_tasks(run, o, src, out=scratch).items()}
            ahead[o.label] = (_same_row(row), tuple(made))
            ts.update(made)
        if ts:
            box["ahead"] = last
        return phase("polish", ts)

    def choice_ahead(last, results):
        """The guess of the choice (:func:`guess`) from the runs in and the polishes made ahead."""
        if box.get("ahead") != last or "guess" in box:
            return {}
        return make_guess(results, [*runs_in(results), *(results[k] for _, ks in ahead.values() for k in ks)])

    def runs_of(o) -> tuple:
        """The keys of an optimizer's runs (a polish's: none until it is made)."""
        return tuple(polished.get(o.label, ()) if o.polish else of.get(o.label, ()))

    def test_of(o, results):
        _fill_baselines(run, base, results)
        rows, _ = _rows_of(run, [results[k] for k in runs_of(o)])
        ts = _held_out_tasks(run, base, {"optimizers": rows, "combinations": []}, intervals=False)
        early.update(ts)
        return phase("held_out_and_analyses", ts)

    def runs_in(results) -> list:
        return [results[k] for k in [*searches, *(k for o in study.spec.optimizers if o.polish for k in runs_of(o))]
                if k in results]

    def after_choice(chosen, results) -> dict:
        """The held-out work that needs the choice (the combinations, the traces, the best's sweeps and
        analyses): the intervals and the optimizers' own test scores aside."""
        own = {k[1]: v for k, v in {**started, **results}.items() if k[0] == "own"}
        return {**_held_out_tasks(run, base, {"optimizers": [], "combinations": chosen["combinations"]},
                                  intervals=False),
                **_sweep_tasks(run, chosen["best"]), **_analysis_tasks(run, base, chosen, own)}

    def guess(o, results):
        """(Once every run but ``o``'s is in) the work that needs the choice, made for the choice among the runs
        in, so that a lane left idle by the last search does it now; :func:`held_out` keeps it if the choice
        stands, and makes it again otherwise.  Once only, and never when ``o``'s runs are in too."""
        if "guess" in box or ((o.polish is None or o.label in polished) and all(k in results for k in runs_of(o))):
            return {}
        return make_guess(results, runs_in(results))

    def make_guess(results, runs):
        """The work that needs the choice, for the choice among ``runs`` (its keys ``("guess", *key)``)."""
        _fill_baselines(run, base, results)
        chosen = _gate_and_choose(run, base, runs)
        if chosen["best"] is None:
            return {}
        ts = after_choice(chosen, results)
        box["guess"] = (_same_row(chosen["best"]), set(ts))
        return phase("held_out_and_analyses", {("guess", *k): t for k, t in ts.items()})

    def held_out(results):
        _fill_baselines(run, base, results)
        box["chosen"] = chosen = _gate_and_choose(run, base, runs_in(results))
        ts = {**_held_out_tasks(run, base, chosen), **after_choice(chosen, results)}
        kept = set()
        if "guess" in box and chosen["best"] is not None and box["guess"][0] == _same_row(chosen["best"]):
            kept = box["guess"][1]
        box["kept"] = kept
        return phase("held_out_and_analyses", {k: t for k, t in ts.items() if k not in early and k not in kept})

    mine = tuple(k for k in side if k[0] == "baseline")  # (the baseline's test parts: the intervals need them)
    after = {}
    for o in study.spec.optimizers:
        if o.polish is not None:
            after[("polish", "after", o.label)] = T.After(tuple(of.get(o.polish, ())), functools.partial(polish, o))
            needs = (("polish", "after", o.label),)
        else:
            needs = tuple(of.get(o.label, ()))
        after[("test", "after", o.label)] = T.After(needs + mine, functools.partial(test_of, o))
    every = tuple(searches) + tuple(side) + tuple(n for n in after if n[0] == "polish")
    for o in study.spec.optimizers:  # (the guess for the choice, while o's runs are the last to go on)
        its = {("polish", "after", o.label)} if o.polish is not None else set(of.get(o.label, ()))
        after[("guess", "after", o.label)] = T.After(tuple(n for n in every if n not in its),
                                                     functools.partial(guess, o))
    if lanes:
        for k in searches:
            after[("ahead", k)] = T.After(tuple(j for j in searches if j != k) + tuple(side),
                                          functools.partial(polish_ahead, k))
            after[("ahead", k, "choice")] = T.After((("ahead", k),), functools.partial(choice_ahead, k))
    after[("held out", "after")] = T.After(every, held_out)
    try:
        got = {**started, **_interruptible(run, "search", tasks, after)}
        for k in (k for label in taken for k in ahead[label][1]):  # (its journal and keys are the polish's)
            got[k[1:]] = got.pop(k)
            j = scratch / "journal" / (got[k[1:]]["name"] + ".jsonl")
            if j.exists():
                shutil.move(j, run.out / "journal" / j.name)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    for k in box["kept"]:  # (the guess was the choice: its results are the held-out phase's)
        got[k] = got.pop(("guess", *k))
    chosen = box["chosen"]
    own = {k[1]: v for k, v in got.items() if k[0] == "own"}
    return {"chosen": chosen, "analyses": _held_out(run, base, chosen, own, got), "start": start}


def _same_row(row) -> str:
    """What the work after the choice depends on of the chosen row: its name, gains and rule (as JSON)."""
    return row.model_dump_json(include={"name", "gains", "rule"})


def _fill_baselines(run: Run, base: dict, got: dict) -> None:
    """The baseline rows' scores from their tasks' results in ``got`` (those there), and their gates."""
    for key, res in got.items():
        if key[0] == "baseline":
            row = base[key[1]]
            setattr(row, key[2], _scores(res[row.name]))
    for row in base.values():
        row.gate = gate(row.scores(run.gate_set), run.gate_set)


def _polish_source(run: Run, o, results: list):
    """The row a ``polish`` optimizer starts from: its source's, chosen among ``results`` (None: nothing)."""
    return {r.name: r for r in _rows_of(run, results)[0]}.get(o.polish)


def _polish_tasks(run: Run, o, results: list, out: Path | None = None) -> dict:
    """A ``polish`` optimizer's runs (one per seed) from the result its source chose among ``results``, the
    source's runs (gains, under that rule), each with its candidates' validation; none if the source chose
    nothing.  Journaled under ``out`` (default: the results folder)."""
    study, spec = run.study, run.study.spec
    src = _polish_source(run, o, results)
    if src is None:
        return {}
    out = run.out if out is None else out
    checks = _checks(run)
    x0 = [src.gains[n] for n in GAIN_NAMES]
    first = spec.seed if o.seed is None else o.seed
    tasks = {}
    for s in range(first, first + o.seeds):
        name = T.run_name(o.label, "", s, o.seeds)
        tasks[("polish", name)] = T.Task(name, T.search_and_check, (
            study, o, "", dict(src.rule), s, run.train_cases, out, run.resume and out == run.out, checks, x0),
            float(o.budget * len(run.train_cases)), watch=str(out / "journal" / f"{name}.jsonl"),
            per_line=float(len(run.train_cases)))
    return tasks


@dataclass
class _Candidate:
    """One of a run's last improvements, scored on the gate's set (and train)."""

    name: str
    search: dict  # the run's result (T.run_optimizer)
    point: dict  # n_eval, fun, gains, rule
    by_set: dict  # set name -> part scores
    gate: Gate

    def scores(self, set_name: str) -> dict:
        return self.by_set.get(set_name) or {}


def _run_record(r: dict, mine: list, gate_set: str) -> RunRecord:
    """One run: its candidate that passes with the lowest objective on the gate's set, and every candidate."""
    pick = select_runs(mine, gate_set)
    brief = {lb: {k: getattr(p, k) for k in ("objective", "collisions", "clearance_p5", "feasible")}
             for lb, p in pick.scores(gate_set).items()}
    return RunRecord(
        name=r["name"], seed=r["seed"], variant=r["variant"], fun=pick.point["fun"],
        feasible=bool(r["candidates"]) or r["feasible"], n_evaluations=r["n_evaluations"], wall_time=r["wall_time"],
        stop_reason=r["stop_reason"], rule=pick.point["rule"], gains=pick.point["gains"], final_fun=r["fun"],
        final_feasible=r["feasible"], candidate=pick.name, n_eval=pick.point["n_eval"], gate=pick.gate,
        candidates=[{"n_eval": c.point["n_eval"], "fun": c.point["fun"], "gate": c.gate,
                     gate_set: {lb: p.collisions for lb, p in c.scores(gate_set).items()}} for c in mine],
        **{gate_set: brief})


def _optimizer_row(o, runs: list, cands: dict, gate_set: str) -> OptimizerRow:
    """An optimizer's row: the run its gate chose (that run's chosen candidate), with every run beside it."""
    chosen = select_runs(runs, gate_set)
    c = cands[chosen.candidate]
    r = c.search
    g = c.gate
    return OptimizerRow(
        **_row(o.label, "optimizer", c.point["gains"], c.point["rule"]).model_dump(
            include={"name", "kind", "gains", "rule", "root_margin"}),
        **c.by_set, gate=g,
        method=r["method"], seed=r["seed"], n_evaluations=sum(x.n_evaluations for x in runs),
        wall_time=sum(x.wall_time for x in runs), stop_reason=r["stop_reason"], history=r["history"],
        message=r["message"], replayed=r["replayed"], tune_rule=r["tune_rule"], label=r["label"],
        variant=r["variant"], run_name=r["name"], final_fun=r["fun"], final_feasible=r["feasible"],
        n_eval=c.point["n_eval"], fun=c.point["fun"], feasible=chosen.feasible, candidate=chosen.candidate,
        candidates=chosen.candidates, run=chosen.name, spread=seed_spread(runs), runs=runs,
        verdict=f"passes {gate_set}" if g.passed else f"fails {gate_set}: {g.reason}")


def _rows_of(run: Run, results: list) -> tuple[list, dict]:
    """Every run's candidates through the gate; per run the candidate, and per optimizer (each with runs in
    ``results``) the run, that pass with the lowest objective on the gate's set.  ``(optimizer rows,
    {name: candidate})``: an optimizer's row depends on its own runs only."""
    on = run.gate_set
    cands, by_run = {}, {}
    for r in results:
        for c in T.candidates_of(r):
            name = T.candidate_name(r, c)
            by_set = {s: _scores(got[name]) for s, got in r["scores"].items()}
            cands[name] = _Candidate(name, r, c, by_set, gate(by_set.get(on), on))
            by_run.setdefault(r["name"], []).append(cands[name])
    runs = {r["name"]: _run_record(r, by_run[r["name"]], on) for r in results}
    optimizers = []
    for o in run.study.spec.optimizers:
        mine = [runs[r["name"]] for r in results if r["label"] == o.label]
        if mine:  # (a polish whose source chose nothing has no run)
            optimizers.append(_optimizer_row(o, mine, cands, on))
    return optimizers, cands


def _gate_and_choose(run: Run, base: dict, results: list) -> dict:
    """Phase 2: the optimizers' rows (:func:`_rows_of`) and overall the row that passes with the lowest
    objective on the gate's set.  ``{"optimizers", "best", "combinations", "front"}``: the combinations are the
    paper's gains with the best's rule, and the reverse."""
    on = run.gate_set
    optimizers, cands = _rows_of(run, results)
    best = choose(optimizers, on)
    front = _front(base["baseline"], cands, on)
    combos = []
    if best is not None and best.rule:
        combos = [_row("paper gains + tuned rule", "combination", base["baseline"].gains, best.rule, from_=best.name),
                  _row("tuned gains + literal rule", "combination", best.gains, {}, from_=best.name)]
    return {"optimizers": optimizers, "best": best, "combinations": combos, "front": front}


def _front(baseline: Row, cands: dict, on: str) -> list:
    """The trade-off on the gate's set: the baseline (for reference), then every validated candidate, in the
    order found, each numbered; the passing ones' Pareto front marked."""
    points = [front_point(0, baseline.name, baseline.gains, baseline.rule, baseline.scores(on),
                          bool(baseline.gate and baseline.gate.passed))]
    for c in cands.values():
        points.append(front_point(len(points), c.name, c.point["gains"], c.point["rule"], c.scores(on),
                                  c.gate.passed))
    return mark_front(points)


# ---------------------------------------------------------------------------
# Held-out scoring and the analyses
# ---------------------------------------------------------------------------

def _held_out_tasks(run: Run, base: dict, chosen: dict, intervals: bool = True) -> dict:
    """The shown rows on the test set, the combinations on validation and train, and (``intervals``) the
    optimizers' validation intervals against the baseline (their validation scores are in already)."""
    # The baseline's part results as the plain dictionaries the tasks compute its intervals with.
    raw = {s: {label: p.model_dump() for label, p in base["baseline"].scores(s).items()} for s in SET_NAMES}
    tasks = {}
    for row in chosen["combinations"] + chosen["optimizers"]:
        if run.sets["test"]:
            tasks[("score", row.name, "test")] = _score(run, row, "test", raw["test"])
    for row in chosen["combinations"]:
        if run.sets["validation"]:
            tasks[("score", row.name, "validation")] = _score(run, row, "validation", raw["validation"])
        tasks[("score", row.name, "train")] = _score(run, row, "train")
    pairs = _validation_parts(chosen)
    if pairs and intervals:
        tasks[("intervals",)] = T.Task("intervals", T.intervals, (run.study, [
            (row.scores("validation")[label].model_dump(), raw["validation"][label]) for row, label in pairs]))
    return tasks


def _validation_parts(chosen: dict) -> list:
    """``(optimizer row, part)`` of every validation part, in the order of the ``intervals`` task's results."""
    return [(row, label) for row in chosen["optimizers"] for label in row.scores("validation")]


def _sweep_chunks(study: Study, n: int) -> list:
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


def _early_sweep(study: Study, sw: SweepSpec) -> bool:
    """Whether a sweep's rule is known before the search, so that it runs beside the searches rather than after
    them: the literal rule, or the best's when no optimizer tunes the rule (every result's is then the literal)."""
    return sw.rule == "literal" or not any(o.tune_rule for o in study.spec.optimizers)


def _sweep_tasks(run: Run, best, early: bool = False) -> dict:
    """Each sweep in chunks, under the best's rule or the literal one: the sweeps that run beside the searches
    (``early``) or the others."""
    tasks = {}
    for sw in run.study.spec.sweeps:
        if _early_sweep(run.study, sw) != early:
            continue
        rule = best.rule if (best is not None and sw.rule == "best") else {}
        # The points drawn once, here: a Latin hypercube imports scipy.stats (0.4 s), which each lane running
        # a chunk would pay again if it drew them.
        X = run.study.sweep_points(sw)
        for i, ch in enumerate(_sweep_chunks(run.study, sw.n_points)):
            tasks[("sweep", sw.name, i)] = T.Task(f"sweep {sw.name}", T.sweep_chunk,
                                                  (run.study, X[ch], run.train_cases, rule),
                                                  float(len(ch) * len(run.train_cases)), filler=True)
    return tasks


def _trace_cases(run: Run) -> list:
    """``(set, part, case)`` to trace: every fixed scenario, a family's first member (the test set's first
    ``analysis.overlay``), once each."""
    spec = run.study.spec
    if not spec.analysis.traces:
        return []
    seen, out = set(), []
    for s in SET_NAMES:
        for label, cs in run.sets[s]:
            fam = any(c.family != c.scenario.name for c in cs)
            for c in (cs[: (spec.analysis.overlay if s == "test" else 1)] if fam else cs):
                if c.scenario.name not in seen:
                    seen.add(c.scenario.name)
                    out.append((s, label, c))
    return out


def _trace_groups(run: Run) -> dict:
    """The traced cases by obstacle-slot structure (has obstacles -> [(set, part, case)]): a batched task each."""
    groups: dict = {}
    for item in _trace_cases(run):
        groups.setdefault(len(item[2].scenario.obstacle_list()) > 0, []).append(item)
    return groups


def _trace_runs(base: dict, best) -> list:
    return [_spec(base["baseline"])] + ([_spec(best)] if best is not None else [])


def _early_bound_tasks(run: Run, base: dict) -> dict:
    """The baseline's part of each obstacle-free case's bound (:func:`~smc_tune.study.tasks.bound_law`): it
    needs no search result, so it runs beside the searches."""
    name, g, rule = _spec(base["baseline"])
    return {("bound", c.scenario.name, 0): T.Task("bound", T.bound_law, (run.study, c, name, g, rule), 1000.0)
            for c in _free_cases(run)}


def _analysis_tasks(run: Run, base: dict, chosen: dict, own: dict) -> dict:
    """Traces (one batched task per obstacle-slot structure), bounds, sensitivity."""
    study, best = run.study, chosen["best"]
    tasks = {}
    for k, g in _trace_groups(run).items():  # (the one-step traced kernel is slow)
        tasks[("traces", k)] = T.Task("traces", T.traces_task, (study, [c for _, _, c in g], _trace_runs(base, best)),
                                      40.0 * len(g) * len(_trace_runs(base, best)))
    for c in _free_cases(run):  # (the baseline's part ran beside the searches: _early_bound_tasks)
        runs_b = _trace_runs(base, best)[1:]
        if own[c.scenario.name]["gains"] is not None:
            runs_b.append((f"tuned on {c.scenario.name}", np.array(own[c.scenario.name]["gains"]), {}))
        for i, (name, g, rule) in enumerate(runs_b, start=1):
            tasks[("bound", c.scenario.name, i)] = T.Task("bound", T.bound_law, (study, c, name, g, rule), 1000.0)
    if study.spec.analysis.sensitivity and best is not None:
        tasks[("sensitivity",)] = T.Task("sensitivity", T.sensitivity_task, (study, best, run.train_cases), 3000.0)
    return tasks


def _held_out(run: Run, base: dict, chosen: dict, own: dict, got: dict) -> dict:
    """Phase 3's results (held-out scoring, sweeps, traces, bounds and sensitivity; ``got``: every task's result
    by key) into the rows and the analyses.  Fills the rows' test (and the combinations' validation and train)
    scores, gates and intervals; returns the analyses: ``{"sweeps": {name: (values, feasible)}, "traces":
    [...], "bounds": {...}, "sensitivity"}``."""
    rows = {r.name: r for r in chosen["combinations"] + chosen["optimizers"]}
    intervals: dict = {}  # row -> set -> part -> intervals
    for key, res in got.items():
        if key[0] == "score":
            row, s = rows[key[1]], key[2]
            setattr(row, s, _scores(res[row.name]))
            intervals.setdefault(row.name, {}).setdefault(s, {}).update(_intervals(res[row.name]))
    for (row, label), iv in zip(_validation_parts(chosen), got.get(("intervals",), [])):
        intervals.setdefault(row.name, {}).setdefault("validation", {})[label] = VsBaseline.model_validate(iv)
    for r in chosen["combinations"]:
        r.gate = gate(r.scores(run.gate_set), run.gate_set)
        if r.scores(run.gate_set):  # the combinations join the trade-off (the paper's gains with the tuned rule)
            chosen["front"].append(front_point(len(chosen["front"]), r.name, r.gains, r.rule,
                                               r.scores(run.gate_set), r.gate.passed))
    mark_front(chosen["front"])
    for r in rows.values():
        r.vs_baseline = {s: intervals.get(r.name, {}).get(s, {}) for s in ("validation", "test") if r.scores(s)}
    sweeps = {}
    for sw in run.study.spec.sweeps:
        X = np.full((sw.n_points, len(GAIN_NAMES)), np.nan)
        vals, feas = np.full(len(X), np.nan), np.zeros(len(X), bool)
        for i, ch in enumerate(_sweep_chunks(run.study, len(X))):
            res = got[("sweep", sw.name, i)]  # (the points come back with the values)
            X[ch], vals[ch], feas[ch] = res["points"], res["value"], res["feasible"]
        sweeps[sw.name] = (X, vals, feas)
    traces = [(item, r) for k, g in _trace_groups(run).items() for item, r in zip(g, got[("traces", k)])]
    bounds = {c.scenario.name: T.bound_of(c, [got[k] for k in sorted(k for k in got
                                                                     if k[:2] == ("bound", c.scenario.name))])
              for c in _free_cases(run)}
    for name, b in bounds.items():
        b.pop("scenario")
        if name in own:
            b["own_tuning"] = own[name]
    return {"sweeps": sweeps, "traces": traces, "bounds": bounds, "sensitivity": got.get(("sensitivity",))}


# ---------------------------------------------------------------------------
# Files and the result
# ---------------------------------------------------------------------------

def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.#-]+", "_", name).strip("_")


def _write_sweeps(run: Run, sweeps: dict, best) -> dict:
    out = {}
    for sw in run.study.spec.sweeps:
        X, vals, feas = sweeps[sw.name]
        path = run.out / "sweeps" / f"{sw.name}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        with replaced_whole(path) as part, part.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(GAIN_NAMES) + ["objective", "feasible", "root_condition"])
            for xrow, v, f in zip(X, vals, feas):
                root = bool(xrow[0] ** 2 > 4 * xrow[2] * xrow[1])
                w.writerow([f"{q:.10g}" for q in xrow] + [f"{v:.10g}", int(f), int(root)])
        rule = best.rule if (best is not None and sw.rule == "best") else {}
        out[sw.name] = {"file": str(path.relative_to(run.out)), "params": list(sw.params), "points": len(X),
                        "kind": sw.kind, "log": sw.log, "rule": rule, "rule_of": best.name if rule else "literal"}
    return out


def _write_traces(run: Run, traces: list) -> dict | None:
    if not traces:
        return None
    tdir = run.out / "traces"
    tdir.mkdir(exist_ok=True)
    for old in tdir.glob("*.csv"):  # (a resumed run's: written again below; anything else is the user's)
        old.unlink()
    files = []
    row_fmt = ",".join(["%.6g"] * len(T.TRACE_COLUMNS)) + "\r\n"
    for (s, label, _), res in traces:
        for name, cols in res["traces"].items():
            fn = f"{_safe(name)}__{_safe(res['scenario'])}.csv"
            with replaced_whole(tdir / fn) as part, part.open("w", newline="") as fh:
                csv.writer(fh).writerow(T.TRACE_COLUMNS)
                rows = np.column_stack([np.asarray(cols[k], dtype=float) for k in T.TRACE_COLUMNS]).tolist()
                fh.write("".join(row_fmt % tuple(r) for r in rows))  # (csv's own rows, 3x faster)
            files.append({"row": name, "case": res["scenario"], "set": s, "part": label, "file": fn})
    return {"dir": "traces", "columns": list(T.TRACE_COLUMNS), "files": files}


def _write_files(run: Run, analyses: dict, best) -> dict:
    """The sweeps' and traces' CSV files; what the summary says of them."""
    return {"sweeps": _write_sweeps(run, analyses["sweeps"], best),
            "traces": _write_traces(run, analyses["traces"])}


def _set_info(study) -> dict:
    out = {}
    for s in SET_NAMES:
        parts = []
        for part, (label, cases) in zip(getattr(study.spec.sets, s), study.sets[s]):
            parts.append({"label": label, "n": len(cases), "cases": [c.scenario.name for c in cases],
                          **part.model_dump(mode="json")})
        out[s] = {"parts": parts}
    return out


def _nominal_start(study: Study, case) -> list:
    """The start pose the reference assumes: a family's base start (its members' starts are spread)."""
    fam = study.spec.families.get(case.family)
    st = fam.base_scenario().start if fam is not None else case.scenario.start
    return [float(st.x), float(st.y), float(st.psi)]


def _assemble(run: Run, base: dict, chosen: dict, analyses: dict, files: dict, start=None) -> StudyResult:
    """The result's record of everything the phases found."""
    study, spec, best = run.study, run.study.spec, chosen["best"]
    ref = run.train_cases[0]
    wall = time.perf_counter() - run.t0
    sens = analyses["sensitivity"]
    return StudyResult(
        schema_version=SCHEMA_VERSION, study=spec.name, description=spec.description, file=str(study.path),
        file_sha256=study.file_hash, toolkit_version=__version__,
        date=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), seed=spec.seed, n_jobs=spec.n_jobs,
        backend=spec.backend, wall_time=wall, search_time=run.phase_times["search"], phase_times=run.phase_times,
        task_times={ph: [{"task": t, "start": round(st - run.t0_clock, 3), "seconds": round(w, 3)}
                         for t, st, w in v] for ph, v in run.task_times.items()},
        sets=_set_info(study), gate_set=run.gate_set,
        families={k: v.model_dump(mode="json") for k, v in spec.families.items()},
        reference={"scenario": ref.scenario.name, "coefficients": ref.scenario.ref_coefficients.tolist(),
                   "path": ref.scenario.path.params() if ref.scenario.path is not None else None,
                   "start": _nominal_start(study, ref)},
        objective=asdict(spec.objective), search=spec.search.model_dump(mode="json"),
        config={"profile": spec.config.profile, "plant": asdict(spec.plant()), "robot": asdict(spec.config.robot),
                "lidar": asdict(spec.lidar()), "controller": asdict(spec.config.controller)},
        baseline=base["baseline"], baseline_ideal=base.get("ideal"), combinations=chosen["combinations"],
        optimizers=chosen["optimizers"], sweeps=files["sweeps"], best=best.name if best else None,
        comparison={"paper_gains_literal_rule": "baseline",
                    **({"paper_gains_tuned_rule": "paper gains + tuned rule",
                        "tuned_gains_literal_rule": "tuned gains + literal rule"} if chosen["combinations"] else {}),
                    **({"tuned_gains_tuned_rule": best.name} if best else {})},
        traces=files["traces"], bounds=analyses["bounds"] or None,
        sensitivity=dict(sens) if sens is not None else None, start=start, front=chosen["front"],
        wall_time_total=time.perf_counter() - run.t0)
