"""Studies: one YAML file -> a whole tuning run -> ``results/<name>/``.

A study scores the paper's hand-tuned baseline, runs each listed optimizer
with its budget and seed, runs the listed sweeps, re-scores every result on
the training and the held-out scenarios, and writes

* ``summary.json``: per optimizer and for the baseline, the gains (and rule
  settings), train and test objective and per-scenario metrics, evaluations,
  wall time and root-condition margin;
* ``journal/<optimizer>.jsonl``: an append-only line per evaluation (kept on
  an interruption; ``--resume`` replays it instead of simulating again);
* ``sweeps/<name>.csv``: landscape tables.

Independent tasks (optimizer runs, sweep chunks) run in parallel with joblib
(``n_jobs``, default 2; ``backend: dask`` sends them to a Dask cluster).  Each
task is deterministic given its seed, so n_jobs changes the wall time only.
"""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import json
import math
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from . import __version__
from .baseline import paper_gains, paper_start_point
from .controller import GAIN_NAMES, ControllerSettings, Gains
from .errors import InputError, Interrupted, format_validation_error, read_text, yaml_error, yaml_line
from .lidar import LidarConfig
from .objective import CostSpec, Objective
from .optimize import METHODS, Tracker, check_options, minimize
from .plant import PLANT_FIELDS, PlantConfig, load_profile
from .robot import RobotConfig
from .scenario import load_scenario
from .sim.model import SimConfig
from .space import RULE_NAMES, SearchSpace

__all__ = ["StudySpec", "load_study", "run_study", "Study"]

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def _check_bounds(v: dict, allowed, what: str, positive: bool) -> dict:
    """Names known, ``lo < hi``, and ``lo > 0`` where the search is in logarithms."""
    unknown = [k for k in v if k not in allowed]
    if unknown:
        raise ValueError(f"unknown {what} {', '.join(unknown)}; known: {', '.join(allowed)}")
    for k, (lo, hi) in v.items():
        if not lo < hi:
            raise ValueError(f"{k}: inverted bounds [{lo}, {hi}]")
        if positive and lo <= 0:
            raise ValueError(f"{k}: the lower bound must be > 0 (the search is in log-gains)")
    return v


class ConfigSpec(_Strict):
    profile: str = "burger"  #: plant profile: a shipped name (smc_tune/profiles) or a YAML path
    plant: dict[str, Any] = {}  #: fields of the profile's PlantConfig to change
    robot: RobotConfig = RobotConfig()
    lidar: LidarConfig = LidarConfig()
    controller: ControllerSettings = ControllerSettings()

    @field_validator("plant")
    @classmethod
    def _plant_fields(cls, v):
        unknown = [k for k in v if k not in PLANT_FIELDS]
        if unknown:
            raise ValueError(f"unknown plant field(s) {', '.join(unknown)}; known: {', '.join(PLANT_FIELDS)}")
        return v


class ScenarioSets(_Strict):
    train: list[str] = Field(min_length=1)  #: what the search sees
    test: list[str] = []  #: held out: what the report judges


class SearchSpec(_Strict):
    bounds: dict[str, tuple[float, float]] = {
        "lambda_p": (0.05, 20.0), "lambda_i": (0.005, 10.0), "lambda_d": (1e-7, 1.0), "k": (1e-4, 0.5)}
    root_margin: float = Field(0.05, ge=0, lt=1)  #: delta in 4 ld li <= (1 - delta) lp^2
    rule: dict[str, tuple[float, float]] = {}  #: avoidance settings searched when an optimizer has tune_rule

    @field_validator("bounds")
    @classmethod
    def _gain_bounds(cls, v):
        missing = [k for k in GAIN_NAMES if k not in v]
        if missing:
            raise ValueError(f"bounds missing for {', '.join(missing)}")
        return _check_bounds(v, GAIN_NAMES, "gain(s)", positive=True)

    @field_validator("rule")
    @classmethod
    def _rule_bounds(cls, v):
        return _check_bounds(v, RULE_NAMES, "rule setting(s)", positive=False)


