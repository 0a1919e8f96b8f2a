"""Seeded families of cases: obstacle layouts, start poses and plants drawn around a scenario.

A tuned result counts only when it holds on what it was not tuned on.  A
**family** describes the variations a user expects on the robot; a **set**
(``train``, ``validation``, ``test``) is ``n`` members of a family drawn from
its own seed.  Member ``i`` of seed ``s`` is drawn from
``numpy.random.default_rng([s, i])`` alone, so it is the same in any set size
and on any machine, and two seeds give independent members::

    >>> from smc_tune.model.family import FamilySpec, draw_cases
    >>> from smc_tune.model.plant import load_profile
    >>> fam = FamilySpec.model_validate({"base": "paper_circle",
    ...     "obstacles": {"count": [2, 3], "size": [0.08, 0.12]}})
    >>> cases = draw_cases(fam, 4, seed=1, plant=load_profile("burger"))
    >>> [len(c.scenario.obstacle_list()) >= 2 for c in cases]
    [True, True, True, True]

A **case** is a scenario (its own obstacles and start), the plant it runs on
and the key of its random draws (noise, slip, jitter, dropped scans).  A fixed
scenario is a family of one: its case is the scenario under the profile.
"""

from __future__ import annotations

import dataclasses

import math
from dataclasses import dataclass, replace
from typing import Literal, Union

import numpy as np
from pydantic import ConfigDict, Field, field_validator, model_validator

from ..errors import InputError
from .plant import PlantConfig, check_plant_fields
from .scenario import Scenario, load_scenario, scenario_from_dict, scenario_key
from .strict import StrictModel

__all__ = ["FamilySpec", "ObstacleGenerator", "StartSpread", "Case", "draw_cases", "fixed_cases", "case_columns", "draw_keys",
           "KEY_RANGE"]

KEY_RANGE = 1 << 26
"""Random keys of cases are whole numbers below this (the simulator's exact hash)."""

Range = tuple[float, float]


class _Strict(StrictModel):
    model_config = ConfigDict(frozen=True)


def _ordered(v, what):
    lo, hi = v
    if lo > hi:
        raise ValueError(f"{what + ': ' if what else ''}inverted range [{lo}, {hi}]")
    return v


class ObstacleGenerator(_Strict):
    """Obstacles placed along the reference path.

    Each obstacle is met at a time drawn uniformly in ``window`` (fractions of
    the duration), sits at the reference point of that time moved sideways by
    a uniform ``lateral`` offset (signed, [m]), and keeps ``min_gap`` from
    every other obstacle and ``clear_of_start`` from the member's own start
    pose, as drawn (edge to axle, bounding circles: a conservative test).
    """

    count: tuple[int, int] = (2, 2)
    """inclusive range of the number of obstacles"""
    kind: Literal["box", "circle", "mixed"] = "box"
    """boxes, cylinders, or each drawn at even odds"""
    size: Range = (0.10, 0.10)
    """box side or cylinder diameter [m], uniform"""
    window: Range = (0.15, 0.9)
    """fraction of the duration in which they are met"""
    lateral: Range = (-0.05, 0.05)
    """offset from the path, along its left normal [m]"""
    min_gap: float = Field(0.3, ge=0)
    """smallest edge-to-edge distance between obstacles [m]"""
    clear_of_start: float = Field(0.25, ge=0)
    """smallest distance from the start axle to an obstacle edge [m]"""

    @field_validator("count")
    @classmethod
    def _count(cls, v):
        if v[0] < 0 or v[1] > 16:
            raise ValueError("count must lie in [0, 16]")
        return _ordered(v, "")

    @field_validator("size")
    @classmethod
    def _size(cls, v):
        if v[0] <= 0:
            raise ValueError("sizes must be > 0")
        return _ordered(v, "")

    @field_validator("window")
    @classmethod
    def _window(cls, v):
        if not 0 <= v[0] <= v[1] <= 1:
            raise ValueError("window must satisfy 0 <= lo <= hi <= 1")
        return v

    @field_validator("lateral")
    @classmethod
    def _lateral(cls, v):
        return _ordered(v, "")


