"""The study file's schema and its loading: every field validated, every error with its line."""

from __future__ import annotations

import dataclasses
import hashlib
import re
import math
import typing
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import Discriminator, Field, Tag, ValidationError, field_validator, model_validator

from ..errors import InputError
from ..files import format_validation_error, load_yaml, read_text, yaml_line
from ..model.family import FamilySpec, draw_cases, fixed_cases
from ..model.lidar import LidarConfig
from ..model.plant import PlantConfig, check_plant_fields, load_lidar, load_profile
from ..model.robot import RobotConfig
from ..model.scenario import load_scenario, resolve_beside
from ..model.strict import StrictModel, bool_message, bool_where_number
from ..runtime.law import with_rule
from ..runtime.records import GAIN_NAMES, ControllerSettings, Gains
from ..sim.layout import MAX_STEPS, check_timing, SimConfig
from ..tuning.baseline import paper_gains, paper_start_point
from ..tuning.gradient import SMOOTH_METRICS, unsmoothable
from ..tuning.objective import CostSpec
from ..tuning.optimize import METHODS, check_options
from ..tuning.space import CATEGORIES, RULE_NAMES, SearchSpace

__all__ = ["StudySpec", "Study", "load_study", "SET_NAMES"]

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
SET_NAMES = ("train", "validation", "test")


#: Seeds are whole numbers in [0, 2**26) (the simulator's counter-based draws take them exactly).
MAX_SEED = 2**26
#: Points of one sweep at most.
MAX_SWEEP_POINTS = 1_000_000
#: Memory of one simulator batch at most, and what a rollout holds (state and parameters, twice) [bytes].
MAX_BATCH_BYTES = 4 * 2**30
STATE_BYTES = 2 * 8 * 400


_Strict = StrictModel


#: A Dask scheduler's address: a protocol, a host (name, IPv4, or [IPv6]) and a port.
DASK_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|ucx)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9]([A-Za-z0-9.-]{0,252})):"
                          r"([1-9][0-9]{0,4})/?$")

#: The range a gain's bound may take: a gain beyond it is no controller (its squares overflow the law's
#: integrals, and no axis of the report can draw it).
GAIN_RANGE = (1e-12, 1e6)


def _check_bounds(v: dict, allowed, what: str, positive: bool) -> dict:
    """Names known, ``lo < hi``, and ``lo > 0`` where the search is in logarithms (gains within
    :data:`GAIN_RANGE`)."""
    unknown = [k for k in v if k not in allowed]
    if unknown:
        raise ValueError(f"unknown {what} {', '.join(unknown)}; known: {', '.join(allowed)}")
    for k, (lo, hi) in v.items():
        if not lo < hi:
            raise ValueError(f"{k}: inverted bounds [{lo}, {hi}]")
        if positive and lo <= 0:
            raise ValueError(f"{k}: the lower bound must be > 0 (the search is in log-gains)")
        if positive and not (GAIN_RANGE[0] <= lo and hi <= GAIN_RANGE[1]):
            raise ValueError(f"{k}: bounds [{lo:g}, {hi:g}] reach beyond [{GAIN_RANGE[0]:g}, {GAIN_RANGE[1]:g}], "
                             f"where no gain of this controller lies")
    return v


def _true_booleans(cls, raw, where: str):
    """Refuse a non-boolean where a record's boolean field is (pydantic would read ``"no"`` or ``1`` as one), in
    ``raw`` and its nested records; ``raw`` as given."""
    if isinstance(raw, dict) and dataclasses.is_dataclass(cls):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name not in raw:
                continue
            t = hints.get(f.name)
            if t is bool and not isinstance(raw[f.name], bool):
                raise ValueError(f"{where}.{f.name} must be true or false, got {raw[f.name]!r}")
            if isinstance(t, type) and dataclasses.is_dataclass(t):
                _true_booleans(t, raw[f.name], f"{where}.{f.name}")
    return raw


class ConfigSpec(_Strict):
    profile: str = "burger"
    """plant profile: a shipped name (smc_tune/model/profiles) or a YAML path"""
    plant: dict[str, Any] = {}
    """fields of the profile's PlantConfig to change"""
    robot: RobotConfig = RobotConfig()
    """the robot's geometry and limits (the Burger's by default)"""
    lidar: dict[str, Any] = {}
    """fields of the profile's LiDAR (the LDS-01, or the profile's own) to change"""
    controller: ControllerSettings = ControllerSettings()
    """the controller's settings besides the gains: offset point, switching function, rates, limits, avoidance rule"""

    _controller_booleans = field_validator("controller", mode="before")(
        lambda cls, v: _true_booleans(ControllerSettings, v, "controller"))

    @field_validator("lidar")
    @classmethod
    def _lidar_fields(cls, v):
        known = tuple(f.name for f in dataclasses.fields(LidarConfig))
        unknown = [k for k in v if k not in known]
        if unknown:
            raise ValueError(f"unknown lidar field(s) {', '.join(unknown)}; known: {', '.join(known)}")
        where = bool_where_number(LidarConfig, v)
        if where is not None:
            raise ValueError(bool_message(where, v, "lidar"))
        return v

    @field_validator("plant")
    @classmethod
    def _plant_fields(cls, v):
        check_plant_fields(v)
        where = bool_where_number(PlantConfig, v)
        if where is not None:
            raise ValueError(bool_message(where, v))
        return v