class OptimizerSpec(_Strict):
    method: str  #: a key of smc_tune.optimize.METHODS
    name: str | None = Field(None, pattern=NAME_PATTERN)  #: label (default: the method)
    budget: int = Field(500, ge=1)  #: simulator evaluations
    seed: int | None = None  #: default: the study's seed
    tune_rule: bool = False  #: also search the rule settings of search.rule
    options: dict = {}

    @field_validator("method")
    @classmethod
    def _known(cls, v):
        if v not in METHODS:
            raise ValueError(f"unknown optimizer {v!r}; known: {', '.join(METHODS)}")
        return v

    @model_validator(mode="after")
    def _options(self):
        check_options(self.method, self.options)
        return self

    @property
    def label(self) -> str:
        return self.name or self.method


class SweepSpec(_Strict):
    name: str = Field(pattern=NAME_PATTERN)
    kind: Literal["grid", "random", "lhs"] = "grid"
    params: dict[str, tuple[float, float]]  #: the gains swept (the others stay at the baseline)
    n: int = Field(15, ge=2, le=10000)  #: points per axis (grid) or in all (random, lhs)
    log: bool = True  #: sample the logarithms of the gains

    @field_validator("params")
    @classmethod
    def _gains_only(cls, v):
        if not v:
            raise ValueError("a sweep needs at least one gain")
        return _check_bounds(v, GAIN_NAMES, "gain(s)", positive=True)


GainVec = tuple[float, float, float, float]


class AnalysisSpec(_Strict):
    """What is computed after the searches (all on by default)."""

    traces: bool = True  #: per-step traces of the baseline and every result on the training scenarios
    bound: bool = True  #: optimal-control ISE bound of every obstacle-free scenario
    sensitivity: bool = True  #: quadratic model and tolerance box around the best gains
    sensitivity_loss: float = Field(0.05, gt=0, lt=1)  #: loss the tolerance box may cost
    export: bool = True  #: gains.yaml (ROS 2) and gains.json of the best feasible gains
    report: bool = True  #: report.md, report.html and figures


class StudySpec(_Strict):
    """The study file's schema."""

    name: str = Field(pattern=NAME_PATTERN)
    description: str = ""
    seed: int = 0
    n_jobs: int = Field(2, ge=1, le=256)
    backend: Literal["loky", "dask"] = "loky"
    dask_scheduler: str | None = None  #: address of a Dask scheduler (backend: dask); none: a local cluster
    config: ConfigSpec = ConfigSpec()
    scenarios: ScenarioSets
    objective: CostSpec = CostSpec()
    search: SearchSpec = SearchSpec()
    baseline: Literal["paper"] | GainVec = "paper"
    start: Literal["paper", "paper_start"] | GainVec = "paper_start"
    repair_start: bool = True  #: project an infeasible start onto the feasible set (else: an error)
    optimizers: list[OptimizerSpec] = Field(min_length=1)
    sweeps: list[SweepSpec] = []
    analysis: AnalysisSpec = AnalysisSpec()

    @model_validator(mode="after")
    def _unique(self):
        labels = [o.label for o in self.optimizers]
        dup = sorted({n for n in labels if labels.count(n) > 1})
        if dup:
            raise ValueError(f"optimizer names must be unique (set name:); repeated: {', '.join(dup)}")
        if any(o.tune_rule for o in self.optimizers) and not self.search.rule:
            raise ValueError("an optimizer has tune_rule: true but search.rule names no setting")
        return self

    def plant(self) -> PlantConfig:
        """The profile with the study's changes (raises ``ValueError``, or InputError for the profile)."""
        return replace(load_profile(self.config.profile), **self.config.plant)

    def sim_config(self, plant: PlantConfig | None = None) -> SimConfig:
        c = self.config
        return SimConfig(robot=c.robot, lidar=c.lidar, controller=c.controller,
                         plant=self.plant() if plant is None else plant)