class StartSpread(_Strict):
    """Offsets added to the base scenario's start pose, each uniform in its range."""

    x: Range = (0.0, 0.0)
    """[m]"""
    y: Range = (0.0, 0.0)
    """[m]"""
    psi: Range = (0.0, 0.0)
    """[rad]"""

    @model_validator(mode="after")
    def _ranges(self):
        for n in ("x", "y", "psi"):
            _ordered(getattr(self, n), n)
        return self


class Uniform(_Strict):
    uniform: Range
    """[lo, hi]: drawn uniformly"""

    def draw(self, rng):
        lo, hi = _ordered(self.uniform, "uniform")
        return float(rng.uniform(lo, hi))


class Normal(_Strict):
    normal: Range
    """(mean, standard deviation)"""
    clip: Range | None = None
    """drawn values are clipped into this range"""

    def draw(self, rng):
        mu, sd = self.normal
        if sd < 0:
            raise ValueError("normal: the standard deviation must be >= 0")
        v = float(rng.normal(mu, sd))
        return v if self.clip is None else float(np.clip(v, *self.clip))


class Choice(_Strict):
    choice: list[Union[float, str]] = Field(min_length=1)
    """one of these values, each equally likely"""

    def draw(self, rng):
        return self.choice[int(rng.integers(len(self.choice)))]


Variation = Union[Range, Uniform, Normal, Choice]

#: Plant fields that change the compiled kernel's structure and so cannot vary within a batch.
STRUCTURAL = ("scan_rolling",)


class FamilySpec(_Strict):
    """A family of cases around a base scenario (see the module docstring)."""

    base: str
    """scenario name or path"""
    description: str = ""
    """a sentence for the report"""
    obstacles: ObstacleGenerator | None = None
    """None: the base scenario's own obstacles"""
    keep_base_obstacles: bool = False
    """with a generator: keep the base's obstacles too"""
    start: StartSpread = StartSpread()
    """how far each member's start pose is spread about the base scenario's"""
    plant: dict[str, Variation] = {}
    """Plant fields drawn per case: ``[lo, hi]`` (uniform), ``{normal: [mean, sd], clip: [lo, hi]}``,
    or ``{choice: [...]}``; the others keep the profile's value."""

    @field_validator("plant", mode="before")
    @classmethod
    def _plant_forms(cls, v):
        """One message for a variation of no known form (not a dump of every form pydantic tried)."""
        if isinstance(v, dict):
            for k, var in v.items():
                ok = (isinstance(var, (list, tuple)) and len(var) == 2) or (
                    isinstance(var, dict) and len(var) >= 1 and (set(var) <= {"normal", "clip"} and "normal" in var
                                                                 or set(var) in ({"uniform"}, {"choice"})))
                if not ok:
                    raise ValueError(f"{k}: a variation is [lo, hi], {{uniform: [lo, hi]}}, {{normal: [mean, sd], "
                                     f"clip: [lo, hi]}} or {{choice: [a, b, ...]}}; got {var!r}")
        return v

    @field_validator("plant")
    @classmethod
    def _plant_fields(cls, v):
        check_plant_fields(v)
        fixed = [k for k in v if k in STRUCTURAL]
        if fixed:
            raise ValueError(f"{', '.join(fixed)} cannot vary within a family (it changes the kernel)")
        defaults = {f.name: f.default for f in dataclasses.fields(PlantConfig)}
        for k, var in v.items():
            if isinstance(var, tuple):
                _ordered(var, k)
            if isinstance(var, Choice):
                kind = (str if isinstance(defaults[k], str) else bool if isinstance(defaults[k], bool)
                        else float)
                for c in var.choice:
                    if (kind is float) != (isinstance(c, (int, float)) and not isinstance(c, bool)) or \
                            kind is str and not isinstance(c, str) or kind is bool and not isinstance(c, bool):
                        what = {float: "a number", str: "a name", bool: "true or false"}[kind]
                        raise ValueError(f"{k}: choice {c!r} is not {what}")
                    try:
                        PlantConfig().replace(**{k: c})
                    except (ValueError, TypeError) as exc:
                        raise ValueError(f"{k}: choice {c!r}: {exc}") from None
        return v

    @property
    def varies(self) -> bool:
        """Whether members differ at all (else the family is one case)."""
        s = self.start
        return bool(self.obstacles is not None or self.plant
                    or any(lo != hi for lo, hi in (s.x, s.y, s.psi)))

    def base_scenario(self) -> Scenario:
        """The scenario the family's members are drawn around (its ``base`` file or name)."""
        return load_scenario(self.base)