class FamilyPart(_Strict):
    """``n`` members of a named family drawn from ``seed``."""

    family: str
    """the name of a family of the study's ``families``"""
    n: int = Field(ge=1, le=100_000)
    """members to draw"""
    seed: int = Field(ge=0, lt=MAX_SEED)
    """the seed member i is drawn from (with i): two sets never share a family's seed"""
    profile: str | None = None
    """the set-up the members run on: a plant profile (shipped name or YAML path) in place of the study's, with
    the study's ``config.plant`` changes and the family's variations (the LiDAR stays the study's; its scans
    must roll, or not, as the study's do)"""

    @property
    def label(self) -> str:
        return f"{self.family} (seed {self.seed})" + (f" on {Path(self.profile).stem}" if self.profile else "")


class ScenarioPart(_Strict):
    """Fixed scenarios (each a family of one) on the study's plant, or on a profile's."""

    scenarios: list[str] = Field(min_length=1)
    """shipped scenario names or scenario files (relative to the study file)"""
    draws: int = Field(1, ge=1, le=1000)
    """cases per scenario, each with its own draw of the random effects (slip, noise, jitter, scan drops): the
    ratios to the baseline are judged on their mean (common random numbers: the baseline meets the same draws)"""
    profile: str | None = None
    """the set-up they run on: a plant profile (shipped name or YAML path) in place of the study's, with the
    study's ``config.plant`` changes (the LiDAR stays the study's; a profile whose scans roll where the study's
    do not, or the other way round, takes obstacle-free scenarios only, which run on the study's scan model)"""

    @property
    def label(self) -> str:
        names = ", ".join(Path(s).stem for s in self.scenarios) if len(self.scenarios) <= 2 else "fixed scenarios"
        return names + (f" on {Path(self.profile).stem}" if self.profile else "")


def _part_kind(v) -> str:
    """Which kind of part a mapping is (``family`` names a family; anything else is fixed scenarios), so that
    a bad field is reported against that kind alone."""
    has = (lambda k: k in v) if isinstance(v, dict) else (lambda k: hasattr(v, k))
    return "family" if has("family") else "scenarios"


Part = Annotated[Union[Annotated[FamilyPart, Tag("family")], Annotated[ScenarioPart, Tag("scenarios")]],
                 Discriminator(_part_kind)]


def _as_list(v):
    if v is None:
        return []
    return v if isinstance(v, list) else [v]


class SetsSpec(_Strict):
    """The three disjoint sets: ``train`` (what the search sees), ``validation`` (what selects and
    gates the export) and ``test`` (reported only).  Each is one part or a list of parts."""

    train: list[Part] = Field(min_length=1)
    """what the searches see: one part or a list of parts"""
    validation: list[Part] = []
    """what chooses the best and gates the export (empty: the training set gates)"""
    test: list[Part] = []
    """reported only: never seen by a search or the choice"""

    _wrap = field_validator("train", "validation", "test", mode="before")(lambda cls, v: _as_list(v))

    @model_validator(mode="after")
    def _labels(self):
        for name in SET_NAMES:
            labels = [p.label for p in getattr(self, name)]
            dup = sorted({x for x in labels if labels.count(x) > 1})
            if dup:
                raise ValueError(f"{name}: parts repeated: {', '.join(dup)}")
        return self


class VariantSpec(_Strict):
    """A categorical variant of the avoidance rule: fixed settings a task searches the rest under."""

    name: str = Field(pattern=NAME_PATTERN, max_length=64)
    """the variant's name, shown in the run names (``cma-es[away]``)"""
    turn: Literal["left", "away"] | None = None
    """fixed turn direction while avoiding: ``left`` (the paper) or ``away`` from the nearest return"""
    wait: Literal["off", "after", "during"] | None = None
    """a reference that waits (see AvoidanceSettings.wait)"""
    hold_time: float | None = Field(None, ge=0)
    """fixed minimum episode [s] (not searched)"""
    wait_rate: float | None = Field(None, ge=0, le=1)
    """fixed clock rate of a waiting reference (not searched)"""
    settle_time: float | None = Field(None, ge=0, le=60)
    """fixed settle window [s] (not searched)"""
    hysteresis: bool | None = None
    """false: release at R_o (no hysteresis, ``release`` not searched)"""
    reverse: bool | None = None
    """false: the controller never drives backwards (u >= 0) under this variant"""
    style: Literal["switch", "filter", "detour"] | None = None
    """the rule's style (see AvoidanceSettings.style): the paper's switch, the barrier filter or the detour"""

    def fixed(self) -> dict:
        """The rule settings this variant fixes."""
        out = {}
        for n in ("turn", "wait", "hold_time", "wait_rate", "settle_time", "reverse", "style"):
            if getattr(self, n) is not None:
                out[n] = getattr(self, n)
        if self.hysteresis is False:
            out["release"] = None
        return out


def mixed_categories(variants) -> tuple:
    """The categorical settings (of :data:`~smc_tune.tuning.space.CATEGORIES`) in which ``variants`` differ,
    each fixed by all of them, with the choices they take: what a mixed search takes as coordinates."""
    out = {}
    for n in CATEGORIES:
        vals = [v.fixed().get(n) for v in variants]
        if None not in vals and len(set(vals)) > 1:
            out[n] = tuple(c for c in CATEGORIES[n] if c in vals)
    return out


