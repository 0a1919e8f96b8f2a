"""Scenarios as data: a reference, a start pose, obstacles and a duration.

Scenarios are YAML files.  Those shipped with the package (``smc_tune/model/scenarios``)
load by name, any other by path::

    >>> from smc_tune.model.scenario import load_scenario
    >>> sc = load_scenario("paper_circle")
    >>> sc.duration, len(sc.obstacle_list())
    (90.0, 2)

Every reference is turned into one generic form per axis,
``p0 + v t + A cos(w t + f)``, so that one compiled
simulator kernel serves every scenario.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ..errors import InputError
from ..files import format_validation_error, load_yaml, shipped_or_path
from ..runtime.burger import PATH_U_LIMIT, PATH_W_LIMIT, U_MAX, W_MAX
from .geometry import Box, Circle
from .strict import STRICT, bool_message, bool_where_number

__all__ = ["Scenario", "load_scenario", "resolve_beside", "list_scenarios", "scenario_key", "SCENARIO_DIR"]

SCENARIO_DIR = resources.files("smc_tune.model") / "scenarios"

Vec2 = tuple[float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(**STRICT, frozen=True)

    @model_validator(mode="before")
    @classmethod
    def _no_bool_for_numbers(cls, data):
        """A boolean where a number belongs is refused (:mod:`smc_tune.model.strict`; a model check, as the
        references' and obstacles' ``kind`` discriminates them and takes no field validator)."""
        if isinstance(data, dict):
            for name, f in cls.model_fields.items():
                if name in data:
                    where = bool_where_number(f.annotation, data[name])
                    if where is not None:
                        raise ValueError(bool_message(where, data[name], name))
        return data


class Pose(_Strict):
    """Axle-centre pose."""

    x: float = 0.0
    """[m]"""
    y: float = 0.0
    """[m]"""
    psi: float = 0.0
    """heading [rad]"""


class CircleRef(_Strict):
    """``h_d = center + radius (cos(omega t + phase), sin(omega t + phase))``."""

    kind: Literal["circle"]
    """a circle of ``radius`` about ``center``"""
    center: Vec2 = (0.0, 0.0)
    """[m]"""
    radius: float = Field(gt=0)
    """[m]"""
    omega: float = Field(0.1)
    """angular rate, signed [rad/s]"""
    phase: float = 0.0
    """[rad]"""

    def coefficients(self):
        cx, cy = self.center
        R, w, f = self.radius, self.omega, self.phase
        return ([cx, 0.0, R, w, f], [cy, 0.0, R, w, f - math.pi / 2])


class FigureEightRef(_Strict):
    """``h_d = center + (ax sin(omega t), ay sin(2 omega t))`` (a lemniscate of Gerono)."""

    kind: Literal["figure_eight"]
    """a figure-eight (a lemniscate of Gerono)"""
    center: Vec2 = (0.0, 0.0)
    """[m]"""
    ax: float = Field(gt=0)
    """half-width along x [m]"""
    ay: float = Field(gt=0)
    """half-height along y [m]"""
    omega: float = Field(0.05, gt=0)
    """[rad/s]"""

    def coefficients(self):
        cx, cy = self.center
        w = self.omega
        return ([cx, 0.0, self.ax, w, -math.pi / 2], [cy, 0.0, self.ay, 2 * w, -math.pi / 2])


class LineRef(_Strict):
    """``h_d = start + velocity t``."""

    kind: Literal["line"]
    """a straight line at constant velocity"""
    start: Vec2 = (0.0, 0.0)
    """[m]"""
    velocity: Vec2
    """[m/s]"""

    def coefficients(self):
        return ([self.start[0], self.velocity[0], 0, 0, 0], [self.start[1], self.velocity[1], 0, 0, 0])


class PointRef(_Strict):
    """Position regulation: ``h_d = position``."""

    kind: Literal["point"]
    """a fixed point to regulate to"""
    position: Vec2
    """[m]"""

    def coefficients(self):
        return ([self.position[0], 0, 0, 0, 0], [self.position[1], 0, 0, 0, 0])


class PathRef(_Strict):
    """The user's own path: a cubic spline through waypoints (given here, in a CSV file of ``x,y`` lines, or as
    the first ``nav_msgs/Path`` on ``topic`` of a rosbag2 folder), driven at ``speed`` and slowed where its
    curvature would ask more than ``u_limit``/``w_limit`` (:mod:`smc_tune.runtime.pathref`).  A file or bag path is
    relative to the scenario file."""

    kind: Literal["path"]
    """a path through waypoints (a list, a CSV file or a nav_msgs/Path in a bag), fitted by a spline"""
    waypoints: list[Vec2] | None = Field(None, min_length=2)
    """[m]"""
    file: str | None = None
    """a CSV file of x,y lines [m] (a header line is skipped)"""
    bag: str | None = None
    """a rosbag2 folder holding a nav_msgs/Path"""
    topic: str = "/plan"
    """the bag's topic"""
    speed: float = Field(0.05, gt=0, le=U_MAX)
    """along the path where no limit binds [m/s]"""
    closed: bool = False
    """a lap (periodic spline) or a path that ends at its last point"""
    u_limit: float = Field(PATH_U_LIMIT, gt=0, le=U_MAX)
    """the robot's speed the timing law keeps within [m/s]"""
    w_limit: float = Field(PATH_W_LIMIT, gt=0, le=W_MAX)
    """its turn rate the timing law keeps within [rad/s]"""

    @model_validator(mode="after")
    def _one_source(self):
        given = [n for n in ("waypoints", "file", "bag") if getattr(self, n) is not None]
        if len(given) != 1:
            raise ValueError(f"a path takes its points from one of waypoints, file or bag; got "
                             f"{', '.join(given) or 'none'}")
        return self

    def points(self) -> np.ndarray:
        """The waypoints (N x 2)."""
        from ..runtime.pathref import MAX_SEGMENTS, read_points

        P = np.asarray(self.waypoints, dtype=float) if self.waypoints is not None else \
            read_points(self.file, None) if self.file is not None else read_points(self.bag, self.topic)
        if len(P) < 2 or len(P) > MAX_SEGMENTS:
            raise ValueError(f"a path needs 2 to {MAX_SEGMENTS} waypoints, got {len(P)}")
        if not np.isfinite(P).all() or np.abs(P).max() > 1e4:
            raise ValueError("path waypoints must be finite numbers within 10 km")
        return P

    def spline(self):
        """The path's :class:`~smc_tune.runtime.pathref.PathSpline` (one per distinct path in a process: a
        family's members share their base's, and its timing table)."""
        from ..runtime.pathref import cached_spline

        P = self.points()
        return cached_spline(tuple(map(tuple, P.tolist())), self.speed, self.u_limit, self.w_limit, self.closed)

    def coefficients(self):
        # (the closed form's coefficients are zero: a path's reference is its spline, pathref.evaluate)
        return ([0.0] * 5, [0.0] * 5)


