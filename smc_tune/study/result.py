"""A study's result: typed records, written to ``summary.json`` and read back by :func:`load_result`.

Every reader of a results folder (the report, the export, ``check``, ``record``,
``simulate --family``, the command line's summary) goes through
:func:`load_result`, and the runner writes the file from the same records, so a
field is named in one place only.  The file carries :data:`SCHEMA_VERSION`; a
folder written by an older toolkit, a partial or foreign file, or one of the
wrong shape is refused with one message.

>>> from smc_tune.study.result import Gate
>>> Gate(on="validation", passed=False, reason="circle (seed 2): contact in 1/40 cases")
Gate(on='validation', passed=False, reason='circle (seed 2): contact in 1/40 cases')

A flat table of rows x sets x parts (records that ``pandas.DataFrame`` takes as
they are): ``pandas.DataFrame(load_result("results/paper_circle").table())``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..errors import InputError
from ..files import format_validation_error, replaced_whole
from ..model.family import FamilySpec
from ..model.lidar import LidarConfig
from ..model.plant import PlantConfig
from ..model.robot import RobotConfig
from ..runtime.records import GAIN_NAMES, AvoidanceSettings, ControllerSettings, Gains
from ..tuning.analysis import Sensitivity
from ..tuning.objective import CostSpec
from .schema import SearchSpec

__all__ = ["SCHEMA_VERSION", "StudyResult", "Row", "OptimizerRow", "RunRecord", "Candidate", "PartScore", "FrontPoint",
           "PartBrief", "Gate", "Interval", "VsBaseline", "Spread", "PartInfo", "SetInfo", "Reference", "Config",
           "SweepInfo", "TraceFile", "TracesInfo", "OwnTuning", "Bound", "TaskTime", "load_result", "SET_ORDER"]

#: The version of the layout of ``summary.json``; bumped whenever a field is renamed, moved or removed.
SCHEMA_VERSION = 2

#: The sets of a study, in the order they are shown.
SET_ORDER = ("train", "validation", "test")

Number = float | None  # (a non-finite number is written as null: JSON has no NaN)


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True, ser_json_inf_nan="null",
                              use_attribute_docstrings=True)


class Gate(_Record):
    """Whether a row passes a set (every part feasible under the study's constraints), and why not."""

    on: str
    passed: bool
    reason: str


class PartScore(_Record):
    """One row's scores on one part of a set: the study's objective and constraints over the part's cases.

    ``objective`` is the aggregate cost over the collision-free cases (None when
    every case touched); ``collisions`` is ``k/N``; ``cases`` holds each per-case
    metric as a list over ``case_names``.
    """

    objective: Number
    feasible: bool
    reason: str
    collisions: str
    n_cases: float
    n_collided: float
    n_diverged: float
    collision_rate: float
    mean: Number
    cvar: Number
    worst: Number
    clearance_q: Number
    clearance_p5: Number
    tv_w_rate: Number
    chattering_rate: Number
    avoid_per_obstacle: Number
    track_ratio: Number = None
    """the largest cost / the reference's on an obstacle-free case"""
    smooth_ratio: Number = None
    """the largest w variation rate / the reference's on an obstacle-free case"""
    switch_ratio: Number = None
    """the largest w sign-switch rate / the reference's on an obstacle-free case"""
    switch_rate: Number = None
    """w's sign switches per second driven, mean over cases"""
    ise_track: Number = None
    """the ISE where the tracking is settled (outside episodes and settle windows), mean"""
    ise_mean: Number = None
    """the ISE against the reference the controller follows, mean over the free of contact"""
    extra_path: Number = None
    """the detour: path driven beyond the reference's, mean over the obstacle cases [m]"""
    rejoin_time: Number = None
    """the longest time to rejoin within 5 cm after an episode, mean over them [s]"""
    time_lost: Number = None
    """time a waiting reference held, mean [s]"""
    progress_min: Number = None
    """the least share of its path a waiting reference reached"""
    contour_ise: Number = None
    """the contour (cross-track) ISE: the tracked point's squared distance from the path, integrated, mean"""
    detours_per_obstacle: Number = None
    """detours (an avoidance episode until back within 5 cm of the path) per obstacle, mean over the obstacle
    cases"""
    wide_share: Number = None
    """the share of the detours that took the tracked point farther than 0.35 m from the path"""
    looped_share: Number = None
    """the share of the detours with a full turn beyond the path's (a loop)"""
    detour_distance: Number = None
    """the largest distance from the path in any detour [m]"""
    case_names: list[str]
    cases: dict[str, list[Number]]


class Interval(_Record):
    """A difference (or a mean) with its 95 % bootstrap interval, and the cases it is over."""

    value: Number
    ci95: list[float] | None = None
    n: int | None = None


class VsBaseline(_Record):
    """Paired bootstrap intervals of one part against the paper's gains (see ``bootstrap_differences``)."""

    collision_rate: Interval
    ise: Interval
    row_ise: Interval


Scores = dict[str, PartScore]  # part label -> scores


class Row(_Record):
    """A row of the result: gains (and rule) scored on every set.

    ``kind`` is ``baseline`` (the paper's gains), ``combination`` (the paper's
    gains with the tuned rule, or the reverse) or ``optimizer``.
    """

    name: str
    kind: Literal["baseline", "combination", "optimizer"]
    gains: dict[str, float]
    rule: dict[str, Any] = {}
    root_margin: float
    source: str | None = None
    """(the baseline) where its gains come from"""
    profile: str | None = None
    """(a baseline on another plant) that plant's profile"""
    from_: str | None = Field(default=None, alias="from")
    """(a combination) the row whose rule or gains it takes"""
    train: Scores | None = None
    validation: Scores | None = None
    test: Scores | None = None
    gate: Gate | None = None
    vs_baseline: dict[str, dict[str, VsBaseline]] | None = None
    """set -> part -> intervals"""

    def scores(self, set_name: str) -> Scores:
        """The row's part scores on a set (empty where it was not scored there)."""
        return getattr(self, set_name) or {}

    def as_gains(self) -> Gains:
        """The row's gains as the controller takes them."""
        return Gains(**self.gains)

    def gains_array(self):
        """The gains as ``(lambda_p, lambda_i, lambda_d, k)``."""
        return self.as_gains().as_array()


class PartBrief(_Record):
    """A run's scores on one part of the gate's set, in brief."""

    objective: Number
    collisions: str
    clearance_p5: Number
    feasible: bool


class Candidate(_Record):
    """One of a run's last improvements, as the gate saw it."""

    n_eval: int
    fun: Number
    gate: Gate
    train: dict[str, str] | None = None
    """part -> contacts k/N on the gate's set (train or validation)"""
    validation: dict[str, str] | None = None


class RunRecord(_Record):
    """One search (an optimizer under one rule variant and seed) and the candidate its gate chose."""

    name: str
    seed: int
    variant: str
    fun: Number
    """training J of the chosen candidate"""
    feasible: bool
    n_evaluations: int
    wall_time: float
    stop_reason: str
    rule: dict[str, Any]
    gains: dict[str, float]
    final_fun: Number
    """training J where the search ended"""
    final_feasible: bool
    candidate: str
    n_eval: int
    candidates: list[Candidate]
    gate: Gate
    train: dict[str, PartBrief] | None = None
    """(the gate's set)"""
    validation: dict[str, PartBrief] | None = None

    def scores(self, set_name: str) -> dict[str, PartBrief]:
        """The run's brief scores on the gate's set (empty for another set)."""
        return getattr(self, set_name, None) or {}


class FrontPoint(_Record):
    """A validated point of the trade-off (a run's candidate, or the baseline for reference), scored on the
    gate's set.  Free-path numbers are ratios to the baseline's on the same obstacle-free cases."""

    index: int
    """its number in the report's table (``smc-tune export --pick N``)"""
    name: str
    gains: dict[str, float]
    rule: dict[str, Any] = {}
    passed: bool
    """passes the gate's set (only those can be on the front)"""
    on_front: bool
    """no other passing point is at least as good in every objective and better in one"""
    contacts: str
    """k/N over the gate's set"""
    free_track: Number = None
    """the largest ISE / the baseline's on an obstacle-free case (objective, min)"""
    family_ise: Number = None
    """the mean ISE over the obstacle parts, against the reference followed (min)"""
    clearance_p5: Number = None
    """the least 5th-percentile clearance of a part [m] (max)"""
    chattering: Number = None
    """the largest w variation rate / the baseline's on a free case (min)"""
    switch_ratio: Number = None
    """the largest w sign-switch rate / the baseline's on a free case"""
    toggles: Number = None
    """avoidance episodes per obstacle, mean over the obstacle parts"""
    w_rate_obstacles: Number = None
    """w's total variation per second on the obstacle parts [rad/s^2]"""
    extra_path: Number = None
    """the detour: mean extra path on the obstacle parts [m]"""
    rejoin_time: Number = None
    """mean longest time to rejoin within 5 cm [s]"""
    progress_min: Number = None
    """the least progress of a waiting reference"""
    objective: Number = None
    """the gate's objective (the mean of the parts' objectives)"""


class Spread(_Record):
    """Training J at the end of an optimizer's runs (the feasible ones): best, median, worst."""

    n_runs: int
    n_feasible: int
    best: Number = None
    median: Number = None
    worst: Number = None
    spread: Number = None


class OptimizerRow(Row):
    """An optimizer's row: the run its gate chose, with every run beside it."""

    method: str
    seed: int
    n_evaluations: int
    wall_time: float
    stop_reason: str
    history: list[tuple[int, Number, list[float] | None]]
    """(evaluation, best feasible J, its x)"""
    message: str
    replayed: int
    tune_rule: bool
    label: str
    variant: str
    run_name: str
    final_fun: Number
    final_feasible: bool
    n_eval: int
    fun: Number
    feasible: bool
    candidate: str
    candidates: list[Candidate]
    """(of the chosen run)"""
    run: str
    spread: Spread
    runs: list[RunRecord]
    verdict: str


class PartInfo(_Record):
    """One part of a set: a family drawn from a seed, or fixed scenarios."""

    label: str
    n: int
    cases: list[str]
    family: str | None = None
    seed: int | None = None
    scenarios: list[str] | None = None
    draws: int | None = None
    """(fixed scenarios) cases per scenario, each its own draw of the random effects"""
    profile: str | None = None
    """the set-up the part runs on, when not the study's profile"""


class SetInfo(_Record):
    """A set (train, validation or test) as its parts."""

    parts: list[PartInfo]


class Reference(_Record):
    """The reference of the first training case, as the export writes it."""

    scenario: str
    coefficients: list[list[float]]
    start: list[float]
    path: dict[str, Any] | None = None
    """a path reference's spline and timing (``PathSpline.params``)"""


class Config(_Record):
    """The study's robot, LiDAR, plant and controller, as field dictionaries."""

    profile: str
    plant: dict[str, Any]
    robot: dict[str, Any]
    lidar: dict[str, Any]
    controller: dict[str, Any]

    def plant_config(self) -> PlantConfig:
        """The study's plant."""
        return PlantConfig(**self.plant)

    def robot_config(self) -> RobotConfig:
        """The study's robot geometry."""
        return RobotConfig(**self.robot)

    def lidar_config(self) -> LidarConfig:
        """The study's LiDAR geometry."""
        return LidarConfig(**self.lidar)

    def controller_settings(self) -> ControllerSettings:
        """The study's controller settings (before a result's rule is applied: ``with_rule``)."""
        cfg = dict(self.controller)
        return ControllerSettings(**{**cfg, "avoidance": AvoidanceSettings(**cfg["avoidance"])})


class SweepInfo(_Record):
    """A sweep's CSV file (relative to the folder), its gains, points and kind, and the rule it ran under."""

    file: str
    params: list[str]
    points: int
    kind: str
    log: bool
    rule: dict[str, Any]
    rule_of: str


class TraceFile(_Record):
    """One traced run: a row on a case of a set's part, and its CSV file."""

    row: str
    case: str
    set: str
    part: str
    file: str


class TracesInfo(_Record):
    """The traces' folder, their columns, and every traced run."""

    dir: str
    columns: list[str]
    files: list[TraceFile]


class OwnTuning(_Record):
    """The law tuned on obstacle-free cases themselves (CMA-ES on its gains): the headroom of the bound, or the
    searches' ``free_paths`` start."""

    gains: list[float] | None
    fun: Number
    stop_reason: str


class Bound(_Record):
    """The optimal-control ISE bound of an obstacle-free scenario and the laws' ISE there."""

    ise: float
    status: str
    laws: dict[str, float]
    best_law: str
    ratio: Number
    limits: dict[str, float]
    own_tuning: OwnTuning | None = None


class DrawsVerdict(_Record):
    """The exported controller against the paper's gains over paired draws of one obstacle-free case
    (:func:`smc_tune.study.draws.paired_draws`)."""

    set: str
    part: str
    scenario: str
    profile: str
    seed: int
    draws: int
    contacts: int
    paper_contacts: int
    scored: int
    """draws where neither touched anything"""
    wins: int
    """scored draws with a lower ISE than the paper's gains'"""
    mean_ratio: Number
    """mean ISE over the scored draws, over the paper's gains' there"""
    ratio_ci95: list[float] | None
    """its 95 % paired-bootstrap interval"""
    ise: list[Number]
    paper_ise: list[Number]


class TaskTime(_Record):
    """One task of a phase: its label, its start (seconds after the study's) and how long it took."""

    task: str
    start: float
    seconds: float


class StudyResult(_Record):
    """Everything a study found: its rows on every set, the runs, the choice, the analyses, the timings."""

    schema_version: int
    study: str
    description: str
    file: str
    file_sha256: str
    toolkit_version: str
    date: str
    seed: int
    n_jobs: int
    backend: str
    wall_time: float
    search_time: float
    phase_times: dict[str, float]
    task_times: dict[str, list[TaskTime]]
    sets: dict[str, SetInfo]
    gate_set: str
    families: dict[str, FamilySpec]
    reference: Reference
    objective: CostSpec
    search: SearchSpec
    config: Config
    baseline: Row
    baseline_ideal: Row | None = None
    combinations: list[Row] = []
    optimizers: list[OptimizerRow]
    sweeps: dict[str, SweepInfo] = {}
    best: str | None = None
    comparison: dict[str, str]
    traces: TracesInfo | None = None
    bounds: dict[str, Bound] | None = None
    sensitivity: Sensitivity | None = None
    draws: list[DrawsVerdict] = []
    """the export against the paper's gains over paired draws of each obstacle-free validation and test case"""
    start: OwnTuning | None = None
    """(``start: free_paths``) the gains tuned on the free paths, where searches began"""
    front: list[FrontPoint] = []
    """every validated candidate and the baseline, with the Pareto front marked"""
    wall_time_total: float

    def rows(self) -> list[Row]:
        """Every row in the order shown: the baseline(s), the combinations, the optimizers."""
        return [self.baseline, *([self.baseline_ideal] if self.baseline_ideal else []), *self.combinations,
                *self.optimizers]

    def row(self, name: str) -> Row:
        """The row named ``name`` (an optimizer or a combination); InputError naming the rows there are."""
        for r in [*self.optimizers, *self.combinations]:
            if r.name == name:
                return r
        names = ", ".join(r.name for r in [*self.optimizers, *self.combinations])
        raise InputError(f"no result {name!r} in the summary; there are: {names}")

    @property
    def best_row(self) -> Row | None:
        """The row chosen on the gate's set and exported (None when none passes)."""
        return self.row(self.best) if self.best else None

    def parts(self, set_name: str) -> list[PartInfo]:
        """The parts of a set (empty for a set the study does not have)."""
        s = self.sets.get(set_name)
        return list(s.parts) if s else []

    def table(self) -> list[dict]:
        """One flat record per row x set x part: names, gains, contacts and the part's statistics.

        Records of plain numbers and strings, as ``pandas.DataFrame(result.table())`` takes them.
        """
        out = []
        for r in self.rows():
            for s in SET_ORDER:
                for label, p in r.scores(s).items():
                    rec = {"row": r.name, "kind": r.kind, "set": s, "part": label,
                           **{g: r.gains[g] for g in GAIN_NAMES}, "passed_gate": bool(r.gate and r.gate.passed)}
                    rec.update(p.model_dump(exclude={"case_names", "cases"}))
                    out.append(rec)
        return out

    def write(self, folder) -> Path:
        """Write ``summary.json`` into ``folder`` whole (a temporary file renamed into place)."""
        path = Path(folder) / "summary.json"
        with replaced_whole(path) as tmp:
            tmp.write_text(self.model_dump_json(indent=1, by_alias=True))  # (NaN and inf written as null)
        return path


def load_result(folder) -> StudyResult:
    """The result of a study from its results folder; one :class:`InputError` for a folder with none, a
    partial or foreign file, a file of an older schema, or a file of the wrong shape."""
    folder = Path(folder)
    path = folder / "summary.json"
    if not folder.is_dir():
        raise InputError(f"{folder}: no such results folder (run the study first)")
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"{folder}: no summary.json (run the study first)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        raise InputError(f"{path}: not a valid summary (a partial or damaged file: run the study again)") from None
    if not isinstance(data, dict) or "study" not in data:
        raise InputError(f"{path}: not an smc_tune study summary")
    version = data.get("schema_version", 1)
    if version != SCHEMA_VERSION:
        age = "an older" if isinstance(version, int) and version < SCHEMA_VERSION else "another"
        raise InputError(f"{path}: written by {age} smc_tune (result schema {version}; this one reads "
                         f"{SCHEMA_VERSION}): run the study again")
    try:
        return StudyResult.model_validate(data)
    except ValidationError as exc:
        raise InputError(format_validation_error(exc, str(path))) from None


def finite_or_none(v):
    """A number for the records: a non-finite one as None (JSON has no NaN)."""
    return v if v is None or math.isfinite(v) else None