class SearchSpec(_Strict):
    bounds: dict[str, tuple[float, float]] = {
        "lambda_p": (0.05, 20.0), "lambda_i": (0.005, 10.0), "lambda_d": (1e-7, 1.0), "k": (1e-4, 0.5)}
    """each gain's search interval [lo, hi] (lo > 0: searched in logarithms)"""
    root_margin: float = Field(0.05, ge=0, lt=1)
    """delta in 4 ld li <= (1 - delta) lp^2"""
    discrete_margin: float | None = Field(None, ge=0, lt=1)
    """delta_T in 4 ld + T^2 li <= (1 - delta_T) 2 T lp at the control period T: the sampled loop is stable on a plant without lag (Gazebo, ideal) and its commands do not flip sign every period; null: not held (the robot's lag hides what breaks it)"""
    rule: dict[str, tuple[float, float]] = {}
    """avoidance settings searched when an optimizer has tune_rule"""
    variants: list[VariantSpec] = []
    """categorical rule variants: one task each per tune_rule optimizer"""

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
        v = _check_bounds(v, RULE_NAMES, "rule setting(s)", positive=False)
        for k, (lo, hi) in v.items():
            if k in ("r_o", "release", "w_avoid") and lo <= 0:
                raise ValueError(f"{k}: the lower bound must be > 0 (a distance or a turn rate), got {lo}")
            if lo < 0:
                raise ValueError(f"{k}: the lower bound must be >= 0, got {lo}")
        return v

    @model_validator(mode="after")
    def _root_feasible(self):
        """Some point of the bounds meets the root condition with the margin (the projection needs one)."""
        (_, lp), (li, _), (ld, _) = self.bounds["lambda_p"], self.bounds["lambda_i"], self.bounds["lambda_d"]
        if not 4 * ld * li < (1 - self.root_margin) * lp**2:
            raise ValueError(f"no point of the bounds meets the root condition lambda_p^2 > 4 lambda_d lambda_i "
                             f"(with root_margin {self.root_margin}): even the largest lambda_p ({lp:g}) and the "
                             f"smallest lambda_i, lambda_d ({li:g}, {ld:g}) break it; widen the bounds")
        return self

    @model_validator(mode="after")
    def _unique_variants(self):
        names = [v.name for v in self.variants]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"variant names must be unique; repeated: {', '.join(dup)}")
        return self


class OptimizerSpec(_Strict):
    method: str
    """a key of smc_tune.tuning.optimize.METHODS"""
    name: str | None = Field(None, pattern=NAME_PATTERN, max_length=64)
    """label (default: the method)"""
    budget: int = Field(500, ge=1)
    """simulator evaluations at most (a cap: methods may stop on convergence)"""
    seed: int | None = Field(None, ge=0, lt=MAX_SEED)
    """first seed (default: the study's seed)"""
    seeds: int = Field(1, ge=1, le=64)
    """independent runs, seeds seed, seed+1, ..."""
    tune_rule: bool = False
    """also search the rule settings of search.rule (under each variant)"""
    variants: list[str] | None = None
    """which of search.variants it runs under (default: all)"""
    mixed: bool = False
    """The variants' categorical settings (turn direction, a reference that waits) as coordinates of each run
    (mixed-integer CMA-ES: every run searches every combination of them) instead of one run per variant."""
    polish: str | None = Field(None, pattern=NAME_PATTERN, max_length=64)
    """A second stage: start at the result of the earlier optimizer of this label (its chosen candidate, after
    validation) and search the gains only, under that result's rule."""
    stall: int | None = Field(None, ge=1, le=10_000_000)
    """Stop once the best feasible J has not improved by more than ``stall_tol`` (a share of it) for this many
    evaluations (stop reason "stagnated: ..."); the budget stays the cap.  None: run to the budget or to the
    method's own convergence."""
    stall_tol: float = Field(0.005, gt=0, lt=1)
    """with ``stall``: the share of the best feasible J an improvement must exceed to count"""
    presample: int = Field(0, ge=0, le=10_000)
    """(With ``tune_rule``) Latin-hypercube samples of the rule coordinates at the start gains, scored in one
    batch before the search, which then starts at the best of them (part of the budget): a search over a
    rule whose good settings are a narrow region starts in it rather than among contacts everywhere."""
    options: dict = {}
    """the method's own options (``smc-tune optimizers`` lists them with their defaults)"""

    @field_validator("method")
    @classmethod
    def _known(cls, v):
        if v not in METHODS:
            raise ValueError(f"unknown optimizer {v!r}; known: {', '.join(METHODS)}")
        return v

    @model_validator(mode="after")
    def _options(self):
        check_options(self.method, self.options)
        if self.presample and not self.tune_rule:
            raise ValueError("presample samples the rule: it needs tune_rule: true")
        if self.presample >= self.budget:
            raise ValueError(f"presample ({self.presample}) must be below the budget ({self.budget})")
        return self

    @property
    def label(self) -> str:
        return self.name or self.method