@dataclass
class Study:
    """A validated study, ready to run."""

    spec: StudySpec
    path: Path
    text: str

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def optimizers(self):
        return self.spec.optimizers

    @property
    def scenarios(self):
        return self.spec.scenarios

    @property
    def file_hash(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def space(self, tune_rule: bool) -> SearchSpace:
        b = dict(self.spec.search.bounds)
        if tune_rule:
            b.update(self.spec.search.rule)
        return SearchSpace(b, self.spec.search.root_margin)

    def baseline_gains(self) -> Gains:
        b = self.spec.baseline
        return paper_gains() if b == "paper" else Gains(*b)

    def start_gains(self) -> np.ndarray:
        s = self.spec.start
        if s == "paper":
            return paper_gains().as_array()
        if s == "paper_start":
            return paper_start_point().as_array()
        return np.array(s, dtype=float)


def _fail(path, node, loc, msg):
    line = yaml_line(node, loc)
    where = f"{path}:{line}" if line else str(path)
    dotted = ".".join(str(p) for p in loc)
    raise InputError(f"{where}: {dotted}: {msg}")


def load_study(path) -> Study:
    """Read and validate a study file; raises :class:`InputError` naming the field and line."""
    path = Path(path)
    text = read_text(path)
    try:
        node = yaml.compose(text)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise yaml_error(path, exc) from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: a study must be a mapping of fields")
    try:
        spec = StudySpec.model_validate(data)
    except ValidationError as exc:
        raise InputError(format_validation_error(exc, str(path), node)) from None
    # Checks that need the rest of the toolkit.
    for part in ("train", "test"):
        for i, name in enumerate(getattr(spec.scenarios, part)):
            ref = name
            if not os.path.isabs(name) and ("/" in name or name.endswith((".yaml", ".yml"))):
                ref = str(path.parent / name)
            try:
                load_scenario(ref)
            except InputError as exc:
                _fail(path, node, ["scenarios", part, i], str(exc))
            getattr(spec.scenarios, part)[i] = ref
    prof = spec.config.profile
    if not os.path.isabs(prof) and ("/" in prof or prof.endswith((".yaml", ".yml"))):
        spec.config.profile = str(path.parent / prof)
    try:
        load_profile(spec.config.profile)
    except InputError as exc:
        _fail(path, node, ["config", "profile"], str(exc))
    try:
        spec.plant()
    except (ValueError, TypeError) as exc:
        _fail(path, node, ["config", "plant"], str(exc))
    try:
        spec.sim_config()
    except ValueError as exc:
        _fail(path, node, ["config"], str(exc))
    study = Study(spec=spec, path=path, text=text)
    for tune in (False, True):
        if tune and not spec.search.rule:
            continue
        try:
            study.space(tune)
        except ValueError as exc:
            _fail(path, node, ["search"], str(exc))
    x0 = study.start_gains()
    lp, li, ld, k = x0
    if not lp**2 > 4 * ld * li and not spec.repair_start:
        _fail(path, node, ["start"], f"start {list(x0)} breaks the root condition lambda_p^2 > "
              f"4 lambda_d lambda_i ({lp**2:g} <= {4 * ld * li:g}) and repair_start is false")
    if min(x0) <= 0:
        _fail(path, node, ["start"], "start gains must be > 0 (the search is in log-gains)")
    if spec.baseline != "paper":
        try:
            Gains(*spec.baseline)
        except ValueError as exc:
            _fail(path, node, ["baseline"], str(exc))
    if spec.backend == "dask":
        try:
            import distributed  # noqa: F401
        except ImportError:
            _fail(path, node, ["backend"], "backend 'dask' needs dask.distributed "
                  "(pip install 'smc-tune[dask]')")
    return study


# ---------------------------------------------------------------------------
# Tasks (top-level functions: they cross process boundaries)
# ---------------------------------------------------------------------------

def _objective(study: Study, tune_rule: bool, scenarios, plant=None) -> Objective:
    return Objective(study.space(tune_rule), scenarios, study.spec.sim_config(plant), study.spec.objective,
                     n_threads=1, seed=study.spec.seed)


def _read_journal(path: Path) -> dict:
    cache = {}
    if not path.exists():
        return cache
    with path.open() as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                break  # a line cut by a kill: everything before it counts
            rec["y_eval"] = rec["y"]
            cache[Tracker.key(rec["y_asked"])] = rec
    return cache


class _Journal:
    """Append-only JSON lines, flushed to disk per evaluation batch."""

    def __init__(self, path: Path, resume: bool):
        path.parent.mkdir(parents=True, exist_ok=True)
        if resume and path.exists():
            # Drop a partial last line left by a kill.
            raw = path.read_bytes()
            if raw and not raw.endswith(b"\n"):
                path.write_bytes(raw[: raw.rfind(b"\n") + 1])
        self.fh = path.open("a" if resume else "w")

    def __call__(self, rec: dict) -> None:
        self.fh.write(json.dumps(rec) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self):
        self.fh.close()


def _run_optimizer(study: Study, opt: OptimizerSpec, out: Path, resume: bool) -> dict:
    obj = _objective(study, opt.tune_rule, study.scenarios.train)
    space = obj.space
    x0 = study.start_gains()
    y0 = np.log(x0)
    if opt.tune_rule:
        av = study.spec.config.controller.avoidance
        current = {"r_o": av.r_o, "release": av.release_distance, "hold_time": av.hold_time,
                   "u_avoid": av.u_avoid, "w_avoid": av.w_avoid, "phi": study.spec.config.controller.phi}
        y0 = np.concatenate([y0, [space._to_y1(n, current[n]) for n in space.rule_names]])
        y0[4:] = np.clip(y0[4:], 0.0, 1.0)
    path = out / "journal" / f"{opt.label}.jsonl"
    cache = _read_journal(path) if resume else {}
    journal = _Journal(path, resume)
    try:
        res = minimize(obj, y0, opt.method, budget=opt.budget,
                       seed=study.spec.seed if opt.seed is None else opt.seed,
                       options=opt.options, journal=journal, cache=cache)
    finally:
        journal.close()
    d = res.to_dict()
    d["replayed"] = len(cache)
    d["name"] = opt.label
    d["tune_rule"] = opt.tune_rule
    return d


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


def _score_rows(study: Study, X: np.ndarray, scenarios, tune_rule: bool, plant=None) -> dict:
    obj = _objective(study, tune_rule, scenarios, plant)
    ev = obj.evaluate_x(X)
    return {"value": ev.value.tolist(), "penalized": ev.penalized.tolist(),
            "feasible": ev.feasible.tolist(), "reason": ev.reason,
            "per_scenario": {k: v.tolist() for k, v in ev.per_scenario.items()},
            "scenarios": list(obj.scenario_names)}


def _sweep_chunk(study: Study, X: np.ndarray) -> dict:
    return _score_rows(study, X, study.scenarios.train, False)


# ---------------------------------------------------------------------------
# Runner
# ---------------------------------------------------------------------------

def _task_cost(o: OptimizerSpec) -> float:
    """Rough cost of an optimizer task in simulator evaluations (for scheduling only)."""
    if o.method == "casadi":
        # An IPOPT start costs about as much as 600 evaluations of the exact simulator.
        return 600.0 * o.options.get("starts", 3)
    return float(o.budget)


def _parallel(study: Study, tasks, quiet: bool, desc: str = "search", costs=None):
    """Run ``(label, fn, args)`` tasks with joblib, with a progress bar over finished tasks.

    Tasks are dispatched longest first (``costs``), so that a long task does not
    start last and leave the other workers idle; results come back in task order.
    """
    from joblib import Parallel, delayed, parallel_backend
    from tqdm import tqdm

    n_jobs = min(study.spec.n_jobs, max(1, len(tasks)))
    bar = tqdm(total=len(tasks), desc=f"{study.name} {desc}", unit="task", disable=quiet, file=sys.stderr)
    results = [None] * len(tasks)

    def consume(gen):
        for i, r in gen:
            results[i] = r
            bar.update(1)
            bar.set_postfix_str(tasks[i][0])

    order = sorted(range(len(tasks)), key=lambda i: -(costs[i] if costs else 0.0))
    calls = (delayed(_indexed)(i, tasks[i][1], *tasks[i][2]) for i in order)
    try:
        if study.spec.backend == "dask":
            from distributed import Client, LocalCluster

            if study.spec.dask_scheduler:
                client = Client(study.spec.dask_scheduler)
                cluster = None
            else:
                cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
                client = Client(cluster)
            try:
                with parallel_backend("dask"):
                    consume(Parallel(n_jobs=n_jobs, return_as="generator_unordered")(calls))
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
        elif n_jobs == 1:
            consume(_indexed(i, tasks[i][1], *tasks[i][2]) for i in order)
        else:
            consume(Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered")(calls))
    finally:
        bar.close()
    return results


def _indexed(i, fn, *args):
    return i, fn(*args)


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating,)):
        return _jsonable(float(v))
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v


