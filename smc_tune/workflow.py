"""A whole study from one call: the study's phases, then the gated export and the report.

This is what ``smc-tune study.yaml`` runs.  The study layer writes the results
folder's summary, journal, sweeps and traces
(:func:`smc_tune.study.runner.execute`); the export and the report are made
from that folder, as a user could make them again later (``smc-tune export``,
``smc-tune report``).
"""

from __future__ import annotations

from pathlib import Path

from .pool import when_idle
from .results.export import export_result
from .results.report import import_figure_modules, write_report
from .study.result import StudyResult
from .study.runner import execute
from .study.schema import load_study
from .study.selection import format_summary
from .study.workers import start_lanes

__all__ = ["run_study"]


def run_study(path, *, resume: bool = False, quiet: bool = False, out=None) -> StudyResult:
    """Run a study file: its searches, gate, held-out scoring and analyses, then its export and report.

    Returns the study's :class:`~smc_tune.study.result.StudyResult`, the same
    object that :func:`smc_tune.study.result.load_result` reads back from the
    folder.  ``resume`` continues from the folder's journal; ``out`` is the
    results folder (``results/<study name>`` by default); ``quiet`` drops the
    progress bars and the printed summary.
    """
    study = load_study(path, on_valid=start_lanes)  # (the workers start while the sets are drawn)
    if study.spec.analysis.report:  # (a worker left without a task imports what the figures need)
        when_idle(import_figure_modules)
    try:
        result = execute(study, resume=resume, quiet=quiet, out=out)
    finally:
        when_idle(None)
    folder = Path(out) if out else Path("results") / result.study
    analysis = study.spec.analysis
    if analysis.export and result.best is not None:
        export_result(folder, fmt="ros2")
        export_result(folder, fmt="json")
    if analysis.report:
        write_report(folder)
    if not quiet:
        print(format_summary(result))
        print(f"results in {folder}/" + (" (report.md, report.html)" if analysis.report else ""))
    return result