ReferenceSpec = Annotated[Union[CircleRef, FigureEightRef, LineRef, PointRef, PathRef], Field(discriminator="kind")]


class BoxSpec(_Strict):
    kind: Literal["box"]
    """a rectangular box"""
    center: Vec2
    """[m]"""
    size: Vec2 = (0.10, 0.10)
    """[m]"""
    yaw: float = 0.0
    """[rad]"""

    @field_validator("size")
    @classmethod
    def _positive(cls, v):
        if min(v) <= 0:
            raise ValueError("box sides must be > 0")
        return v

    def build(self):
        return Box(self.center, self.size, self.yaw)


class CircleSpec(_Strict):
    kind: Literal["circle"]
    """a round obstacle (a cylinder)"""
    center: Vec2
    """[m]"""
    radius: float = Field(0.05, gt=0)
    """[m]"""

    def build(self):
        return Circle(self.center, self.radius)


ObstacleSpec = Annotated[Union[BoxSpec, CircleSpec], Field(discriminator="kind")]


class RandomObstacles(_Strict):
    """Obstacles dropped on the reference path at random times, from a seed."""

    count: int = Field(ge=1, le=64)
    """how many obstacles"""
    seed: int = 0
    """the seed of their times, offsets and sizes"""
    kind: Literal["box", "circle"] = "box"
    """``box`` or ``circle``"""
    size: float = Field(0.10, gt=0)
    """box side or circle diameter [m]"""
    window: Vec2 = (0.15, 0.9)
    """fraction of the duration in which they are met"""
    lateral_sigma: float = Field(0.03, ge=0)
    """offset from the path [m]"""
    min_spacing: float = Field(0.4, ge=0)
    """between obstacle centres [m]"""