def _entry(label, x: dict, train: dict, test: dict | None, extra: dict) -> dict:
    gains = {n: x[n] for n in GAIN_NAMES}
    lp, li, ld = gains["lambda_p"], gains["lambda_i"], gains["lambda_d"]

    def per(sc):
        return {name: {k: v[0][j] for k, v in sc["per_scenario"].items()}
                for j, name in enumerate(sc["scenarios"])}

    e = {"name": label, "gains": gains, "rule": {k: v for k, v in x.items() if k not in GAIN_NAMES},
         "root_margin": 1 - 4 * ld * li / lp**2,
         "train": {"objective": train["value"][0], "feasible": train["feasible"][0],
                   "reason": train["reason"][0], "scenarios": per(train)}}
    if test is not None:
        e["test"] = {"objective": test["value"][0], "feasible": test["feasible"][0],
                     "reason": test["reason"][0], "scenarios": per(test)}
    e.update(extra)
    return e


def run_study(path, *, resume: bool = False, quiet: bool = False, out=None) -> dict:
    """Run a study file and write its results folder; returns the summary."""
    study = load_study(path)
    spec = study.spec
    out = Path(out) if out else Path("results") / spec.name
    if not resume and out.exists():
        shutil.rmtree(out / "journal", ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    tasks = [(o.label, _run_optimizer, (study, o, out, resume)) for o in spec.optimizers]
    costs = [_task_cost(o) for o in spec.optimizers]
    sweep_slices = []
    for sw in spec.sweeps:
        X = _sweep_points(study, sw)
        chunks = np.array_split(np.arange(len(X)), max(1, min(len(X), 2 * spec.n_jobs)))
        for ch in chunks:
            sweep_slices.append((sw, ch))
            tasks.append((f"sweep {sw.name}", _sweep_chunk, (study, X[ch])))
            costs.append(len(ch))
    try:
        results = _parallel(study, tasks, quiet, costs=costs)
    except KeyboardInterrupt:
        n = sum(len(_read_journal(p)) for p in (out / "journal").glob("*.jsonl"))
        raise Interrupted(f"interrupted: {n} evaluations are journaled in {out / 'journal'}; "
                          f"continue with --resume") from None
    opt_results = results[: len(spec.optimizers)]
    sweep_results = results[len(spec.optimizers):]

    # Re-score the baseline and every result on the training and the held-out sets.
    base = study.baseline_gains()
    has_test = bool(spec.scenarios.test)
    base_x = {n: getattr(base, n) for n in GAIN_NAMES}
    base_train = _score_rows(study, base.as_array()[None, :], spec.scenarios.train, False)
    base_test = _score_rows(study, base.as_array()[None, :], spec.scenarios.test, False) if has_test else None
    summary_opts = []
    for o, r in zip(spec.optimizers, opt_results):
        x = r["x"]
        row = np.array([x[n] for n in study.space(o.tune_rule).names])
        tr = _score_rows(study, row[None, :], spec.scenarios.train, o.tune_rule)
        te = _score_rows(study, row[None, :], spec.scenarios.test, o.tune_rule) if has_test else None
        extra = {k: r[k] for k in ("method", "seed", "n_evaluations", "wall_time", "stop_reason",
                                   "history", "message", "replayed", "tune_rule")}
        extra["feasible_found"] = r["feasible"]
        if not r["feasible"]:
            extra["verdict"] = (f"no feasible candidate found in {r['n_evaluations']} evaluations; "
                                f"the least bad one: {r['reason']}")
        else:
            extra["verdict"] = "feasible"
        summary_opts.append(_entry(o.label, x, tr, te, extra))

    # Sweep tables.
    sweeps = {}
    for sw in spec.sweeps:
        X = _sweep_points(study, sw)
        vals = np.full(len(X), np.nan)
        feas = np.zeros(len(X), bool)
        for (s2, ch), res in zip(sweep_slices, sweep_results):
            if s2 is sw:
                vals[ch] = res["value"]
                feas[ch] = res["feasible"]
        path_csv = out / "sweeps" / f"{sw.name}.csv"
        path_csv.parent.mkdir(parents=True, exist_ok=True)
        with path_csv.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(GAIN_NAMES) + ["objective", "feasible", "root_condition"])
            for xrow, v, f in zip(X, vals, feas):
                root = bool(xrow[0] ** 2 > 4 * xrow[2] * xrow[1])
                w.writerow([f"{q:.10g}" for q in xrow] + [f"{v:.10g}", int(f), int(root)])
        sweeps[sw.name] = {"file": str(path_csv.relative_to(out)), "params": list(sw.params),
                           "points": len(X), "kind": sw.kind, "log": sw.log}

    wall = time.perf_counter() - t0
    baseline = _entry("baseline", base_x, base_train, base_test, {"source": str(spec.baseline)})
    # The paper's reading of its own gains: the baseline again on the ideal plant.
    ideal = load_profile("ideal")
    baseline_ideal = None
    if spec.plant() != ideal:
        bi_train = _score_rows(study, base.as_array()[None, :], spec.scenarios.train, False, ideal)
        bi_test = (_score_rows(study, base.as_array()[None, :], spec.scenarios.test, False, ideal)
                   if has_test else None)
        baseline_ideal = _entry("baseline (ideal plant)", base_x, bi_train, bi_test,
                                {"source": str(spec.baseline), "profile": "ideal"})
    summary = {
        "study": spec.name, "description": spec.description, "file": str(study.path),
        "file_sha256": study.file_hash, "toolkit_version": __version__,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "seed": spec.seed, "n_jobs": spec.n_jobs, "backend": spec.backend, "wall_time": wall,
        "scenarios": {"train": list(spec.scenarios.train), "test": list(spec.scenarios.test)},
        "objective": asdict(spec.objective), "search": spec.search.model_dump(mode="json"),
        "config": {"profile": spec.config.profile, "plant": asdict(spec.plant()),
                   "robot": asdict(spec.config.robot), "lidar": asdict(spec.config.lidar),
                   "controller": asdict(spec.config.controller)},
        "baseline": baseline, "baseline_ideal": baseline_ideal, "optimizers": summary_opts, "sweeps": sweeps,
        "comparison": _comparison(baseline, summary_opts),
    }
    _write_summary(out, summary)
    _analyse(study, out, summary, quiet)
    summary["wall_time_total"] = time.perf_counter() - t0
    _write_summary(out, summary)
    if spec.analysis.export and any(o["train"]["feasible"] for o in summary_opts):
        from .export import export_result

        export_result(out, fmt="ros2")
        export_result(out, fmt="json")
    if spec.analysis.report:
        from .report import write_report

        write_report(out)
    if not quiet:
        print(format_summary(summary))
        print(f"results in {out}/" + (" (report.md, report.html)" if spec.analysis.report else ""))
    return summary