@dataclass(frozen=True)
class Case:
    """One rollout's world: a scenario, the plant it runs on and the key of its random draws."""

    scenario: Scenario
    plant: PlantConfig
    key: int
    family: str = ""
    """name of the family (or the scenario for a fixed one)"""
    index: int = 0
    """member index in its set"""
    setup: str = ""
    """the set-up (plant profile) it runs on, when not the study's"""
    member: bool = False
    """a family's member (False: a fixed scenario, or one of its draws)"""


def case_columns(cases) -> dict:
    """Cases as the simulator takes them: ``{"scenarios": [...], "plants": [...], "keys": [...]}`` (the one place
    a list of cases is unzipped: ``Simulator.of_cases``, ``Objective.from_cases``)."""
    cases = list(cases)
    return {"scenarios": [c.scenario for c in cases], "plants": [c.plant for c in cases],
            "keys": [c.key for c in cases]}


def case_key(seed: int, index: int) -> int:
    """Key of member ``index`` of seed ``seed``: a whole number below :data:`KEY_RANGE`."""
    return int(np.random.SeedSequence([int(seed), int(index), 0x5EED]).generate_state(1)[0] % KEY_RANGE)


def draw_keys(sc: Scenario, n: int) -> list[int]:
    """The keys of ``n`` draws of the random effects on a fixed scenario: draw 0 is
    :func:`~smc_tune.model.scenario.scenario_key` (by content: what ``smc-tune simulate`` meets on it), draw
    ``i`` ``case_key(scenario_key, i)``."""
    key = scenario_key(sc)
    return [key if i == 0 else case_key(key, i) for i in range(n)]


def _radius(kind: str, size: float) -> float:
    """Bounding-circle radius of an obstacle."""
    return size / math.sqrt(2.0) if kind == "box" else size / 2.0


def _layout(gen: ObstacleGenerator, sc: Scenario, rng, fixed, start) -> list[dict]:
    """Obstacle specs (scenario-file mappings) of one member whose drawn start axle is at ``start`` (x, y)."""
    n = int(rng.integers(gen.count[0], gen.count[1] + 1))
    placed = [(np.array(o.center, dtype=float), (math.hypot(*o.size) / 2 if o.kind == "box" else o.radius))
              for o in fixed]
    start = np.asarray(start, dtype=float)
    out = []
    for _ in range(n):
        for _try in range(500):
            kind = gen.kind if gen.kind != "mixed" else ("box" if rng.uniform() < 0.5 else "circle")
            size = float(rng.uniform(*gen.size))
            t = float(rng.uniform(*gen.window)) * sc.duration
            yaw = float(rng.uniform(0.0, math.pi / 2))
            lat = float(rng.uniform(*gen.lateral))
            hd, vd = sc.reference_at(t)
            speed = math.hypot(vd[0], vd[1])
            nrm = np.array([-vd[1], vd[0]]) / speed if speed > 1e-12 else np.array([0.0, 1.0])
            c = hd + lat * nrm
            r = _radius(kind, size)
            if np.hypot(*(c - start)) - r < gen.clear_of_start:
                continue
            if any(np.hypot(*(c - q)) - r - rq < gen.min_gap for q, rq in placed):
                continue
            placed.append((c, r))
            if kind == "box":
                out.append({"kind": "box", "center": [float(c[0]), float(c[1])], "size": [size, size], "yaw": yaw})
            else:
                out.append({"kind": "circle", "center": [float(c[0]), float(c[1])], "radius": size / 2})
            break
        else:
            raise InputError(f"family around {sc.name}: could not place {n} obstacles {gen.min_gap} m apart "
                             f"and {gen.clear_of_start} m clear of the start (loosen min_gap, window or count)")
    return out


