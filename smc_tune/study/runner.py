"""The study runner: searches, validation, the gate, held-out scoring, analyses, then the files."""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import re
import shutil
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from .. import __version__
from ..controller import GAIN_NAMES
from ..errors import InputError, Interrupted
from ..plant import load_profile
from ..pool import shutdown_workers
from . import tasks as T
from .journal import Lock, check_identity, identity, read_journal, repair_journal, write_identity
from .schema import SET_NAMES, Study, SweepSpec, load_study
from .selection import choose, format_summary, gate, seed_spread, select_runs

__all__ = ["run_study"]


def _task_cost(o, n_cases: int) -> float:
    """Rough cost of an optimizer task in rollouts (for scheduling only)."""
    if o.method == "casadi":
        # An IPOPT start costs about as much as 600 evaluations of the exact simulator.
        return 600.0 * o.options.get("starts", 3) * n_cases
    return float(o.budget) * n_cases


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating,)):
        return _jsonable(float(v))
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v


def _write_summary(out: Path, summary: dict) -> None:
    tmp = out / "summary.json.part"
    tmp.write_text(json.dumps(_jsonable(summary), indent=1))
    os.replace(tmp, out / "summary.json")


def _row(name, kind, gains, rule, extra=None) -> dict:
    lp, li, ld = gains["lambda_p"], gains["lambda_i"], gains["lambda_d"]
    r = {"name": name, "kind": kind, "gains": dict(gains), "rule": dict(rule or {}),
         "root_margin": 1 - 4 * ld * li / lp**2}
    r.update(extra or {})
    return r


def _g(row) -> np.ndarray:
    return np.array([row["gains"][n] for n in GAIN_NAMES])


def _cost(task) -> float:
    """Rough cost of a task in rollouts (for scheduling only: the longest start first)."""
    label, _, args = task
    if label.startswith(("score", "ideal")):
        return len(args[1]) * sum(len(cs) for _, cs in args[2])
    if label.startswith("sweep"):
        return len(args[1]) * len(args[2])
    if label == "traces":
        return 40.0 * len(args[1]) * len(args[2])  # the one-step traced kernel is slow
    if label.startswith("tune on"):
        return float(args[2])
    if label == "intervals":
        return 1.0
    return 3000.0  # bound (IPOPT) and sensitivity: the long ones


def _score_tasks(study, rows, set_name, parts, chunk: int, against: dict | None = None):
    """Scoring tasks of rows on a set, a chunk of rows each (with ``against``, the baseline's results on
    the set: the intervals against it are computed in the task)."""
    spec = [(r["name"], _g(r), r["rule"]) for r in rows]
    return [(f"score {set_name}", T.score_rows, (study, spec[i:i + chunk], parts, None, against))
            for i in range(0, len(spec), chunk)]


def _merge(results, rows, set_name):
    by = {}
    for res in results:
        by.update(res)
    for r in rows:
        r[set_name] = by[r["name"]]


def _sweep_points(study: Study, sw: SweepSpec) -> np.ndarray:
    base = study.baseline_gains().as_array()
    names = list(sw.params)
    lo = np.array([sw.params[n][0] for n in names])
    hi = np.array([sw.params[n][1] for n in names])
    if sw.log:
        lo, hi = np.log(lo), np.log(hi)
    d = len(names)
    if sw.kind == "grid":
        axes = [np.linspace(lo[j], hi[j], sw.n) for j in range(d)]
        U = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    elif sw.kind == "random":
        U = np.random.default_rng(study.spec.seed).uniform(lo, hi, size=(sw.n, d))
    else:
        from scipy.stats import qmc

        U = qmc.scale(qmc.LatinHypercube(d=d, seed=study.spec.seed).random(sw.n), lo, hi)
    V = np.exp(U) if sw.log else U
    X = np.tile(base, (len(V), 1))
    for j, n in enumerate(names):
        X[:, GAIN_NAMES.index(n)] = V[:, j]
    return X


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.#-]+", "_", name).strip("_")