def _write_summary(out: Path, summary: dict) -> None:
    tmp = out / "summary.json.part"
    tmp.write_text(json.dumps(_jsonable(summary), indent=2))
    os.replace(tmp, out / "summary.json")


TRACE_COLUMNS = ("t", "x", "y", "psi", "hx", "hy", "hdx", "hdy", "ex", "ey", "u", "w", "mode", "d_near",
                 "clearance")


def _rows_to_run(study: Study, summary: dict):
    """(name, gains row, overrides) of the baseline and every optimizer result."""
    base = study.baseline_gains().as_array()
    out = [("baseline", base, None)]
    for o in summary["optimizers"]:
        g = np.array([o["gains"][n] for n in GAIN_NAMES])
        ov = {k: [v] for k, v in o["rule"].items()} or None
        out.append((o["name"], g, ov))
    return out


def _traces_task(study: Study, sc_name: str, runs) -> dict:
    from .sim import Simulator

    sim = Simulator([sc_name], study.spec.sim_config(), seed=study.spec.seed)
    out = {}
    for name, g, ov in runs:
        tr = sim.run(g[None, :], overrides=ov, traces=True).traces
        out[name] = {k: tr[k][0, 0] for k in TRACE_COLUMNS}
    return {"scenario": sim.names[0], "traces": out}