class SweepSpec(_Strict):
    name: str = Field(pattern=NAME_PATTERN, max_length=64)
    """the sweep's name (its file is ``sweeps/<name>.csv``)"""
    kind: Literal["grid", "random", "lhs"] = "grid"
    """``grid`` (n points per axis), ``random`` or ``lhs`` (Latin hypercube; n points in all)"""
    params: dict[str, tuple[float, float]]
    """the gains swept (the others stay at the baseline)"""
    n: int = Field(15, ge=2, le=10000)
    """points per axis (grid) or in all (random, lhs)"""
    log: bool = True
    """sample the logarithms of the gains"""
    rule: Literal["literal", "best"] = "best"
    """sweep under the paper's literal rule (as written: R_o 0.15 m, 0.05 m/s and 0.5 rad/s while avoiding) or the best result's rule"""

    @field_validator("params")
    @classmethod
    def _gains_only(cls, v):
        if not v:
            raise ValueError("a sweep needs at least one gain")
        return _check_bounds(v, GAIN_NAMES, "gain(s)", positive=True)

    @property
    def n_points(self) -> int:
        return self.n ** len(self.params) if self.kind == "grid" else self.n

    @model_validator(mode="after")
    def _size(self):
        if self.n_points > MAX_SWEEP_POINTS:
            raise ValueError(f"{self.n_points:.3g} points (n ** gains for a grid) is more than a sweep may have "
                             f"(limit {MAX_SWEEP_POINTS:,}): lower n")
        return self


GainVec = tuple[float, float, float, float]


class AnalysisSpec(_Strict):
    """What is computed after the searches (all on by default)."""

    traces: bool = True
    """per-step traces of the baseline and the best on the obstacle cases"""
    overlay: int = Field(12, ge=0, le=200)
    """held-out runs drawn in the family overlay figure"""
    candidates: int = Field(5, ge=1, le=50)
    """Per run, how many of its last improvements validation chooses among (the last one included)."""
    bound: bool = True
    """optimal-control ISE bound of every obstacle-free scenario"""
    own_budget: int = Field(1200, ge=12, le=100_000)
    """Evaluations of the law's own tuning on each obstacle-free scenario (CMA-ES), whose ISE the bound's
    headroom is measured with."""
    sensitivity: bool = True
    """quadratic model and tolerance box around the best gains"""
    sensitivity_loss: float = Field(0.05, gt=0, lt=1)
    """loss the tolerance box may cost"""
    bootstrap: int = Field(2000, ge=0, le=100_000)
    """resamples of the 95 % intervals (0: none)"""
    draws: int = Field(12, ge=0, le=1000)
    """Paired draws of the random effects on which the exported controller and the paper's gains are compared on
    every obstacle-free case of the validation and test sets (wins k/N, the mean ISE ratio and its interval, in the
    summary and the report); 0: none."""
    export: bool = True
    """gains.yaml (ROS 2) and gains.json of the best result that passes validation"""
    report: bool = True
    """report.md, report.html and figures"""


