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
:mod:`.tasks` (tasks and parallel execution), :mod:`.journal`, :mod:`.result`
(the typed result and :func:`load_result`), :mod:`.selection` (gate,
selection, intervals, the plain-text summary) and :mod:`.runner` (the run, as
its phases).  The report and the export come after, from the folder
(:func:`smc_tune.workflow.run_study` runs all of it).
"""

from .result import StudyResult, load_result
from .runner import execute
from .schema import Study, StudySpec, load_study
from .selection import fmt_j, format_summary

__all__ = ["StudySpec", "Study", "StudyResult", "load_study", "load_result", "execute", "format_summary", "fmt_j"]