def _bound_task(study: Study, sc_name: str, runs, best_name) -> dict:
    from .analysis import guess_from_traces, ocp_bound
    from .sim import Simulator

    cfg = study.spec.sim_config()
    sc = load_scenario(sc_name)
    sim = Simulator([sc], cfg, seed=study.spec.seed)
    results, laws = [], {}
    for name, g, ov in runs:
        tr = sim.run(g[None, :], overrides=ov, traces=True)
        laws[name] = float(tr.metrics["ise"][0, 0])
        if name in ("baseline", best_name):
            guess = guess_from_traces({k: v[0, 0] for k, v in tr.traces.items()})
            results.append(ocp_bound(sc, cfg, guess=guess))
    ok = [r for r in results if r["status"] == "optimal"] or results
    b = min(ok, key=lambda r: r["ise"])
    return {"scenario": sc.name, "ise": b["ise"], "status": b["status"], "laws": laws,
            "best_law": min(laws, key=laws.get), "ratio": min(laws.values()) / b["ise"] if b["ise"] > 0
            else math.inf, "limits": b["limits"]}


def _sensitivity_task(study: Study, best: dict) -> dict:
    from .analysis import sensitivity

    obj = _objective(study, best["tune_rule"], study.spec.scenarios.train)
    x = np.array([best["gains"][n] for n in GAIN_NAMES] + [best["rule"][n] for n in obj.space.rule_names])
    sens = sensitivity(obj, x, loss=study.spec.analysis.sensitivity_loss, seed=study.spec.seed)
    sens["around"] = best["name"]
    return sens