class StudySpec(_Strict):
    """The study file's schema."""

    name: str = Field(pattern=NAME_PATTERN, max_length=64)
    """the study's name: its results folder is ``results/<name>``"""
    description: str = Field("", max_length=10_000)
    """a sentence for the report's heading"""
    seed: int = Field(0, ge=0, lt=MAX_SEED)
    """the seed of every search, sweep and interval (each set draws its cases from its own seed)"""
    n_jobs: int = Field(2, ge=1, le=256)
    """lanes the study's tasks run on: this process and n_jobs - 1 worker processes (or Dask workers)"""
    backend: Literal["loky", "dask"] = "loky"
    """``loky``: worker processes on this machine; ``dask``: a Dask cluster (``dask_scheduler``, or a local one)"""
    dask_scheduler: str | None = None
    """address of a Dask scheduler (backend: dask); none: a local cluster"""

    @field_validator("dask_scheduler")
    @classmethod
    def _scheduler_address(cls, v):
        if v is not None and not DASK_ADDRESS.match(v):
            raise ValueError(f"dask_scheduler {v!r} is not a scheduler address: give tcp://HOST:PORT (or tls://, "
                             f"ws://, wss://, ucx://; e.g. tcp://10.0.0.5:8786)")
        return v
    config: ConfigSpec = ConfigSpec()
    """the plant, robot, LiDAR and controller settings every case starts from"""
    families: dict[str, FamilySpec] = {}
    """named families of cases (obstacle layouts, start spread, plant variations) the sets draw from"""

    @field_validator("families")
    @classmethod
    def _family_names(cls, v):
        bad = [k for k in v if not (re.fullmatch(NAME_PATTERN, k) and len(k) <= 64)]
        if bad:
            raise ValueError(f"family names are letters, digits, '_', '.' and '-', 64 at most; got {bad[0][:80]!r}")
        return v
    sets: SetsSpec
    """the train, validation and test sets (disjoint seeds)"""
    objective: CostSpec = CostSpec()
    """what a set's score is (the cost and its aggregation) and what makes it feasible (the constraints)"""
    search: SearchSpec = SearchSpec()
    """the search space: gain bounds, the root-condition margin, rule settings and rule variants"""
    baseline: Literal["paper"] | GainVec = "paper"
    """the gains every row is compared with: ``paper`` (1, 0.5, 1e-6, 0.01) or four numbers"""
    start: Literal["paper", "paper_start", "free_paths"] | GainVec = "paper_start"
    """Where the searches start: the paper's gains, its hand-tuning start point (1, 1, 0.1), given gains, or
    ``free_paths``: the gains first tuned (CMA-ES from the paper's start point, ``analysis.own_budget``
    evaluations) on the training set's obstacle-free cases, so that the searches over the obstacle family
    begin where the law already tracks."""
    repair_start: bool = True
    """project an infeasible start onto the feasible set (else: an error)"""
    optimizers: list[OptimizerSpec] = Field(min_length=1)
    """the searches to run, each with its method, budget and seeds"""
    sweeps: list[SweepSpec] = []
    """sweeps of the objective over the gains (grid, random or Latin hypercube), for the report"""
    analysis: AnalysisSpec = AnalysisSpec()
    """what is computed after the search (report, export, traces, bounds, sensitivity) and its budgets"""

    _objective_booleans = field_validator("objective", mode="before")(
        lambda cls, v: _true_booleans(CostSpec, v, "objective"))

    @model_validator(mode="before")
    @classmethod
    def _scenarios_are_sets(cls, data):
        """``scenarios: {train: [...], test: [...]}`` (fixed lists) is short for sets of fixed scenarios."""
        if isinstance(data, dict) and "scenarios" in data:
            if "sets" in data:
                raise ValueError("give either sets or scenarios, not both")
            data = dict(data)
            sc = data.pop("scenarios")
            if not isinstance(sc, dict):
                raise ValueError("scenarios must map train/validation/test to lists of scenarios")
            data["sets"] = {k: ({"scenarios": v} if isinstance(v, list) and v else v) for k, v in sc.items()
                            if v not in ([], None)}
        return data

    @model_validator(mode="after")
    def _unique(self):
        labels = [o.label for o in self.optimizers]
        dup = sorted({n for n in labels if labels.count(n) > 1})
        if dup:
            raise ValueError(f"optimizer names must be unique (set name:); repeated: {', '.join(dup)}")
        names = [sw.name for sw in self.sweeps]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"sweep names must be unique (each writes sweeps/<name>.csv); repeated: {', '.join(dup)}")
        dm = self.search.discrete_margin
        if dm is not None:
            T = 1.0 / self.config.controller.control_rate
            (_, lp), (li, _), (ld, _) = (self.search.bounds[n] for n in ("lambda_p", "lambda_i", "lambda_d"))
            if not 4 * ld + T**2 * li < (1 - dm) * 2 * T * lp:
                raise ValueError(f"search: no point of the bounds meets the sampled loop's condition 4 lambda_d + "
                                 f"T^2 lambda_i < 2 T lambda_p (T = {T:g} s, discrete_margin {dm}): even the "
                                 f"largest lambda_p ({lp:g}) and the smallest lambda_i, lambda_d ({li:g}, {ld:g}) "
                                 f"break it; widen the bounds or lower discrete_margin")
            if self.config.controller.derivative_filter_tau > 0:
                raise ValueError("search.discrete_margin: the condition is that of the unfiltered law; it needs "
                                 "config.controller.derivative_filter_tau: 0")
        if any(o.tune_rule for o in self.optimizers) and not self.search.rule:
            raise ValueError("an optimizer has tune_rule: true but search.rule names no setting")
        for i, o in enumerate(self.optimizers):
            if o.polish is None:
                continue
            earlier = {p.label: p for p in self.optimizers[:i]}
            if o.polish not in earlier or earlier[o.polish].polish is not None:
                raise ValueError(f"optimizer {o.label}: polish: {o.polish!r} must name an earlier optimizer that is "
                                 f"not itself a polish; earlier: {', '.join(earlier) or 'none'}")
            if o.tune_rule or o.mixed or o.variants:
                raise ValueError(f"optimizer {o.label}: a polish searches the gains under its source's rule: no "
                                 f"tune_rule, mixed or variants")
        known = [v.name for v in self.search.variants]
        for o in self.optimizers:
            bad = [v for v in (o.variants or []) if v not in known]
            if bad:
                raise ValueError(f"optimizer {o.label}: unknown variant(s) {', '.join(bad)}; "
                                 f"search.variants has: {', '.join(known) or 'none'}")
            if o.method == "casadi" and unsmoothable(self.objective):
                raise ValueError(f"optimizer {o.label}: the gradient method cannot smooth the objective's "
                                 f"{', '.join(unsmoothable(self.objective))}; it smooths "
                                 f"{', '.join(SMOOTH_METRICS)}")
            if o.mixed:
                mine = [v for v in self.search.variants if o.variants is None or v.name in o.variants]
                if not o.tune_rule or not METHODS[o.method].mixed:
                    takes = ", ".join(m.name for m in METHODS.values() if m.mixed)
                    raise ValueError(f"optimizer {o.label}: mixed: true needs method: {takes} and tune_rule: true")
                cats = mixed_categories(mine)
                other = [{k: x for k, x in v.fixed().items() if k not in CATEGORIES} for v in mine]
                if not cats or any(d != other[0] for d in other):
                    raise ValueError(f"optimizer {o.label}: mixed: true needs variants that differ only in "
                                     f"categorical settings ({', '.join(CATEGORIES)}), got: "
                                     f"{', '.join(v.name for v in mine) or 'none'}")
        return self

    def plant(self, profile: str | None = None) -> PlantConfig:
        """The profile (the study's, or ``profile``) with the study's changes (raises ``ValueError``, or
        InputError for the profile)."""
        return replace(load_profile(profile or self.config.profile), **self.config.plant)

    def lidar(self) -> LidarConfig:
        """The profile's LiDAR with the study's changes (raises ``ValueError``, or InputError for the profile)."""
        return replace(load_lidar(self.config.profile), **self.config.lidar)

    def sim_config(self, plant: PlantConfig | None = None, rule: dict | None = None) -> SimConfig:
        """The simulator's configuration of the study: its robot, LiDAR and controller (with a result's ``rule``), on
        ``plant`` (default: the study's)."""
        c = self.config
        return SimConfig(robot=c.robot, lidar=self.lidar(), controller=with_rule(c.controller, rule),
                         plant=self.plant() if plant is None else plant)


