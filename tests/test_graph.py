"""The study graph's scheduler: a step's tasks are made from the values of the steps it needs, once those are
in; values flow along the edges; a graph that cannot run is refused before anything runs."""

from __future__ import annotations

import time
from dataclasses import dataclass

import pytest

from smc_tune.study import tasks as T
from smc_tune.study.graph import Step, run_graph
from smc_tune.study.schema import load_study
from smc_tune.study.steps import Run, declare

from test_study import SMALL, _write


def _square(x):
    return x * x


def _slow_square(x, seconds):
    time.sleep(seconds)
    return x * x


@dataclass(frozen=True, eq=False)
class Numbers(Step):
    """Squares of the given numbers; its value is their sum."""

    name: str
    xs: tuple
    needs: tuple = ()
    sleep: float = 0.0

    def tasks(self, values):
        shift = sum(values[n] for n in self.needs)
        return {i: T.Task(f"{self.name}:{i}", _slow_square, (x + shift, self.sleep), 1.0 + self.sleep)
                for i, x in enumerate(self.xs)}

    def value(self, values, results):
        return sum(results[i] for i in range(len(self.xs)))


@dataclass(frozen=True, eq=False)
class Nothing(Step):
    """A step that makes no task: its value comes from its needs alone."""

    name: str
    needs: tuple

    def value(self, values, results):
        assert results == {}
        return [values[n] for n in self.needs]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return load_study(_write(tmp_path_factory.mktemp("graph"), {**SMALL, "n_jobs": 2}))


def test_values_flow_along_the_edges_and_match_a_hand_computation(study):
    steps = [Numbers("a", (1, 2)), Numbers("b", (3,)), Numbers("c", (0, 1), needs=("a", "b")),
             Nothing("d", ("c", "a"))]
    times = []
    values = run_graph(study, steps, quiet=True, times=times)
    a, b = 1 + 4, 9
    c = (0 + a + b) ** 2 + (1 + a + b) ** 2
    assert values == {"a": a, "b": b, "c": c, "d": [c, a]}
    assert sorted(step for step, *_ in times) == ["a", "a", "b", "c", "c"]


def test_a_step_starts_only_after_every_step_it_needs_and_no_sooner_than_needed(study):
    """c needs a slow a; b, which needs nothing, runs beside a on the second lane, not after it."""
    steps = [Numbers("a", (1,), sleep=0.6), Numbers("b", (2,), sleep=0.05), Numbers("c", (3,), needs=("a",))]
    times = []
    run_graph(study, steps, quiet=True, times=times)
    at = {step: (start, start + took) for step, _, start, took in times}
    assert at["c"][0] >= at["a"][1] - 0.01
    assert at["b"][1] <= at["a"][1]


@pytest.mark.parametrize("steps, message", [
    ([Numbers("a", (1,), needs=("zzz",))], "needs unknown steps"),
    ([Numbers("a", (1,), needs=("b",)), Numbers("b", (1,), needs=("a",))], "in a circle: a -> b -> a"),
    ([Numbers("a", (1,)), Numbers("a", (2,))], "share a name"),
])
def test_a_graph_that_cannot_run_is_refused_before_anything_runs(study, steps, message):
    with pytest.raises(ValueError, match=message):
        run_graph(study, steps, quiet=True)


def test_the_declared_study_graph_names_every_need_and_has_no_circle(tmp_path):
    """Every step of a declared study (a start, a polish, sweeps, bounds, sensitivity) needs only declared
    steps, and the choice needs every search and polish."""
    data = {**SMALL, "start": "free_paths",
            "optimizers": [{"method": "cma-es", "budget": 12, "options": {"popsize": 6}},
                           {"name": "polish", "method": "casadi", "polish": "cma-es", "budget": 3,
                            "options": {"starts": 1}}],
            "analysis": {"bound": True, "sensitivity": True}}
    study = load_study(_write(tmp_path, data))
    steps = declare(Run(study, tmp_path, False, True, base={"baseline": None}))
    names = {s.name for s in steps}
    for s in steps:
        assert set(s.needs) <= names, s.name
    choice = next(s for s in steps if s.name == "choice")
    assert {"search cma-es", "polish polish"} <= set(choice.needs)
    assert next(s for s in steps if s.name == "polish polish").needs == ("search cma-es",)
    assert next(s for s in steps if s.name == "search cma-es").needs == ("start",)