def _set_info(study, sets) -> dict:
    out = {}
    for s in SET_NAMES:
        parts = []
        for part, (label, cases) in zip(getattr(study.spec.sets, s), sets[s]):
            d = {"label": label, "n": len(cases), "cases": [c.scenario.name for c in cases]}
            d.update(part.model_dump(mode="json"))
            parts.append(d)
        out[s] = {"parts": parts}
    return out


#: What a study writes into its results folder (a run without --resume removes all of it first).
OUTPUTS = ("journal", "sweeps", "traces", "figures", "summary.json", "report.md", "report.html", "gains.yaml",
           "gains.json")


def study_identity(study: Study) -> dict:
    """What the numbers of a study depend on, for the journal's fingerprint (see :mod:`.journal`)."""
    spec = study.spec
    settings = spec.model_dump(mode="json", exclude={"n_jobs", "backend", "dask_scheduler", "description"})
    cases = [[c.key, c.scenario.model_dump(mode="json"), asdict(c.plant)] for s in SET_NAMES
             for _, cs in study.sets[s] for c in cs]
    return identity({"settings": settings, "plant": asdict(spec.plant()), "cases": cases, "version": __version__})


def _nominal_start(study: Study, case) -> list:
    """The start pose the reference assumes: a family's base start (its members' starts are spread)."""
    fam = study.spec.families.get(case.family)
    st = fam.base_scenario().start if fam is not None else case.scenario.start
    return [float(st.x), float(st.y), float(st.psi)]


def _fresh(out: Path) -> None:
    """Remove a previous run's outputs, so that the folder never mixes two studies."""
    for name in OUTPUTS:
        p = out / name
        try:
            if p.is_dir():
                shutil.rmtree(p)
            else:
                p.unlink(missing_ok=True)
        except OSError as exc:
            raise InputError(f"cannot clear {p} for the new run: {exc.strerror}") from None


def run_study(path, *, resume: bool = False, quiet: bool = False, out=None) -> dict:
    """Run a study file and write its results folder; returns the summary.

    Without ``resume`` the folder's previous outputs are removed first; with it
    the journal must be this study's (:func:`study_identity`).  A lock keeps a
    second run out of the folder while this one runs.  With ``n_jobs`` above 1
    the worker processes stay up for the next study in this process (joblib's
    convention: :func:`smc_tune.pool.shutdown_workers` stops them), and are
    killed if the study fails or is interrupted.
    """
    study = load_study(path)
    spec = study.spec
    out = Path(out) if out else Path("results") / spec.name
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