@dataclass
class Study:
    """A validated study, ready to run."""

    spec: StudySpec
    path: Path
    text: str

    @property
    def name(self) -> str:
        """The study's name (its results folder's)."""
        return self.spec.name

    @property
    def optimizers(self):
        """The study's optimizer entries."""
        return self.spec.optimizers

    @property
    def file_hash(self) -> str:
        """sha256 of the study file's text, as the results' provenance names it."""
        return hashlib.sha256(self.text.encode()).hexdigest()

    def space(self, tune_rule: bool, fixed: dict | None = None, mixed: bool = False,
              variants: list | None = None) -> SearchSpace:
        """Gains, and with ``tune_rule`` the searched rule settings less those a variant fixes (with
        ``mixed``, the categorical settings the variants differ in as coordinates too)."""
        b = dict(self.spec.search.bounds)
        if tune_rule:
            b.update({k: v for k, v in self.spec.search.rule.items() if k not in (fixed or {})})
        cats = mixed_categories([v for v in self.spec.search.variants
                                 if variants is None or v.name in variants]) if mixed else {}
        dm = self.spec.search.discrete_margin
        disc = None if dm is None else (1.0 / self.spec.config.controller.control_rate, dm)
        return SearchSpace(b, self.spec.search.root_margin, categorical=cats, discrete=disc)

    def variants(self, opt: OptimizerSpec) -> list:
        """``(name, fixed settings)`` of the rule variants an optimizer runs under (one for a ``mixed`` optimizer:
        its runs search the categorical settings, and fix what all its variants fix alike)."""
        if not opt.tune_rule or not self.spec.search.variants:
            return [("", {})]
        if opt.mixed:  # one run over the categorical settings; what every variant fixes alike stays fixed
            mine = [v for v in self.spec.search.variants if opt.variants is None or v.name in opt.variants]
            common = {k: x for k, x in mine[0].fixed().items() if k not in CATEGORIES}
            return [("", common)]
        return [(v.name, v.fixed()) for v in self.spec.search.variants
                if opt.variants is None or v.name in opt.variants]

    def sweep_points(self, sw: SweepSpec) -> np.ndarray:
        """The gain rows of a sweep: a grid, random or Latin-hypercube points over its ranges, the other gains at
        the baseline's."""
        base = self.baseline_gains().as_array()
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
            U = np.random.default_rng(self.spec.seed).uniform(lo, hi, size=(sw.n, d))
        else:  # (scipy.stats is imported here: about 0.4 s that a study without such a sweep does not pay)
            from scipy.stats import qmc

            U = qmc.scale(qmc.LatinHypercube(d=d, seed=self.spec.seed).random(sw.n), lo, hi)
        V = np.exp(U) if sw.log else U
        X = np.tile(base, (len(V), 1))
        for j, n in enumerate(names):
            X[:, GAIN_NAMES.index(n)] = V[:, j]
        return X

    def baseline_gains(self) -> Gains:
        """The gains the study compares against: the paper's, or its ``baseline``."""
        b = self.spec.baseline
        return paper_gains() if b == "paper" else Gains(*b)

    def start_gains(self) -> np.ndarray:
        """Where the searches start: the paper's gains, its hand-tuning start point, or the study's ``start``."""
        s = self.spec.start
        if s == "paper":
            return paper_gains().as_array()
        if s in ("paper_start", "free_paths"):  # (free_paths: where its first stage starts)
            return paper_start_point().as_array()
        return np.array(s, dtype=float)

    def part_plant(self, part) -> PlantConfig:
        """The plant a part runs on: its profile's (with the study's changes) or the study's.  A profile whose
        scans roll where the study's are snapshots (or the other way round) takes the study's scan model: one
        batch simulates one scan model, and a part on such a profile is obstacle-free (``load_study`` refuses
        it otherwise), where the LiDAR sees nothing; rolling scans need 4 physics steps per rotation, so a
        coarser physics grid is refined to the first whole multiple of the control rate that has them (the
        same motion: between control instants the commands and the arcs they drive are the same)."""
        plant, rolling = self.spec.plant(part.profile), self.spec.plant().scan_rolling
        if plant.scan_rolling == rolling:
            return plant
        plant = replace(plant, scan_rolling=rolling)
        rate = self.spec.config.controller.control_rate
        f = plant.physics_hz(rate)
        if rolling and f < 4 * plant.scan_rate:
            plant = replace(plant, physics_rate=rate * math.ceil(4 * plant.scan_rate / rate - 1e-9))
        return plant

    @cached_property
    def sets(self) -> dict:
        """``set name -> [(part label, [Case, ...]), ...]`` for train, validation and test (drawn once,
        here): each part a family drawn from its seed, or fixed scenarios."""
        spec = self.spec

        def cases(part):
            on = Path(part.profile).stem if part.profile else ""
            if isinstance(part, ScenarioPart):
                return fixed_cases(part.scenarios, self.part_plant(part), part.draws, on)
            cs = draw_cases(spec.families[part.family], part.n, part.seed, self.part_plant(part),
                            name=part.family + (f" on {on}" if on else ""))
            return [replace(c, setup=on) for c in cs]

        return {name: [(part.label, cases(part)) for part in getattr(spec.sets, name)] for name in SET_NAMES}


