import json
import subprocess
import sys

import yaml

from smc_tune.workflow import run_study


def test_study_report_has_tables_figures_and_a_self_contained_html(tmp_path):
    study = {
        "name": "rep", "seed": 0, "n_jobs": 1,
        "scenarios": {"train": ["line_obstacle"], "test": ["point_regulation"]},
        "search": {"rule": {"r_o": [0.12, 0.4]}},
        "optimizers": [{"name": "lit", "method": "cma-es", "budget": 30, "options": {"popsize": 6}},
                       {"method": "cma-es", "budget": 60, "tune_rule": True, "options": {"popsize": 6}}],
        "sweeps": [{"name": "pi", "kind": "grid", "params": {"lambda_p": [0.5, 2.0], "lambda_i": [0.1, 1.0]},
                    "n": 4}],
    }
    sp = tmp_path / "s.yaml"
    sp.write_text(yaml.safe_dump(study))
    out = tmp_path / "res"
    s = run_study(sp, quiet=True, out=out)
    md = (out / "report.md").read_text()
    for needle in ("## Gains and rule", "## Every row on every set", "## Verdict", "## Convergence",
                   "## Landscape", "## Optimal-control bound", "root margin", "figures/trajectory_0.png",
                   "paper gains + tuned rule", "tuned gains + literal rule", "paired bootstrap", "## Detours",
                   "sampled-loop margin"):
        assert needle in md, needle
    # The detours table says what the summary holds: line_obstacle's detours per box, row by row.
    for r in s.rows():
        p = r.scores("train")["line_obstacle"]
        assert f"| {r.name} | train | line_obstacle | {p.avoid_per_obstacle:.2f} | {p.detours_per_obstacle:.2f} |" in md
    for fig in ("trajectory_0", "u", "w", "ex", "ey", "convergence", "landscape_pi"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 1000
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "src='figures/" not in html
    # The bound covers the obstacle-free held-out scenario and sits below the laws.
    b = s.bounds["point_regulation"]
    assert b.ise <= min(b.laws.values()) + 1e-9
    # The headroom is that of the law tuned on that scenario itself.
    assert b.best_law == "tuned on point_regulation"
    assert b.laws["tuned on point_regulation"] <= b.laws["baseline"] + 1e-9
    # Its baseline part needs no search result and ran beside the searches; the others after them.
    tt = json.loads((out / "summary.json").read_text())["task_times"]
    assert sum(t["task"] == "bound" for t in tt["search"]) == 1
    assert sum(t["task"] == "bound" for t in tt["held_out_and_analyses"]) == len(b.laws) - 1 >= 2
    assert s.sensitivity.ok in (True, False)
    # The report command rewrites it from the results alone.
    (out / "report.md").unlink()
    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", "report", str(out)], capture_output=True,
                          text=True)
    assert proc.returncode == 0 and (out / "report.md").exists()
    assert json.loads((out / "summary.json").read_text())["study"] == "rep"


WARN = {"name": "warn", "seed": 1, "n_jobs": 2, "config": {"profile": "ideal"},
        "sets": {"train": {"scenarios": ["point_regulation", "line_obstacle"]},
                 "test": {"scenarios": ["paper_circle_free", "paper_circle"]}},
        "search": {"rule": {"r_o": [0.12, 0.4]}},
        "optimizers": [{"method": "cma-es", "budget": 24, "options": {"popsize": 6}, "tune_rule": True},
                       {"method": "nelder-mead", "budget": 12}],
        "sweeps": [{"name": "g", "kind": "grid", "params": {"lambda_p": [0.5, 2]}, "n": 3}],
        "analysis": {"bound": False, "sensitivity": False, "own_budget": 12}}


def test_a_small_study_and_its_report_raise_no_warning_and_the_html_fits_any_screen(tmp_path):
    """Warnings turned into errors (in the main process and, through the environment, in the workers): a small
    study with its report and figures passes, and prints nothing; the HTML declares its language and viewport,
    every table scrolls inside its box, and print CSS sizes it to A4."""
    import os
    import re

    p = tmp_path / "warn.yaml"
    p.write_text(yaml.safe_dump(WARN))
    out = tmp_path / "res"
    proc = subprocess.run([sys.executable, "-W", "error", "-m", "smc_tune.cli", str(p), "--quiet", "--out", str(out)],
                          capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "error"})
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr[-2000:]
    page = (out / "report.html").read_text()
    assert "<html lang='en'>" in page and "name='viewport'" in page and "@page{size:A4" in page
    tables = page.count("<table>")
    assert tables >= 3 and page.count("<div class='scroll'><table>") == tables
    assert re.search(r"@media print\{[^}]*\}", page)


def test_a_study_that_writes_a_report_has_its_idle_workers_import_the_figure_modules(tmp_path, monkeypatch):
    """run_study arms pool.when_idle with the report's figure imports while the study runs (a worker left
    without a task imports matplotlib there, not at the report's first figure), and disarms it after; a study
    without a report does not arm it.  import_figure_modules puts matplotlib on the Agg back-end."""
    import matplotlib

    from smc_tune import workflow
    from smc_tune.results.report import import_figure_modules

    calls = []
    monkeypatch.setattr(workflow, "when_idle", lambda *a: calls.append(a))
    study = {"name": "idle", "seed": 0, "n_jobs": 2, "scenarios": {"train": ["point_regulation"]},
             "optimizers": [{"method": "nelder-mead", "budget": 8}], "sweeps": [],
             "analysis": {"bound": False, "sensitivity": False, "traces": False}}
    for report in (True, False):
        calls.clear()
        sp = tmp_path / f"s{report}.yaml"
        sp.write_text(yaml.safe_dump({**study, "analysis": {**study["analysis"], "report": report}}))
        run_study(sp, quiet=True, out=tmp_path / f"res{report}")
        assert calls == ([(import_figure_modules,), (None,)] if report else [(None,)])
    import_figure_modules()
    assert matplotlib.get_backend().lower() == "agg"