class Scenario(_Strict):
    """One scenario (a row of a scenario set)."""

    # (a file name too: no path separator or control character; a family's members add "[seed:index]")
    name: str = Field(min_length=1, max_length=96, pattern=r"^[^/\\\x00-\x1f]+$")
    """the scenario's name (a family's members add ``[seed:index]``)"""
    description: str = ""
    """a sentence for the listings and the report"""
    duration: float = Field(gt=0, le=3600)
    """[s] (an hour at most)"""
    start: Pose = Pose()
    """the robot's start pose (the axle centre)"""
    reference: ReferenceSpec
    """the reference the tracked point follows: a circle, figure-eight, line, point or path"""
    obstacles: list[ObstacleSpec] = Field([], max_length=64)
    """(the simulator casts every beam on each)"""
    random_obstacles: RandomObstacles | None = None
    """obstacles dropped on the reference path at random times, from a seed"""
    settle_time: float = Field(20.0, ge=0)
    """steady-state metrics start here [s]"""

    @model_validator(mode="after")
    def _check(self):
        n = len(self.obstacles) + (self.random_obstacles.count if self.random_obstacles else 0)
        if n > 64:
            raise ValueError(f"{n} obstacles in one scenario: at most 64")
        if self.settle_time >= self.duration:
            raise ValueError(f"settle_time ({self.settle_time}) must be < duration ({self.duration})")
        if self.random_obstacles is not None:
            lo, hi = self.random_obstacles.window
            if not 0 <= lo < hi <= 1:
                raise ValueError("random_obstacles.window must satisfy 0 <= lo < hi <= 1")
        return self

    # -- reference ---------------------------------------------------------
    @cached_property
    def ref_coefficients(self) -> np.ndarray:
        """(2, 5) coefficients ``p0, v, A, w, f`` of the generic reference form, per axis (zeros for a path)."""
        return np.array(self.reference.coefficients(), dtype=float)

    @cached_property
    def path(self):
        """The :class:`~smc_tune.runtime.pathref.PathSpline` of a path reference (None for a closed form)."""
        return self.reference.spline() if self.reference.kind == "path" else None

    def reference_at(self, t):
        """``h_d(t), h_d_dot(t)``, each of shape (2,) + shape(t)."""
        t = np.asarray(t, dtype=float)
        if self.path is not None:
            h, v = self.path.at_time(t.ravel())
            return h.reshape((2,) + t.shape), v.reshape((2,) + t.shape)
        C = self.ref_coefficients
        hd, vd = [], []
        for p0, v, A, w, f in C:
            hd.append(p0 + v * t + A * np.cos(w * t + f))
            vd.append(v - A * w * np.sin(w * t + f) + 0 * t)
        return np.array(hd), np.array(vd)

    def reference_fn(self):
        """``t -> (h_d, h_d_dot)`` for :class:`smc_tune.runtime.controller.SMCController`."""
        return _ReferenceFn(self)

    # -- obstacles ---------------------------------------------------------
    def obstacle_list(self) -> list:
        """Concrete obstacles (fixed ones, then the seeded random ones)."""
        return self._obstacles

    @cached_property
    def _obstacles(self) -> list:
        out = [o.build() for o in self.obstacles]
        ro = self.random_obstacles
        if ro is None:
            return out
        rng = np.random.default_rng(ro.seed)
        placed = []
        tries = 0
        while len(placed) < ro.count and tries < 1000 * ro.count:
            tries += 1
            t = rng.uniform(ro.window[0], ro.window[1]) * self.duration
            hd, vd = self.reference_at(t)
            n = np.array([-vd[1], vd[0]])
            n = n / (np.linalg.norm(n) or 1.0)
            c = hd + rng.normal(0.0, ro.lateral_sigma) * n
            if any(np.hypot(*(c - q)) < ro.min_spacing for q in placed):
                continue
            if np.hypot(c[0] - self.start.x, c[1] - self.start.y) < 0.35:
                continue  # never on top of the robot's start
            placed.append(c)
            if ro.kind == "box":
                out.append(Box(tuple(c), (ro.size, ro.size), float(rng.uniform(0, math.pi / 2))))
            else:
                out.append(Circle(tuple(c), ro.size / 2))
        if len(placed) < ro.count:
            raise ValueError(f"scenario {self.name}: could not place {ro.count} random obstacles "
                             f"{ro.min_spacing} m apart")
        return out