def _run_locked(study: Study, out: Path, resume: bool, quiet: bool) -> dict:
    spec = study.spec
    ident = study_identity(study)
    if resume:
        check_identity(out / "journal", ident)
        for j in sorted((out / "journal").glob("*.jsonl")):
            bad = repair_journal(j)
            if bad:
                shown = ", ".join(map(str, bad[:8])) + (" ..." if len(bad) > 8 else "")
                print(f"smc-tune: {j}: {len(bad)} corrupt record(s) skipped (line {shown}); they are evaluated "
                      f"again", file=sys.stderr)
    else:
        _fresh(out)
    write_identity(out / "journal", ident)
    t0, t0_clock = time.perf_counter(), time.time()
    sets = study.sets
    train_cases = [c for _, cs in sets["train"] for c in cs]
    gate_set = "validation" if sets["validation"] else "train"

    # 1. Searches: every optimizer under every rule variant and seed, each followed by its candidates'
    #    validation; beside them, what does not depend on their results (the baseline on every set, on the
    #    ideal plant too, and the laws tuned on each obstacle-free case), so that no worker waits.
    base = study.baseline_gains()
    base_g = {n: getattr(base, n) for n in GAIN_NAMES}
    baseline = _row("baseline", "baseline", base_g, {}, {"source": str(spec.baseline)})
    ideal = load_profile("ideal")
    baseline_ideal = None
    if spec.plant() != ideal:
        baseline_ideal = _row("baseline (ideal plant)", "baseline", base_g, {},
                              {"source": str(spec.baseline), "profile": "ideal"})
    free_cases = []
    if spec.analysis.bound:
        seen = set()
        for s in SET_NAMES:
            for _, cs in sets[s]:
                for c in cs:
                    if not c.scenario.obstacle_list() and c.scenario.name not in seen:
                        seen.add(c.scenario.name)
                        free_cases.append(c)
    tasks, costs = [], []
    task_times: dict = {}  # phase -> [(task, start, seconds)]: where the time goes
    # Each run's candidates are scored on validation (and train) in the run's own task, right after it.
    checks = ([("validation", sets["validation"])] if sets["validation"] else []) + [("train", sets["train"])]
    for o in spec.optimizers:
        first = spec.seed if o.seed is None else o.seed
        for vname, fixed in study.variants(o):
            for s in range(first, first + o.seeds):
                tasks.append((T.run_name(o.label, vname, s, o.seeds), T.search_and_check,
                              (study, o, vname, fixed, s, train_cases, out, resume, checks)))
                costs.append(_task_cost(o, len(train_cases)))
    n_search = len(tasks)
    side = []  # (task, where its result goes: (row, set name), or the name of an obstacle-free case)
    for s in SET_NAMES:
        if not sets[s]:
            continue
        side.append((_score_tasks(study, [baseline], s, sets[s], 1)[0], (baseline, s)))
        if baseline_ideal is not None:
            on_ideal = [(lb, [replace(c, plant=replace(ideal)) for c in cs]) for lb, cs in sets[s]]
            side.append(((f"ideal {s}", T.score_rows,
                          (study, [(baseline_ideal["name"], _g(baseline_ideal), {})], on_ideal)), (baseline_ideal, s)))
    for c in free_cases:
        side.append(((f"tune on {c.scenario.name}", T.tune_on_case, (study, c, spec.analysis.own_budget, spec.seed)),
                     c.scenario.name))
    tasks += [t for t, _ in side]
    costs += [_cost(t) for t, _ in side]
    try:
        everything = T.parallel(study, tasks, quiet, costs=costs, times=task_times.setdefault("search", []))
    except KeyboardInterrupt:
        n = sum(len(read_journal(p)) for p in (out / "journal").glob("*.jsonl"))
        from .. import errors

        how = "terminated (SIGTERM)" if errors.received_signal == "SIGTERM" else "interrupted"
        raise Interrupted(f"{how}: {n} evaluations are journaled in {out / 'journal'}; "
                          f"continue with --resume") from None
    t_search = time.perf_counter() - t0
    results = everything[:n_search]
    own = {}  # the law tuned on each obstacle-free case
    for (_, where), res in zip(side, everything[n_search:]):
        if isinstance(where, tuple):
            row, set_name = where
            row[set_name] = res[row["name"]]
        else:
            own[where] = res

    # 2. Every run's candidates, scored on validation and train in the run's task.
    cand_rows = []  # every run's last improvements: validation chooses among them
    for r in results:
        extra = {k: r[k] for k in ("method", "seed", "n_evaluations", "wall_time", "stop_reason", "history",
                                   "message", "replayed", "tune_rule", "label", "variant")}
        extra.update(run_name=r["name"], final_fun=r["fun"], final_feasible=r["feasible"])
        for c in T.run_candidates(r):
            row = _row(T.candidate_name(r, c), "candidate", c["gains"], c["rule"],
                       {**extra, "n_eval": c["n_eval"], "fun": c["fun"],
                        "feasible": bool(r["candidates"]) or r["feasible"]})
            for set_name, got in r["scores"].items():
                row[set_name] = got[row["name"]]
            cand_rows.append(row)
    for r in [baseline] + cand_rows:
        r["gate"] = gate(r, gate_set)
    runs = []  # per run: the candidate that passes with the lowest validation objective
    for name in dict.fromkeys(r["run_name"] for r in cand_rows):
        mine = [r for r in cand_rows if r["run_name"] == name]
        rep = dict(select_runs(mine, gate_set))
        rep["candidate"] = rep.pop("name")
        rep["name"] = name
        rep["candidates"] = [{"n_eval": r["n_eval"], "fun": r["fun"], "gate": r["gate"],
                              gate_set: {lb: p["collisions"] for lb, p in r[gate_set].items()}} for r in mine]
        runs.append(rep)

    # Per optimizer: its runs, the one shown (chosen on validation), the seed spread.
    optimizers = []
    for o in spec.optimizers:
        mine = [r for r in runs if r["label"] == o.label]
        chosen = select_runs(mine, gate_set)
        pick = dict(chosen)
        pick["name"] = o.label
        pick["run"] = chosen["name"]
        pick["kind"] = "optimizer"
        pick["spread"] = seed_spread(mine)
        pick["n_evaluations"] = sum(r["n_evaluations"] for r in mine)
        pick["wall_time"] = sum(r["wall_time"] for r in mine)
        pick["runs"] = [{k: r.get(k) for k in ("name", "seed", "variant", "fun", "feasible", "n_evaluations",
                                               "wall_time", "stop_reason", "rule", "gains", "final_fun",
                                               "final_feasible", "candidate", "n_eval", "candidates")}
                        | {"gate": r["gate"], gate_set: {lb: {k: p[k] for k in ("objective", "collisions",
                                                                                  "clearance_p5", "feasible")}
                                                         for lb, p in r[gate_set].items()}}
                        for r in mine]
        pick["verdict"] = ("passes " + gate_set if pick["gate"]["passed"] else
                           f"fails {gate_set}: {pick['gate']['reason']}")
        optimizers.append(pick)
    best = choose(optimizers, gate_set)

    # The four rows of the avoidance question, from the best result's gains and rule.
    combos = []
    if best is not None and best["rule"]:
        combos.append(_row("paper gains + tuned rule", "combination", base_g, best["rule"],
                           {"from": best["name"]}))
        combos.append(_row("tuned gains + literal rule", "combination", best["gains"], {},
                           {"from": best["name"]}))

    # 3. Held-out scoring, sweeps, traces, bounds, sensitivity.
    shown = combos + optimizers  # (the baseline was scored beside the searches)
    p3 = []
    # (Each score task of a held-out set computes its rows' intervals against the baseline.)
    for set_name in (["test"] if sets["test"] else []):
        p3 += _score_tasks(study, shown, set_name, sets[set_name], 1, baseline[set_name])
    if combos:
        p3 += (_score_tasks(study, combos, "validation", sets["validation"], len(combos), baseline["validation"])
               if sets["validation"] else [])
        p3 += _score_tasks(study, combos, "train", sets["train"], len(combos))
    # The optimizers' validation results are in already: their intervals are a task of their own.
    opt_val = [(part, baseline["validation"][label]) for r in optimizers
               for label, part in (r.get("validation") or {}).items()]
    i_iv = len(p3) if opt_val else None
    if opt_val:
        p3.append(("intervals", T.intervals, (study, opt_val)))
    n_sc = len(p3)
    sweep_slices = []
    best_rule = best["rule"] if best is not None else {}
    for sw in spec.sweeps:
        X = _sweep_points(study, sw)
        rule = best_rule if sw.rule == "best" else {}
        chunks = np.array_split(np.arange(len(X)), max(1, min(len(X), 2 * spec.n_jobs)))
        for ch in chunks:
            sweep_slices.append((sw, ch, rule))
            p3.append((f"sweep {sw.name}", T.sweep_chunk, (study, X[ch], train_cases, rule)))
    n_sw = len(p3)
    trace_runs = [("baseline", _g(baseline), {})]
    if best is not None:
        trace_runs.append((best["name"], _g(best), best["rule"]))
    trace_cases = []
    if spec.analysis.traces:
        seen = set()
        for s in SET_NAMES:
            for label, cs in sets[s]:
                fam = any(c.family != c.scenario.name for c in cs)
                pick = cs[: (spec.analysis.overlay if s == "test" else 1)] if fam else cs
                for c in pick:
                    if c.scenario.name not in seen:
                        seen.add(c.scenario.name)
                        trace_cases.append((s, label, c))
        groups = {}
        for item in trace_cases:  # one task per obstacle-slot structure (a batched traced call each)
            groups.setdefault(len(item[2].scenario.obstacle_list()) > 0, []).append(item)
        trace_groups = list(groups.values())
        p3 += [("traces", T.traces_task, (study, [c for _, _, c in g], trace_runs)) for g in trace_groups]
    n_tr = len(p3)
    if spec.analysis.bound:
        for c in free_cases:
            runs_b = list(trace_runs)
            if own[c.scenario.name]["gains"] is not None:
                runs_b.append((f"tuned on {c.scenario.name}", np.array(own[c.scenario.name]["gains"]), {}))
            p3.append(("bound", T.bound_task, (study, c, runs_b, best["name"] if best else None)))
    n_b = len(p3)
    if spec.analysis.sensitivity and best is not None:
        p3.append(("sensitivity", T.sensitivity_task, (study, best, train_cases)))
    t1 = time.perf_counter()
    res3 = (T.parallel(study, p3, quiet, desc="held-out", costs=[_cost(t) for t in p3],
                       times=task_times.setdefault("held_out_and_analyses", [])) if p3 else [])
    t_heldout = time.perf_counter() - t1

    if sets["test"]:
        _merge([res3[i] for i, t in enumerate(p3[:n_sc]) if t[0] == "score test"], shown, "test")
    for s in ("validation", "train"):
        got = [res3[i] for i, t in enumerate(p3[:n_sc]) if t[0] == f"score {s}"]
        if got:
            _merge(got, combos, s)
    for r in combos:
        r["gate"] = gate(r, gate_set)
    if baseline_ideal is not None:
        baseline_ideal["gate"] = gate(baseline_ideal, gate_set)
    # Intervals against the baseline on every held-out (and validation) part, computed in the tasks: each
    # part holds its own until they move to the row's vs_baseline.
    for (part, _), iv in zip(opt_val, res3[i_iv] if i_iv is not None else []):
        part["vs_baseline"] = iv
    for r in combos + optimizers:
        r["vs_baseline"] = {s: {label: part.pop("vs_baseline") for label, part in r[s].items()}
                            for s in ("validation", "test") if r.get(s)}

    sweeps = {}
    for sw in spec.sweeps:
        X = _sweep_points(study, sw)
        vals = np.full(len(X), np.nan)
        feas = np.zeros(len(X), bool)
        rule = None
        for (s2, ch, rl), res in zip(sweep_slices, res3[n_sc:n_sw]):
            if s2 is sw:
                vals[ch] = res["value"]
                feas[ch] = res["feasible"]
                rule = rl
        path_csv = out / "sweeps" / f"{sw.name}.csv"
        path_csv.parent.mkdir(parents=True, exist_ok=True)
        part = path_csv.with_name(path_csv.name + ".part")
        with part.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(GAIN_NAMES) + ["objective", "feasible", "root_condition"])
            for xrow, v, f in zip(X, vals, feas):
                root = bool(xrow[0] ** 2 > 4 * xrow[2] * xrow[1])
                w.writerow([f"{q:.10g}" for q in xrow] + [f"{v:.10g}", int(f), int(root)])
        os.replace(part, path_csv)
        sweeps[sw.name] = {"file": str(path_csv.relative_to(out)), "params": list(sw.params),
                           "points": len(X), "kind": sw.kind, "log": sw.log, "rule": rule or {},
                           "rule_of": (best["name"] if (rule and best) else "literal")}

    traces = None
    if trace_cases:
        tdir = out / "traces"
        shutil.rmtree(tdir, ignore_errors=True)
        tdir.mkdir()
        files = []
        row_fmt = ",".join(["%.6g"] * len(T.TRACE_COLUMNS)) + "\r\n"
        flat = [(item, r) for g, rs in zip(trace_groups, res3[n_sw:n_tr]) for item, r in zip(g, rs)]
        for (s, label, c), res in flat:
            for name, cols in res["traces"].items():
                fn = f"{_safe(name)}__{_safe(res['scenario'])}.csv"
                with (tdir / (fn + ".part")).open("w", newline="") as fh:
                    csv.writer(fh).writerow(T.TRACE_COLUMNS)
                    rows = np.column_stack([np.asarray(cols[k], dtype=float) for k in T.TRACE_COLUMNS]).tolist()
                    fh.write("".join(row_fmt % tuple(r) for r in rows))  # (csv's own rows, 3x faster)
                os.replace(tdir / (fn + ".part"), tdir / fn)
                files.append({"row": name, "case": res["scenario"], "set": s, "part": label, "file": fn})
        traces = {"dir": "traces", "columns": list(T.TRACE_COLUMNS), "files": files}
    bounds = {}
    for res in res3[n_tr:n_b]:
        bounds[res.pop("scenario")] = res
    for name, o in own.items():
        if name in bounds:
            bounds[name]["own_tuning"] = o
    sensitivity = res3[n_b] if len(res3) > n_b else None
    if sensitivity is not None:
        sensitivity = dict(sensitivity)

    wall = time.perf_counter() - t0
    ref_sc = train_cases[0].scenario
    summary = {
        "study": spec.name, "description": spec.description, "file": str(study.path),
        "file_sha256": study.file_hash, "toolkit_version": __version__,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "seed": spec.seed, "n_jobs": spec.n_jobs, "backend": spec.backend, "wall_time": wall,
        "search_time": t_search, "phase_times": {"search": t_search, "held_out_and_analyses": t_heldout},
        "task_times": {ph: [{"task": t, "start": round(st - t0_clock, 3), "seconds": round(w, 3)} for t, st, w in v]
                       for ph, v in task_times.items()},
        "sets": _set_info(study, sets), "gate_set": gate_set,
        "families": {k: v.model_dump(mode="json") for k, v in spec.families.items()},
        "reference": {"scenario": ref_sc.name, "coefficients": ref_sc.ref_coefficients.tolist(),
                      "start": _nominal_start(study, train_cases[0])},
        "objective": asdict(spec.objective), "search": spec.search.model_dump(mode="json"),
        "config": {"profile": spec.config.profile, "plant": asdict(spec.plant()),
                   "robot": asdict(spec.config.robot), "lidar": asdict(spec.config.lidar),
                   "controller": asdict(spec.config.controller)},
        "baseline": baseline, "baseline_ideal": baseline_ideal, "combinations": combos,
        "optimizers": optimizers, "sweeps": sweeps, "best": best["name"] if best else None,
        "comparison": {"paper_gains_literal_rule": "baseline",
                       **({"paper_gains_tuned_rule": "paper gains + tuned rule",
                           "tuned_gains_literal_rule": "tuned gains + literal rule"} if combos else {}),
                       **({"tuned_gains_tuned_rule": best["name"]} if best else {})},
    }
    if traces:
        summary["traces"] = traces
    if bounds:
        summary["bounds"] = bounds
    if sensitivity is not None:
        summary["sensitivity"] = sensitivity
    summary["wall_time_total"] = time.perf_counter() - t0
    _write_summary(out, summary)
    for stale in ("gains.yaml", "gains.json"):
        (out / stale).unlink(missing_ok=True)  # never leave an older export beside a new summary
    if spec.analysis.export and best is not None:
        from ..export import export_result

        export_result(out, fmt="ros2")
        export_result(out, fmt="json")
    if spec.analysis.report:
        from ..report import write_report

        write_report(out)
    if not quiet:
        print(format_summary(summary))
        print(f"results in {out}/" + (" (report.md, report.html)" if spec.analysis.report else ""))
    return summary