def _analyse(study: Study, out: Path, summary: dict, quiet: bool) -> None:
    """Traces, optimal-control bounds and sensitivity, as parallel tasks."""
    spec = study.spec
    an = spec.analysis
    runs = _rows_to_run(study, summary)
    feas = [o for o in summary["optimizers"] if o["train"]["feasible"]]
    best = min(feas, key=lambda o: o["train"]["objective"]) if feas else None
    summary["best"] = best["name"] if best else None
    tasks = []
    if an.traces:
        tasks += [("traces", _traces_task, (study, sc, runs)) for sc in spec.scenarios.train]
    if an.bound:
        seen = set()
        for sc_name in list(spec.scenarios.train) + list(spec.scenarios.test):
            sc = load_scenario(sc_name)
            if not sc.obstacle_list() and sc.name not in seen:
                seen.add(sc.name)
                tasks.append(("bound", _bound_task, (study, sc_name, runs, summary["best"])))
    if an.sensitivity and best is not None:
        tasks.append(("sensitivity", _sensitivity_task, (study, best)))
    results = _parallel(study, tasks, quiet, desc="analysis") if tasks else []
    bounds = {}
    for (kind, _, _), res in zip(tasks, results):
        if kind == "traces":
            tdir = out / "traces"
            tdir.mkdir(exist_ok=True)
            for name, cols in res["traces"].items():
                with (tdir / f"{name}__{res['scenario']}.csv").open("w", newline="") as fh:
                    w = csv.writer(fh)
                    w.writerow(TRACE_COLUMNS)
                    for i in range(len(cols["t"])):
                        w.writerow([f"{cols[k][i]:.6g}" for k in TRACE_COLUMNS])
            summary["traces"] = {"dir": "traces", "columns": list(TRACE_COLUMNS),
                                 "scenarios": [load_scenario(s).name for s in spec.scenarios.train]}
        elif kind == "bound":
            bounds[res.pop("scenario")] = res
        else:
            summary["sensitivity"] = res
    if bounds:
        summary["bounds"] = bounds