def scenario_key(sc) -> int:
    """The default key of a scenario's random draws: a stable hash of what it is (below 2**26).

    Its duration, start, reference (a path's points, wherever they were read from), obstacles and settle time;
    never its name, description or the file it came from, so a scenario renamed or moved meets the same draws,
    whatever batch or position it is simulated in.
    """
    data = sc.model_dump(mode="json", exclude={"name", "description"})
    if sc.reference.kind == "path":
        ref = data["reference"]
        ref.update(waypoints=sc.reference.points().tolist(), file=None, bag=None, topic=None)
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return zlib.crc32(text.encode()) % (1 << 26)


class _ReferenceFn:
    """Picklable ``t -> (h_d, h_d_dot)``."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario

    def __call__(self, t):
        hd, vd = self.scenario.reference_at(float(t))
        return tuple(hd), tuple(vd)


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    return sorted(p.name[:-5] for p in SCENARIO_DIR.iterdir() if p.name.endswith(".yaml"))


def resolve_beside(path, name: str) -> str:
    """``name`` as a file beside ``path`` (a study or family file) when it is a relative file path (has a ``/``
    or ends in ``.yaml``); a shipped name or an absolute path as it is.

    >>> resolve_beside("studies/s.yaml", "scenarios/a.yaml"), resolve_beside("studies/s.yaml", "paper_circle")
    ('studies/scenarios/a.yaml', 'paper_circle')
    """
    if not os.path.isabs(name) and ("/" in name or name.endswith((".yaml", ".yml"))):
        return str(Path(path).parent / name)
    return name


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name, or any scenario file by path.

    Raises
    ------
    InputError
        Unknown name, missing file, invalid YAML, or a value the schema
        rejects (the message names the field and its line).
    """
    if isinstance(name_or_path, Scenario):
        return name_or_path
    path = shipped_or_path(name_or_path, SCENARIO_DIR, "scenario", list_scenarios)
    node, data = load_yaml(path)
    if not isinstance(data, dict):
        raise InputError(f"{path}: a scenario must be a mapping of fields")
    return scenario_from_dict(data, source=str(path), node=node)


def scenario_from_dict(data: dict, source: str = "<scenario>", node=None) -> Scenario:
    """Validate a scenario given as a mapping (raises :class:`InputError`)."""
    from pydantic import ValidationError

    ref = data.get("reference") if isinstance(data, dict) else None
    if isinstance(ref, dict) and ref.get("kind") == "path" and source != "<scenario>":
        # (a path's file or bag is relative to the scenario file)
        ref = dict(ref)
        for k in ("file", "bag"):
            if isinstance(ref.get(k), str) and not Path(ref[k]).is_absolute():
                ref[k] = str(Path(source).parent / ref[k])
        data = {**data, "reference": ref}
    try:
        sc = Scenario.model_validate(data)
        sc.obstacle_list()
        sc.path  # (the spline is built here: a bad path is refused at load)
        return sc
    except ValidationError as exc:
        raise InputError(format_validation_error(exc, source, node)) from None
    except ValueError as exc:
        raise InputError(f"{source}: {exc}") from None