def _fail(path, node, loc, msg):
    line = yaml_line(node, loc)
    where = f"{path}:{line}" if line else str(path)
    dotted = ".".join(str(p) for p in loc)
    raise InputError(f"{where}: {dotted}: {msg}")


def load_study(path, on_valid=None) -> Study:
    """Read and validate a study file; raises :class:`InputError` naming the field and line.

    ``on_valid(spec)``, if given, is called once the file's settings are valid, before the sets are drawn
    (the runner starts its workers there, so that they start while this process draws)."""
    path = Path(path)
    text = read_text(path)
    node, data = load_yaml(path, text)
    if not isinstance(data, dict):
        raise InputError(f"{path}: a study must be a mapping of fields")
    try:
        spec = StudySpec.model_validate(data)
    except ValidationError as exc:
        raise InputError(format_validation_error(exc, str(path), node)) from None
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None
    at = _Where(path, node, legacy="scenarios" in data and "sets" not in data)
    _check_plant(spec, at)
    _check_sets(spec, at)
    if on_valid is not None:
        on_valid(spec)
    study = Study(spec=spec, path=path, text=text)
    try:
        study.sets  # draws every member: a layout that cannot be placed is an input error
    except (InputError, ValueError) as exc:
        at.fail(["families"], str(exc))
    _check_limits(study, at)
    _check_search(study, at)
    return study


@dataclass(frozen=True)
class _Where:
    """Where a study's field is, for its error message (the file, its YAML nodes, the old ``scenarios`` form)."""

    path: Path
    node: Any
    legacy: bool

    def fail(self, loc, msg):
        _fail(self.path, self.node, loc, msg)

    def part(self, set_name, i, *rest):
        return ["scenarios", set_name, *rest] if self.legacy else ["sets", set_name, i, *rest]


def _check_plant(spec: StudySpec, at: _Where) -> None:
    """The profile, the plant and the simulator's settings; the families' base scenarios (resolved)."""
    spec.config.profile = resolve_beside(at.path, spec.config.profile)
    try:
        load_profile(spec.config.profile)
    except InputError as exc:
        at.fail(["config", "profile"], str(exc))
    try:
        spec.plant()
    except (ValueError, TypeError) as exc:
        at.fail(["config", "plant"], str(exc))
    try:
        spec.lidar()
    except (ValueError, TypeError) as exc:
        at.fail(["config", "lidar"], str(exc))
    try:
        spec.sim_config()
    except ValueError as exc:
        at.fail(["config"], str(exc))
    for fname, fam in list(spec.families.items()):
        base = resolve_beside(at.path, fam.base)
        try:
            load_scenario(base)
        except InputError as exc:
            at.fail(["families", fname, "base"], str(exc))
        spec.families[fname] = fam.model_copy(update={"base": base})


def _check_sets(spec: StudySpec, at: _Where) -> None:
    """Every part's family exists, no family seed serves two sets, every scenario loads (paths resolved)."""
    seen = {}
    for set_name in SET_NAMES:
        for i, part in enumerate(getattr(spec.sets, set_name)):
            if part.profile is not None:
                part.profile = resolve_beside(at.path, part.profile)
                try:
                    spec.plant(part.profile)
                except InputError as exc:
                    at.fail(at.part(set_name, i, "profile"), str(exc))
                except (ValueError, TypeError) as exc:
                    at.fail(at.part(set_name, i, "profile"), f"with the study's config.plant: {exc}")
                rolls = spec.plant(part.profile).scan_rolling
                if rolls != spec.plant().scan_rolling and (isinstance(part, FamilyPart) or any(
                        load_scenario(resolve_beside(at.path, n)).obstacle_list() for n in part.scenarios)):
                    scans = {True: "rolling", False: "snapshot"}
                    at.fail(at.part(set_name, i, "profile"),
                            f"{Path(part.profile).stem} has {scans[rolls]} scans and the study's profile "
                            f"{scans[not rolls]} ones: one batch simulates one scan model, so a part on it may "
                            f"only hold obstacle-free scenarios (run its layouts in a study on that profile)")
            if isinstance(part, FamilyPart):
                if part.family not in spec.families:
                    at.fail(at.part(set_name, i, "family"), f"unknown family {part.family!r}; the study's "
                            f"families: {', '.join(spec.families) or 'none'}")
                key = (part.family, part.seed)
                if key in seen and seen[key] != set_name:
                    at.fail(at.part(set_name, i, "seed"),
                            f"seed {part.seed} of family {part.family} is also used by the {seen[key]} set: "
                            f"the sets must be disjoint (give each its own seed)")
                seen[key] = set_name
                continue
            for j, name in enumerate(part.scenarios):
                ref = resolve_beside(at.path, name)
                try:
                    load_scenario(ref)
                except InputError as exc:
                    at.fail(at.part(set_name, i, "scenarios", j) if not at.legacy else ["scenarios", set_name, j],
                            str(exc))
                part.scenarios[j] = ref