def draw_member(fam: FamilySpec, seed: int, index: int, plant: PlantConfig, name: str = "",
                base: Scenario | None = None) -> Case:
    """Member ``index`` of the family under seed ``seed`` (independent of the set size).

    ``base``: the family's base scenario, when the caller has it loaded already."""
    base = base if base is not None else fam.base_scenario()
    label = name or base.name
    ss = np.random.SeedSequence([int(seed), int(index)])
    r_obs, r_start, r_plant = (np.random.default_rng(s) for s in ss.spawn(3))
    data = base.model_dump(mode="json")
    data["name"] = f"{label}[{seed}:{index}]"
    st = fam.start  # (drawn first, from its own stream: the obstacles keep clear of the start the member has)
    data["start"] = {"x": base.start.x + float(r_start.uniform(*st.x)),
                     "y": base.start.y + float(r_start.uniform(*st.y)),
                     "psi": base.start.psi + float(r_start.uniform(*st.psi))}
    if fam.obstacles is not None:
        fixed = base.obstacle_list() if fam.keep_base_obstacles else []
        data["obstacles"] = ((data["obstacles"] if fam.keep_base_obstacles else [])
                             + _layout(fam.obstacles, base, r_obs, fixed, (data["start"]["x"], data["start"]["y"])))
        if not fam.keep_base_obstacles:
            data["random_obstacles"] = None
    sc = scenario_from_dict(data, source=f"family {label}")
    changes = {}
    for k in sorted(fam.plant):  # sorted: the draws do not depend on the order in the file
        var = fam.plant[k]
        changes[k] = float(r_plant.uniform(*var)) if isinstance(var, tuple) else var.draw(r_plant)
    try:
        pl = replace(plant, **changes)
    except (ValueError, TypeError) as exc:
        raise InputError(f"family {label}: member {index} of seed {seed}: plant {exc}") from None
    return Case(scenario=sc, plant=pl, key=case_key(seed, index), family=label, index=index, member=True)


def draw_cases(fam: FamilySpec, n: int, seed: int, plant: PlantConfig, name: str = "") -> list[Case]:
    """Members ``0 .. n-1`` of the family under ``seed``."""
    if n < 1:
        raise InputError("a set needs at least one member")
    base = fam.base_scenario()  # read once (a YAML file), not once per member
    return [draw_member(fam, seed, i, plant, name, base) for i in range(n)]


def fixed_cases(scenarios, plant: PlantConfig, draws: int = 1, on: str = "") -> list[Case]:
    """Fixed scenarios as families of one, on the profile's plant, ``draws`` cases each.

    Draw ``d`` is keyed ``draw_keys(scenario, draws)[d]`` (:func:`draw_keys`); a draw past the first is named
    ``"name #d"`` (and ``on``, a set-up's name, is added to every name when given), which changes no number."""
    if draws < 1:
        raise InputError("a set needs at least one draw of each scenario")
    out = []
    for i, s in enumerate(scenarios):
        sc = load_scenario(s)
        for d, key in enumerate(draw_keys(sc, draws)):
            name = sc.name + (f" on {on}" if on else "") + (f" #{d}" if d else "")
            copy = sc if name == sc.name else sc.model_copy(update={"name": name})
            out.append(Case(scenario=copy, plant=plant, key=key, family=sc.name, index=i * draws + d, setup=on))
    return out