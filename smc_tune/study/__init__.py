"""Studies: one YAML file -> a whole tuning run -> ``results/<name>/``.

A study names seeded **families** of cases and three disjoint **sets** drawn
from them: ``train`` (what the optimizers see, with common random numbers),
``validation`` (what chooses the best result and gates its export) and
``test`` (reported only).  It runs every optimizer under every rule variant
and seed, scores every run on validation, keeps per optimizer the run that
passes with the lowest validation objective, re-scores the shown rows on the
held-out test set with collision counts and bootstrap intervals against the
paper's gains, and writes

* ``summary.json``: every row's gains, rule and per-set, per-part statistics
  (``k/N`` contacts, mean and CVaR ISE, clearance quantiles, smoothness), the
  gate, the seed spread of each optimizer;
* ``journal/<run>.jsonl``: an append-only line per evaluation (``--resume`` replays it);
* ``sweeps/<name>.csv``, ``traces/*.csv``; ``gains.yaml``/``gains.json`` of the
  best result that passes validation; ``report.md``/``report.html``.

Modules: :mod:`.schema` (the file's schema, loading, and its sets as cases),
:mod:`.tasks` (tasks and parallel execution), :mod:`.workers` (the worker processes and their
imports), :mod:`.graph` (a study as a graph of steps, and its scheduler), :mod:`.steps` (the steps a study
is made of), :mod:`.journal`, :mod:`.result` (the typed result and :func:`load_result`),
:mod:`.selection` (gate, selection, intervals, the plain-text summary) and :mod:`.runner` (the run: its
graph, then the files).  The report and the export come after, from the folder
(:func:`smc_tune.workflow.run_study` runs all of it).

The names below are imported on first use (PEP 562), so that importing one module of the package (the
result, for a report) does not import the runner and the simulator with it.
"""

import importlib

#: Where each name of the package is defined.
_WHERE = {"StudySpec": "schema", "Study": "schema", "load_study": "schema", "StudyResult": "result",
          "load_result": "result", "execute": "runner", "format_summary": "selection", "fmt_j": "selection"}

__all__ = list(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    globals()[name] = value  # (once: the next look-up finds it)
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