def _check_limits(study: Study, at: _Where) -> None:
    """Resource limits: the memory of a sweep's batch (a chunk per worker), the length of one rollout."""
    spec = study.spec
    n_train = sum(len(cs) for _, cs in study.sets["train"])
    for i, sw in enumerate(spec.sweeps):
        rows = math.ceil(sw.n_points / max(1, min(sw.n_points, 2 * spec.n_jobs)))
        need = rows * n_train * STATE_BYTES
        if need > MAX_BATCH_BYTES:
            at.fail(["sweeps", i, "n"], f"{sw.n_points:,} points over {n_train} training case(s) need about "
                    f"{need / 2**30:.1f} GiB at once (limit {MAX_BATCH_BYTES / 2**30:.0f} GiB): lower n")
    rate = spec.config.controller.control_rate
    cfg = spec.sim_config()
    plants = {"the study's plant": spec.plant()}
    if plants["the study's plant"] != load_profile("ideal"):
        plants["the ideal plant (where the baseline is scored too)"] = load_profile("ideal")
    for s in SET_NAMES:
        for _, cs in study.sets[s]:
            for c in cs:
                plants.setdefault(f"the plant of {c.scenario.name}", c.plant)
    seen = set()
    for what, pl in plants.items():
        if pl in seen:
            continue
        seen.add(pl)
        try:
            check_timing(cfg.controller, pl, cfg.lidar)
        except ValueError as exc:
            at.fail(["config", "controller", "control_rate"], f"on {what}: {exc}")
    for s in SET_NAMES:
        for _, cs in study.sets[s]:
            for c in cs:
                n = c.scenario.duration * c.plant.physics_hz(rate)
                if n > MAX_STEPS:
                    at.fail(["config", "controller", "control_rate"],
                            f"a rollout of {c.scenario.name} would take {n:,.0f} physics steps (limit "
                            f"{MAX_STEPS:,}): lower the control or physics rate, or the duration")


def _check_rule_value(spec: StudySpec, at: _Where, k: str, v: float) -> None:
    """A searched rule setting at one end of its bounds is a valid setting of the study's controller, within
    its limits (``u_avoid`` <= ``u_max``, ``w_avoid`` <= ``w_max``) and the LiDAR's range (``r_o``, ``release``)."""
    cs, lid = spec.config.controller, spec.lidar()
    limits = {"u_avoid": (cs.u_max, "controller.u_max"), "w_avoid": (cs.w_max, "controller.w_max"),
              "r_o": (lid.range_max, "the LiDAR's range_max"), "release": (lid.range_max, "the LiDAR's range_max")}
    if k in limits and v > limits[k][0]:
        at.fail(["search", "rule", k], f"the bound {v:g} is beyond {limits[k][1]} ({limits[k][0]:g}): the "
                f"rule could not be run as searched")
    rule = {k: v}
    if k == "release":
        rule["r_o"] = min(cs.avoidance.r_o, v)
    elif k == "r_o":
        rule["release"] = max(v, cs.avoidance.release_distance)
    try:
        with_rule(cs, rule)
    except ValueError as exc:
        at.fail(["search", "rule", k], f"the bound {v:g}: {exc}")


def _check_search(study: Study, at: _Where) -> None:
    """Every optimizer's space under every variant, the start gains, the baseline, the back-end."""
    spec = study.spec
    for opt in spec.optimizers:
        for _, fixed in study.variants(opt):
            try:
                study.space(opt.tune_rule, fixed)
                if fixed:
                    with_rule(spec.config.controller, fixed)  # (the settings a variant fixes are valid)
            except ValueError as exc:
                at.fail(["search"], str(exc))
    if spec.start == "free_paths" and not any(not c.scenario.obstacle_list() for _, cs in study.sets["train"]
                                              for c in cs):
        at.fail(["start"], "start free_paths needs an obstacle-free case in the training set")
    x0 = study.start_gains()
    lp, li, ld, k = x0
    if not lp**2 > 4 * ld * li and not spec.repair_start:
        at.fail(["start"], f"start {list(x0)} breaks the root condition lambda_p^2 > 4 lambda_d lambda_i "
                f"({lp**2:g} <= {4 * ld * li:g}) and repair_start is false")
    if min(x0) <= 0:
        at.fail(["start"], "start gains must be > 0 (the search is in log-gains)")
    if spec.baseline != "paper":
        try:
            Gains(*spec.baseline)
        except ValueError as exc:
            at.fail(["baseline"], str(exc))
    if spec.dask_scheduler and spec.backend != "dask":
        at.fail(["dask_scheduler"], f"dask_scheduler is set but backend is {spec.backend!r}: add backend: dask "
                f"(or remove dask_scheduler)")
    for k, (lo, hi) in spec.search.rule.items():
        for v in (lo, hi):
            _check_rule_value(spec, at, k, v)
    if spec.backend == "dask":
        try:
            import distributed  # noqa: F401  (an optional dependency: only its presence is checked)
        except ImportError:
            at.fail(["backend"], "backend 'dask' needs dask.distributed (pip install 'smc-tune[dask]')")
