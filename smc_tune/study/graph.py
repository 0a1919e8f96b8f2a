"""A study as a graph of steps, and the small scheduler that runs it.

A :class:`Step` is a node of the graph: the steps it ``needs`` (by name), the
tasks it makes once they are done (:meth:`Step.tasks`, from their values), and
what it makes of its own tasks' results (:meth:`Step.value`).  :func:`run_graph`
dispatches a step's tasks as soon as every step it needs has its value, so no
lane waits for a phase to end that its next task does not need; which lane
runs a task changes the wall time only, never a number.

Adding a step to a study is adding a record to the list the runner declares
(:func:`smc_tune.study.steps.declare`); the scheduler knows nothing of what a
step computes.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping
from typing import Any

from . import tasks as T

__all__ = ["Step", "run_graph"]


class Step:
    """A node of a study's graph (subclasses are frozen dataclasses with a ``name``).

    ``needs`` are the names of the steps whose values :meth:`tasks` and
    :meth:`value` read; ``phase`` is where the step's task times are filed in
    the summary.
    """

    name: str
    needs: tuple = ()
    phase: str = "search"

    def tasks(self, values: Mapping[str, Any]) -> dict[Hashable, T.Task]:
        """The tasks to run, by key (unique within the step), from the values of the steps it needs."""
        return {}

    def value(self, values: Mapping[str, Any], results: dict) -> Any:
        """What the step hands on, from its tasks' results ``{key: result}`` (in the order :meth:`tasks`
        gave them) and the values of the steps it needs."""
        return results


def run_graph(study, steps: list[Step], quiet: bool, times: list | None = None) -> dict[str, Any]:
    """Run ``steps`` on the study's lanes; ``{step name: value}``.

    ``times``, if given, receives ``(step, task label, start, seconds)`` of each
    task as it ends.  A step whose needs are unknown, or that the graph can never
    reach, is an error before anything runs.
    """
    by_name = {s.name: s for s in steps}
    if len(by_name) != len(steps):
        raise ValueError("two steps share a name")
    for s in steps:
        missing = [n for n in s.needs if n not in by_name]
        if missing:
            raise ValueError(f"step {s.name!r} needs unknown steps {missing}")
    _check_acyclic(by_name)
    values: dict[str, Any] = {}
    made: dict[str, list] = {}  # step name -> its tasks' keys, in the order it made them

    def value_of(name: str, results: dict) -> Any:
        if name not in values:
            step = by_name[name]
            for n in step.needs:
                value_of(n, results)
            values[name] = step.value(values, {k[1]: results[k] for k in made[name]})
        return values[name]

    def maker(step: Step):
        def make(results: dict) -> dict:
            for n in step.needs:
                value_of(n, results)
            ts = step.tasks(values)
            made[step.name] = [(step.name, k) for k in ts]
            return {(step.name, k): t for k, t in ts.items()}
        return make

    after = {s.name: T.After(tuple(s.needs), maker(s)) for s in steps}
    raw: list = []
    results = T.parallel(study, {}, quiet, desc="study", times=raw, after=after)
    for s in steps:
        value_of(s.name, results)
    if times is not None:
        times.extend((key[0], label, start, took) for key, label, start, took in raw)
    return values


def _check_acyclic(by_name: dict) -> None:
    state: dict = {}

    def visit(name, path):
        if state.get(name) == "done":
            return
        if state.get(name) == "open":
            raise ValueError(f"the steps need each other in a circle: {' -> '.join(path + [name])}")
        state[name] = "open"
        for n in by_name[name].needs:
            visit(n, path + [name])
        state[name] = "done"

    for name in by_name:
        visit(name, [])
