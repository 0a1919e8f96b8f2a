"""The study runner: the study's graph of steps (:mod:`smc_tune.study.steps`) run by the scheduler
(:mod:`smc_tune.study.graph`), then its values read into the rows and analyses, and the files.

The runner writes ``summary.json`` (from the :class:`~smc_tune.study.result.StudyResult` it returns), the
journal, the sweeps and the traces; the report and the export are made from the folder afterwards
(:func:`smc_tune.workflow.run_study`).
"""

from __future__ import annotations

import csv
import datetime as _dt
import re
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .. import errors
from .._version import __version__
from ..errors import InputError, Interrupted
from ..files import replaced_whole
from ..pool import shutdown_workers
from ..runtime.records import GAIN_NAMES
from . import tasks as T
from .graph import run_graph
from .journal import Lock, check_identity, identity, read_journal, repair_journal, write_identity
from .result import SCHEMA_VERSION, StudyResult, VsBaseline
from .schema import SET_NAMES, Study, load_study
from .selection import front_point, gate, mark_front
from .steps import Choice, Run, baseline_rows, declare, fill_baselines, free_cases, intervals_of, scores_of, \
    validation_parts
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


def _run_locked(study: Study, out: Path, resume: bool, quiet: bool) -> StudyResult:
    run = Run(study, out, resume, quiet)
    _prepare_folder(run)
    run.base.update(baseline_rows(run))
    steps, task_times = declare(run), []
    values = _interruptible(run, steps, task_times)
    chosen, analyses = _analyses(run, values)
    files = _write_files(run, analyses, chosen.best)
    phases = {st.name: st.phase for st in steps}
    result = _assemble(run, chosen, analyses, files, values.get("start"), task_times, phases)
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


def _interruptible(run: Run, steps: list, times: list) -> dict:
    """The study's graph run (:func:`~smc_tune.study.graph.run_graph`); an interruption leaves a journal to
    resume from, and one clear message."""
    try:
        return run_graph(run.study, steps, run.quiet, times)
    except KeyboardInterrupt:
        n = sum(len(read_journal(p)) for p in (run.out / "journal").glob("*.jsonl"))
        how = "terminated (SIGTERM)" if errors.received_signal == "SIGTERM" else "interrupted"
        raise Interrupted(f"{how}: {n} evaluations are journaled in {run.out / 'journal'}; "
                          f"continue with --resume") from None


def _analyses(run: Run, values: dict) -> tuple[Choice, dict]:
    """The steps' values into the rows and the analyses.  Fills the rows' test (and the combinations'
    validation and train) scores, gates and intervals; ``(the choice, {"sweeps": {name: (points, values,
    feasible)}, "traces": [...], "bounds": {...}, "sensitivity"})``."""
    fill_baselines(run, values)
    chosen: Choice = values["choice"]
    rows = {r.name: r for r in chosen.combinations + chosen.optimizers}
    held = values["held-out"]
    scored = {k: v for o in run.study.spec.optimizers for k, v in values[f"test {o.label}"].items()}
    scored.update({k: v for k, v in held.items() if k != "intervals"})
    intervals: dict = {}  # row -> set -> part -> intervals
    for (name, s), res in scored.items():
        setattr(rows[name], s, scores_of(res[name]))
        intervals.setdefault(name, {}).setdefault(s, {}).update(intervals_of(res[name]))
    for (row, label), iv in zip(validation_parts(chosen), held.get("intervals", [])):
        intervals.setdefault(row.name, {}).setdefault("validation", {})[label] = VsBaseline.model_validate(iv)
    for r in chosen.combinations:
        r.gate = gate(r.scores(run.gate_set), run.gate_set)
        if r.scores(run.gate_set):  # the combinations join the trade-off (the paper's gains with the tuned rule)
            chosen.front.append(front_point(len(chosen.front), r.name, r.gains, r.rule,
                                            r.scores(run.gate_set), r.gate.passed))
    mark_front(chosen.front)
    for r in rows.values():
        r.vs_baseline = {s: intervals.get(r.name, {}).get(s, {}) for s in ("validation", "test") if r.scores(s)}
    spec = run.study.spec
    return chosen, {"sweeps": {sw.name: values[f"sweep {sw.name}"] for sw in spec.sweeps},
                    "traces": values["traces"],
                    "bounds": {c.scenario.name: values[f"bound {c.scenario.name}"] for c in free_cases(run)},
                    "sensitivity": values.get("sensitivity"), "draws": values.get("draws", [])}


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


def _assemble(run: Run, chosen: Choice, analyses: dict, files: dict, start, times: list,
              phase_of: dict) -> StudyResult:
    """The result's record of everything the steps found (``times``: each task's ``(step, label, start,
    seconds)``; ``phase_of``: each step's phase, where its tasks' times are filed)."""
    study, spec, best, base = run.study, run.study.spec, chosen.best, run.base
    task_times: dict = {}
    spans: dict = {}
    for step, label, t_start, took in times:
        ph = phase_of[step]
        task_times.setdefault(ph, []).append((label, t_start, took))
        lo, hi = spans.get(ph, (t_start, t_start + took))
        spans[ph] = (min(lo, t_start), max(hi, t_start + took))
    phase_times = {ph: hi - lo for ph, (lo, hi) in spans.items()}
    ref = run.train_cases[0]
    wall = time.perf_counter() - run.t0
    return StudyResult(
        schema_version=SCHEMA_VERSION, study=spec.name, description=spec.description, file=str(study.path),
        file_sha256=study.file_hash, toolkit_version=__version__,
        date=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), seed=spec.seed, n_jobs=spec.n_jobs,
        backend=spec.backend, wall_time=wall, search_time=phase_times.get("search", 0.0), phase_times=phase_times,
        task_times={ph: [{"task": t, "start": round(st - run.t0_clock, 3), "seconds": round(w, 3)}
                         for t, st, w in v] for ph, v in task_times.items()},
        sets=_set_info(study), gate_set=run.gate_set,
        families=dict(spec.families),
        reference={"scenario": ref.scenario.name, "coefficients": ref.scenario.ref_coefficients.tolist(),
                   "path": ref.scenario.path.params() if ref.scenario.path is not None else None,
                   "start": _nominal_start(study, ref)},
        objective=spec.objective, search=spec.search,
        config={"profile": spec.config.profile, "plant": asdict(spec.plant()), "robot": asdict(spec.config.robot),
                "lidar": asdict(spec.lidar()), "controller": asdict(spec.config.controller)},
        baseline=base["baseline"], baseline_ideal=base.get("ideal"), combinations=chosen.combinations,
        optimizers=chosen.optimizers, sweeps=files["sweeps"], best=best.name if best else None,
        comparison={"paper_gains_literal_rule": "baseline",
                    **({"paper_gains_tuned_rule": "paper gains + tuned rule",
                        "tuned_gains_literal_rule": "tuned gains + literal rule"} if chosen.combinations else {}),
                    **({"tuned_gains_tuned_rule": best.name} if best else {})},
        traces=files["traces"], bounds=analyses["bounds"] or None,
        sensitivity=analyses["sensitivity"], draws=analyses["draws"], start=start, front=chosen.front,
        wall_time_total=time.perf_counter() - run.t0)