def _comparison(baseline: dict, opts: list) -> dict:
    """The three rows: paper gains + literal rule, tuned gains + literal rule, tuned gains + tuned rule."""

    def best(rows):
        feas = [r for r in rows if r["train"]["feasible"]]
        pool = feas or rows
        return min(pool, key=lambda r: r["train"]["objective"]) if pool else None

    literal = best([r for r in opts if not r["tune_rule"]])
    tuned = best([r for r in opts if r["tune_rule"]])
    rows = {"paper_gains_literal_rule": baseline["name"]}
    if literal is not None:
        rows["tuned_gains_literal_rule"] = literal["name"]
    if tuned is not None:
        rows["tuned_gains_tuned_rule"] = tuned["name"]
    return rows


def _fmt_j(v, width: int = 10) -> str:
    """An objective, or 'contact' where a run touched an obstacle (it has no score)."""
    if v is None or not math.isfinite(v):
        return f"{'contact':>{width}}"
    return f"{v:>{width}.4f}"


def format_summary(summary: dict) -> str:
    """A plain-text table of a summary."""
    lines = [f"study {summary['study']}: {summary['wall_time']:.1f} s on {summary['n_jobs']} job(s), "
             f"plant {Path(str(summary['config'].get('profile', 'ideal'))).stem}"]
    head = f"{'':<24}{'train J':>10}{'test J':>10}{'evals':>7}{'time s':>8}{'margin':>8}  collision-free / verdict"
    lines.append(head)
    rows = [summary["baseline"]] + summary["optimizers"]
    if summary.get("baseline_ideal"):
        rows.insert(1, summary["baseline_ideal"])
    for r in rows:
        te = r.get("test", {}).get("objective") if "test" in r else None
        tj = _fmt_j(te) if "test" in r else f"{'-':>10}"
        ok = "yes" if r["train"]["feasible"] else f"no: {r['train']['reason']}"
        lines.append(f"{r['name']:<24}{_fmt_j(r['train']['objective'])}{tj}"
                     f"{r.get('n_evaluations', 0):>7}{r.get('wall_time', 0.0):>8.1f}"
                     f"{r['root_margin']:>8.3f}  {ok}")
    return "\n".join(lines)
