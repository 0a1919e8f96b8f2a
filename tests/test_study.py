import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from smc_tune.errors import InputError
from smc_tune.study import load_study
from smc_tune.workflow import run_study

SMALL = {
    "name": "tiny",
    "seed": 1,
    "n_jobs": 2,
    "scenarios": {"train": ["point_regulation"], "test": ["paper_circle_free"]},
    "search": {"rule": {"r_o": [0.12, 0.4]}},
    "optimizers": [
        {"method": "nelder-mead", "budget": 30},
        {"method": "cma-es", "budget": 36, "options": {"popsize": 6}},
        {"method": "casadi", "budget": 2, "options": {"starts": 2, "max_iter": 10}},
        {"name": "cma-rule", "method": "cma-es", "budget": 24, "tune_rule": True, "options": {"popsize": 6}},
    ],
    "sweeps": [{"name": "g", "kind": "grid", "params": {"lambda_p": [0.5, 2], "lambda_i": [0.1, 1]}, "n": 3},
               {"name": "l", "kind": "lhs", "params": {"k": [0.001, 0.1]}, "n": 5}],
}


def _write(tmp_path, data, name="s.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def summary_names(summary) -> set:
    """The optimizers' run names of a summary (their tasks' labels)."""
    return {r["name"] for o in summary["optimizers"] for r in o["runs"]}


def test_small_study_writes_summary_journal_and_sweeps(tmp_path):
    p = _write(tmp_path, SMALL)
    out = tmp_path / "res"
    s = run_study(p, quiet=True, out=out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["study"] == "tiny" and summary["file_sha256"]
    names = [o["name"] for o in summary["optimizers"]]
    assert names == ["nelder-mead", "cma-es", "casadi", "cma-rule"]
    for o in summary["optimizers"]:
        lines = (out / "journal" / f"{o['run']}.jsonl").read_text().splitlines()
        assert len(lines) == o["n_evaluations"]
        assert o["root_margin"] >= 0.05 - 1e-9
        (tr,) = o["train"].values()
        (te,) = o["test"].values()
        assert tr["case_names"] == ["point_regulation"] and te["case_names"] == ["paper_circle_free"]
        assert tr["collisions"] == "0/1" and o["gate"] == {"on": "train", "passed": True, "reason": ""}
        (bt,) = summary["baseline"]["train"].values()
        assert tr["objective"] <= bt["objective"] * 1.5
        # The summary's objective is the optimizer's own (exact re-score of the same cases and draws).
        assert tr["objective"] == pytest.approx(o["fun"], rel=1e-12)
    assert "r_o" in summary["optimizers"][3]["rule"]
    grid = (out / "sweeps" / "g.csv").read_text().splitlines()
    assert len(grid) == 1 + 9 and grid[0].startswith("lambda_p,lambda_i,lambda_d,k,objective")
    assert len((out / "sweeps" / "l.csv").read_text().splitlines()) == 1 + 5
    assert s.comparison["paper_gains_literal_rule"] == "baseline"
    # Where the time went: every task of every phase, the searches among those of the first.
    tt = summary["task_times"]
    assert set(tt) == {"search", "held_out_and_analyses"}  # (a run's validation is part of its task)
    names = {t["task"] for t in tt["search"]}
    assert {"nelder-mead", "cma-es", "casadi", "cma-rule"} <= names and "score test" in names
    assert all(t["seconds"] >= 0 for ph in tt.values() for t in ph)
    # Each task's start (seconds after the study's start) on one clock: a timeline.  An optimizer's test scores
    # may start as soon as its own runs are in; what needs the choice (the traces of the best) once every run is.
    ends = {ph: max(t["start"] + t["seconds"] for t in v) for ph, v in tt.items()}
    starts = {ph: min(t["start"] for t in v) for ph, v in tt.items()}
    traces = [t["start"] for t in tt["held_out_and_analyses"] if t["task"] == "traces"]
    # (what the choice does not need may go on: sweep chunks, the law's own tuning, the baseline's bound)
    runs_end = max(t["start"] + t["seconds"] for t in tt["search"] if t["task"] in summary_names(summary))
    assert 0 <= starts["search"] and traces and min(traces) >= runs_end - 0.01
    assert ends["held_out_and_analyses"] <= s.wall_time + 0.01


# Seeds and rule variants on the ideal plant (cheap), with a validation set: the whole summary must agree.
SEEDED = {**SMALL, "config": {"profile": "ideal"}, "sweeps": [],
          "sets": {"train": {"scenarios": ["point_regulation"]}, "validation": {"scenarios": ["line_obstacle"]},
                   "test": {"scenarios": ["paper_circle_free"]}},
          "search": {"rule": {"r_o": [0.12, 0.4]},
                     "variants": [{"name": "left", "turn": "left"}, {"name": "away", "turn": "away"}]},
          "optimizers": [SMALL["optimizers"][0],
                         {"method": "cma-es", "budget": 24, "seeds": 2, "tune_rule": True,
                          "options": {"popsize": 6, "restarts": 1, "stagnation": 0.01}}],
          "analysis": {"bound": False, "sensitivity": False, "bootstrap": 100}}
SEEDED.pop("scenarios")


def test_results_do_not_depend_on_n_jobs(tmp_path):
    one = run_study(_write(tmp_path, {**SEEDED, "n_jobs": 1}, "a.yaml"), quiet=True, out=tmp_path / "a")
    two = run_study(_write(tmp_path, {**SEEDED, "n_jobs": 2}, "b.yaml"), quiet=True, out=tmp_path / "b")
    assert len(two.optimizers[1].runs) == 4  # 2 seeds x 2 variants
    assert two.best == one.best
    for a, b in zip(one.optimizers, two.optimizers):
        assert a.gains == b.gains
        for part in ("train", "test", "vs_baseline"):  # NaN-aware: the records as JSON text
            assert json.dumps(a.model_dump(mode="json")[part], sort_keys=True) == \
                json.dumps(b.model_dump(mode="json")[part], sort_keys=True)
    # The intervals the workers computed are those of the summary's own numbers (the baseline's too).
    from smc_tune.study.result import VsBaseline
    from smc_tune.study.selection import bootstrap_differences

    for r in two.optimizers + two.combinations:
        for s in ("validation", "test"):
            for label, part in r.scores(s).items():
                want = bootstrap_differences(part.model_dump(), two.baseline.scores(s)[label].model_dump(), 100,
                                             SEEDED["seed"])
                assert r.vs_baseline[s][label] == VsBaseline.model_validate(want)


def test_a_mixed_search_takes_the_turn_direction_as_a_coordinate(tmp_path):
    opt = {"method": "cma-es", "budget": 24, "seeds": 2, "tune_rule": True, "mixed": True,
           "options": {"popsize": 6, "restarts": 1, "stagnation": 0.01}}
    s = run_study(_write(tmp_path, {**SEEDED, "n_jobs": 1, "optimizers": [opt]}), quiet=True, out=tmp_path / "m")
    runs = s.optimizers[0].runs
    assert [r.name for r in runs] == ["cma-es#1", "cma-es#2"]  # one run per seed, not per variant
    for r in runs:
        assert r.rule["turn"] in ("left", "away") and set(r.rule) == {"turn", "r_o"}
        recs = [json.loads(line) for line in (tmp_path / "m" / "journal" / f"{r.name}.jsonl").open()]
        turns = {rec["x"][-1] for rec in recs}
        assert turns <= {0.0, 1.0} and len(recs) == 24
    assert any(len({json.loads(line)["x"][-1] for line in (tmp_path / "m" / "journal" / f"{r.name}.jsonl").open()})
               == 2 for r in runs), "both directions are tried"


@pytest.mark.parametrize("patch,needle", [
    ({"colour": "red"}, "colour: unknown key"),
    ({"n_jobs": "two"}, "n_jobs"),
    ({"search": {"bounds": {"lambda_p": [5, 1], "lambda_i": [0.1, 1], "lambda_d": [1e-6, 1], "k": [1e-3, 1]}}},
     "inverted bounds"),
    ({"start": [1.0, 1.0, 1.0, 0.1], "repair_start": False}, "breaks the root condition"),
    ({"scenarios": {"train": ["nowhere"]}}, "scenarios.train.0: unknown scenario 'nowhere'"),
    ({"optimizers": [{"method": "simplex"}]}, "unknown optimizer 'simplex'"),
    ({"scenarios": {"train": ["missing/file.yaml"]}}, "file not found"),
    ({"optimizers": [{"method": "cma-es", "options": {"popsize": 0}}]}, "option popsize"),
    ({"optimizers": [{"method": "casadi", "options": {"starts": "many"}}]}, "option starts"),
    ({"config": {"controller": {"control_rate": 7.0}}}, "whole multiple of controller.control_rate"),
    ({"config": {"profile": "ideal", "controller": {"control_rate": 7.0}}}, "whole multiple of plant.scan_rate"),
    ({"config": {"profile": "moon"}}, "unknown plant profile 'moon'"),
    ({"config": {"plant": {"cmd_latncy": 0.1}}}, "unknown plant field(s) cmd_latncy"),
    ({"config": {"plant": {"cmd_latency": -1.0}}}, "plant.cmd_latency must be in"),
    ({"optimizers": [{"method": "cma-es", "presample": 8}]}, "presample samples the rule: it needs tune_rule"),
    ({"optimizers": [{"method": "cma-es", "tune_rule": True, "budget": 10, "presample": 10}]},
     "presample (10) must be below the budget (10)"),
    ({"optimizers": [{"method": "cma-es", "options": {"rule_scale": 0}}]}, "option rule_scale"),
    ({"objective": {"max_track_ratio": 0}}, "objective.max_track_ratio must be > 0"),
    ({"objective": {"search_ratio_tighten": 1.5}}, "objective.search_ratio_tighten must be in [0, 1)"),
    ({"start": "free_paths", "scenarios": {"train": ["line_obstacle"]}}, "start free_paths needs an obstacle-free"),
    ({"objective": {"race": 1}}, "objective.race must be true or false, got 1"),
    ({"objective": {"min_progress": 2.0}}, "objective.min_progress must be in (0, 1]"),
    ({"config": {"controller": {"reverse": "no"}}}, "controller.reverse must be true or false"),
    ({"config": {"controller": {"avoidance": {"enabled": "yes"}}}}, "controller.avoidance.enabled must be true"),
    ({"config": {"controller": {"avoidance": {"wait": "soon"}}}}, "avoidance.wait: Input should be 'off', 'after' or 'during'"),
    ({"config": {"plant": {"scan_latency_jitter": 2.0}}}, "plant.scan_latency_jitter must be in"),
    ({"optimizers": [{"method": "casadi", "options": {"surrogate": "some"}}]}, "option surrogate"),
    ({"optimizers": [{"method": "cma-es", "stall": 0}]}, "stall"),
    ({"families": {"x" * 300: {"base": "paper_circle"}}}, "family names are letters, digits"),
    ({"sweeps": [{"name": "s", "params": {"k": [0.001, 0.1]}, "n": 3},
                 {"name": "s", "params": {"lambda_p": [0.5, 2.0]}, "n": 3}]}, "sweep names must be unique"),
    ({"optimizers": [{"method": "cma-es", "stall": 50, "stall_tol": 1.5}]}, "stall_tol"),
])
def test_bad_studies_fail_cleanly_and_write_nothing(tmp_path, patch, needle):
    p = _write(tmp_path, {**SMALL, **patch})
    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", str(p)], capture_output=True, text=True,
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "results").exists()
    with pytest.raises(InputError):
        load_study(p)


def test_errors_name_the_line(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("name: x\nscenarios:\n  train: [point_regulation]\noptimizers:\n"
                 "  - method: cma-es\n    budget: -3\n")
    with pytest.raises(InputError, match=r"s.yaml:6: optimizers.0.budget: Input should be greater"):
        load_study(p)


def test_missing_study_file(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", "validate", str(tmp_path / "no.yaml")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "file not found" in proc.stderr


def test_validate_reports_a_valid_study():
    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", "validate", "studies/paper_circle.yaml"],
                          capture_output=True, text=True, cwd=Path(__file__).parent.parent)
    assert proc.returncode == 0 and "valid study 'paper_circle'" in proc.stdout


def test_an_interrupted_study_resumes_from_its_journal(tmp_path):
    budget = 3000  # long enough that the kill below lands mid-run
    data = {**SMALL, "n_jobs": 1, "sweeps": [], "analysis": {"report": False, "bound": False,
                                                            "sensitivity": False, "traces": False},
            "optimizers": [{"method": "cma-es", "budget": budget, "options": {"popsize": 6}}]}
    p = _write(tmp_path, data)
    out = tmp_path / "res"
    ref = run_study(_write(tmp_path, data, "ref.yaml"), quiet=True, out=tmp_path / "ref")
    proc = subprocess.Popen([sys.executable, "-m", "smc_tune.cli", str(p), "--quiet", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    journal = out / "journal" / "cma-es.jsonl"
    deadline = time.time() + 90
    while time.time() < deadline:
        if journal.exists() and len(journal.read_text().splitlines()) >= 30:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = len(journal.read_text().splitlines())
    n_ref = ref.optimizers[0].n_evaluations
    assert 30 <= kept < n_ref
    res = run_study(p, quiet=True, out=out, resume=True)
    o = res.optimizers[0]
    assert o.replayed >= kept - 1
    assert o.gains == ref.optimizers[0].gains
    assert len(journal.read_text().splitlines()) == o.n_evaluations == n_ref


@pytest.mark.slow
def test_dask_backend_gives_the_same_results(tmp_path):
    pytest.importorskip("distributed")
    data = {**SEEDED, "optimizers": SEEDED["optimizers"][:1] + [SMALL["optimizers"][1]]}
    a = run_study(_write(tmp_path, {**data, "n_jobs": 1}, "a.yaml"), quiet=True, out=tmp_path / "a")
    b = run_study(_write(tmp_path, {**data, "backend": "dask"}, "b.yaml"), quiet=True, out=tmp_path / "b")
    for x, y in zip(a.optimizers, b.optimizers):
        assert x.gains == y.gains


def test_a_study_with_no_feasible_candidate_says_so(tmp_path):
    data = {"name": "nofeas", "n_jobs": 1, "scenarios": {"train": ["paper_circle"]},
            "objective": {"min_clearance": 0.5},
            "optimizers": [{"method": "cma-es", "budget": 12, "options": {"popsize": 6}}],
            "analysis": {"bound": False, "sensitivity": False}}
    out = tmp_path / "res"
    s = run_study(_write(tmp_path, data), quiet=True, out=out)
    o = s.optimizers[0]
    assert not o.feasible and o.verdict.startswith("fails train")
    assert s.best is None
    assert not (out / "gains.yaml").exists()  # nothing exported as "tuned"
    assert "No result passes the train set" in (out / "report.md").read_text()
    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", "export", str(out)], capture_output=True,
                          text=True)
    assert proc.returncode == 2 and "no result passes the train set" in proc.stderr
    assert "--force" in proc.stderr and "Traceback" not in proc.stderr
    assert not (out / "gains.yaml").exists()
    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", "export", str(out), "--force"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "# gate: FAILS train, exported with --force" in (out / "gains.yaml").read_text()


def test_ctrl_c_keeps_the_journal_and_says_how_to_resume(tmp_path):
    # (No IPOPT after the search: IPOPT takes SIGINT for itself, see the bound of the analyses.)
    data = {**SMALL, "n_jobs": 1, "sweeps": [], "analysis": {"bound": False, "sensitivity": False},
            "optimizers": [{"method": "cma-es", "budget": 2000, "options": {"popsize": 6}}]}
    p = _write(tmp_path, data)
    out = tmp_path / "res"
    proc = subprocess.Popen([sys.executable, "-m", "smc_tune.cli", str(p), "--quiet", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    journal = out / "journal" / "cma-es.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and not (
            journal.exists() and len(journal.read_text().splitlines()) > 20):
        time.sleep(0.02)
    assert proc.poll() is None, f"the study ended before it could be interrupted: {proc.communicate()}"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "journaled" in err and "--resume" in err and "Traceback" not in err
    assert len(journal.read_text().splitlines()) > 20


def test_bootstrap_intervals_agree_with_the_normal_theory_interval():
    import numpy as np

    from smc_tune.study.selection import bootstrap_differences

    rng = np.random.default_rng(0)
    n = 400
    base_ise = rng.gamma(4.0, 10.0, n)
    row_ise = base_ise - 3.0 + rng.normal(0.0, 5.0, n)
    collided = np.zeros(n)
    base = {"cases": {"collided": collided.tolist(), "ise": base_ise.tolist()}}
    row = {"cases": {"collided": collided.tolist(), "ise": row_ise.tolist()}}
    iv = bootstrap_differences(row, base, 4000, 0)
    d = row_ise - base_ise
    half = 1.96 * d.std(ddof=1) / np.sqrt(n)  # the paired mean difference's interval, large-sample theory
    assert iv["ise"]["value"] == pytest.approx(d.mean()) and iv["ise"]["n"] == n
    lo, hi = iv["ise"]["ci95"]
    assert lo == pytest.approx(d.mean() - half, abs=0.1 * half) and hi == pytest.approx(d.mean() + half, abs=0.1 * half)
    lo, hi = iv["row_ise"]["ci95"]
    half = 1.96 * row_ise.std(ddof=1) / np.sqrt(n)
    assert lo == pytest.approx(row_ise.mean() - half, abs=0.1 * half)
    # No contacts in either: the collision rates' difference is exactly zero, with no spread.
    assert iv["collision_rate"] == {"value": 0.0, "ci95": [0.0, 0.0]}


def test_shared_arguments_are_pickled_once_and_read_once_per_worker():
    """The study and its case lists reach the workers as one pickle per parallel call: a worker reads an
    object once (the same object for every task of the call), a new call's object is read again, and a
    worker keeps a bounded number of them."""
    import pickle

    from smc_tune.study import tasks as T

    study = load_study(Path(__file__).parent.parent / "studies" / "paper_circle.yaml")
    cases = [c for _, cs in study.sets["validation"] for c in cs]
    sent: dict = {}
    a1 = T._shared_args((study, cases, 3, "x"), sent)
    a2 = T._shared_args((study, cases, 4, "y"), sent)
    assert a1[0] is a2[0] and a1[1] is a2[1]  # one pickle per object in a call
    assert a1[2:] == (3, "x")  # small arguments go as they are
    wire1, wire2 = pickle.dumps(a1), pickle.dumps(a2)
    T._KEPT.clear()
    got1, got2 = pickle.loads(wire1), pickle.loads(wire2)
    assert got1[0] is got2[0] and got1[1] is got2[1]  # read once
    assert got1[0] is not study and got1[0].file_hash == study.file_hash
    assert [c.key for c in got1[1]] == [c.key for c in cases]
    again = pickle.loads(pickle.dumps(T._shared_args((study,), {})))  # another call: read anew
    assert again[0] is not got1[0]
    for _ in range(T._KEEP + 3):
        pickle.loads(pickle.dumps(T.Shared([1, 2])))
    assert len(T._KEPT) == T._KEEP


def test_a_search_starts_where_the_law_was_tuned_on_the_free_paths_and_tracking_is_judged_there(tmp_path):
    """start: free_paths tunes the gains on the training set's obstacle-free cases first (a phase of its own, the
    side tasks beside it); every search starts at those gains; the tracking ratio to the paper's gains is in the
    summary for every free part, and a row that tracks worse than the paper's on a free case fails."""
    data = {"name": "staged", "seed": 1, "n_jobs": 1, "config": {"profile": "ideal"}, "start": "free_paths",
            "sets": {"train": {"scenarios": ["point_regulation", "line_obstacle"]},
                     "validation": {"scenarios": ["paper_circle_free"]}},
            "objective": {"max_track_ratio": 1.0, "max_smooth_ratio": 1.5},
            "search": {"rule": {"r_o": [0.12, 0.4]}},
            "optimizers": [{"method": "cma-es", "budget": 20, "tune_rule": True, "presample": 5,
                            "options": {"popsize": 6, "sigma0": 0.1, "rule_scale": 3.0}}],
            "analysis": {"bound": False, "sensitivity": False, "report": False, "traces": False, "own_budget": 24}}
    out = tmp_path / "res"
    s = run_study(_write(tmp_path, data), quiet=True, out=out)
    assert set(s.task_times) == {"start", "search", "held_out_and_analyses"}
    assert {t.task for t in s.task_times["start"]} == {"start on the free paths"}  # (its own step's phase)
    assert "score train" in {t.task for t in s.task_times["search"]}  # (the baseline runs beside it)
    assert s.start is not None and len(s.start.gains) == 4
    recs = [json.loads(line) for line in (out / "journal" / "cma-es.jsonl").open()]
    assert len(recs) == s.optimizers[0].n_evaluations == 20
    # The first evaluation is the start itself (the free-path gains, the rule's settings), then the 5 samples of
    # the rule at the same gains; the search goes on from the best of those 6.
    assert recs[0]["x"][:4] == pytest.approx(s.start.gains, rel=1e-9)
    assert all(r["x"][:4] == pytest.approx(s.start.gains, rel=1e-9) for r in recs[:6])
    assert len({r["x"][4] for r in recs[:6]}) == 6
    base = s.baseline.train["point_regulation, line_obstacle"]
    assert base.track_ratio == 1.0  # the reference against itself
    for r in s.rows():
        for p in r.scores("validation").values():
            assert p.track_ratio is not None
            if p.track_ratio > 1.0:
                assert not p.feasible and "x the reference's on paper_circle_free" in p.reason


def test_a_polish_starts_at_its_sources_result_and_the_front_is_exportable(tmp_path):
    """A CasADi polish starts at the validated result of the CMA-ES before it, under that result's rule (the
    start scored first on the exact simulator, IPOPT kept within the trust box); the trade-off lists every
    validated point, its front is non-dominated among the passing ones, and export --pick writes a point."""
    from smc_tune.results.export import export_result
    from smc_tune.runtime.params import load_gains
    from smc_tune.study.selection import FRONT_OBJECTIVES

    data = {"name": "polished", "seed": 1, "n_jobs": 1, "config": {"profile": "ideal"},
            "sets": {"train": {"scenarios": ["point_regulation", "line_obstacle"]},
                     "validation": {"scenarios": ["paper_circle_free", "figure_eight"]}},
            "objective": {"max_track_ratio": 3.0},
            "search": {"rule": {"r_o": [0.12, 0.4], "w_avoid": [0.2, 2.0]}},
            "optimizers": [{"method": "cma-es", "budget": 24, "tune_rule": True, "options": {"popsize": 6}},
                           {"name": "polish", "method": "casadi", "polish": "cma-es", "budget": 4,
                            "options": {"starts": 1, "trust": 0.2, "surrogate": "free", "max_iter": 30}}],
            "analysis": {"bound": False, "sensitivity": False, "report": False, "traces": False}}
    out = tmp_path / "res"
    s = run_study(_write(tmp_path, data), quiet=True, out=out)
    src, pol = s.optimizers
    assert pol.name == "polish" and "polish" in s.task_times
    assert pol.rule == src.rule  # under the source's rule
    recs = [json.loads(line) for line in (out / "journal" / "polish.jsonl").open()]
    assert recs[0]["x"][:4] == pytest.approx([src.gains[n] for n in ("lambda_p", "lambda_i", "lambda_d", "k")])
    for r in recs:
        assert max(abs(a - b) for a, b in zip(r["y"], recs[0]["y"])) <= 0.2 + 1e-9  # the trust box
    assert "start" in pol.stop_reason and ("converged" in pol.stop_reason or "not converged" in pol.stop_reason)
    # The trade-off: point 0 the baseline; the front only among passing points, none dominated by another.
    assert s.front[0].name == "baseline" and len(s.front) >= 3
    ok = [p for p in s.front if p.passed]
    front = [p for p in ok if p.on_front]
    assert front and all(p.passed for p in s.front if p.on_front)

    def vec(p):
        return [(getattr(p, k) if getattr(p, k) is not None else float("inf")) * (1 if sense == "min" else -1)
                for k, sense in FRONT_OBJECTIVES]
    for f in front:
        for q in ok:
            a, b = vec(q), vec(f)
            assert not (all(x <= y for x, y in zip(a, b)) and any(x < y for x, y in zip(a, b)))
    for p in ok:
        if not p.on_front:
            assert any(all(x <= y for x, y in zip(vec(f), vec(p))) for f in front)
    # Export any point of the front; a failing point is refused unless forced; out of range is refused.
    pick = front[-1]
    path = export_result(out, pick=pick.index, out=tmp_path / "pick.yaml")
    g = load_gains(path)
    assert g.lambda_p == pytest.approx(pick.gains["lambda_p"]) and g.k == pytest.approx(pick.gains["k"])
    assert f"trade-off point {pick.index}" in path.read_text()
    with pytest.raises(InputError, match="points 0-"):
        export_result(out, pick=len(s.front), out=tmp_path / "x.yaml")
    bad = [p for p in s.front if not p.passed]
    if bad:
        with pytest.raises(InputError, match="fails the validation set"):
            export_result(out, pick=bad[0].index, out=tmp_path / "x.yaml")


def test_a_polish_must_name_an_earlier_optimizer(tmp_path):
    data = {**SMALL, "optimizers": [{"method": "casadi", "polish": "cma-es", "budget": 2}]}
    with pytest.raises(InputError, match="must name an earlier optimizer"):
        load_study(_write(tmp_path, data))


def test_a_sweep_that_needs_no_search_result_runs_beside_the_searches_with_the_simulators_numbers(tmp_path):
    """A sweep under the literal rule is known before the search: its chunks run in the search phase (after the
    searches were dispatched); one under the best's rule waits for the best.  The points and objectives are the
    simulator's own: the literal sweep's objective on its one case is that case's ISE."""
    import numpy as np

    from smc_tune.model.scenario import load_scenario
    from smc_tune.sim import Simulator

    data = {**SMALL, "optimizers": [SMALL["optimizers"][0], SMALL["optimizers"][3]],
            "sweeps": [{"name": "lit", "kind": "lhs", "params": {"lambda_p": [0.5, 2], "k": [0.001, 0.1]},
                        "n": 12, "rule": "literal"},
                       {"name": "best", "kind": "grid", "params": {"lambda_i": [0.1, 1]}, "n": 4}]}
    out = tmp_path / "res"
    run_study(_write(tmp_path, data), quiet=True, out=out)
    tt = json.loads((out / "summary.json").read_text())["task_times"]
    assert {t["task"] for t in tt["search"]} >= {"sweep lit", "nelder-mead", "cma-rule"}
    assert "sweep best" not in {t["task"] for t in tt["search"]}
    assert "sweep best" in {t["task"] for t in tt["held_out_and_analyses"]}
    study = load_study(_write(tmp_path, data, "again.yaml"))
    rows = list(csv_rows(out / "sweeps" / "lit.csv"))
    X = study.sweep_points(study.spec.sweeps[0])
    csv_x = np.array([[r[n] for n in ("lambda_p", "lambda_i", "lambda_d", "k")] for r in rows])
    assert np.allclose(csv_x, X, rtol=1e-9, atol=0)  # (the CSV keeps 10 significant digits)
    assert len({tuple(x) for x in X}) == 12 and np.all(X[:, 1] == 0.5) and np.all(X[:, 2] == 1e-6)
    # Latin hypercube: one point in each twelfth of each swept axis (in log).
    for j, (lo, hi) in ((0, (0.5, 2)), (3, (0.001, 0.1))):
        cells = np.floor((np.log(X[:, j]) - np.log(lo)) / (np.log(hi) - np.log(lo)) * 12).astype(int)
        assert sorted(cells) == list(range(12))
    sc = load_scenario("point_regulation")
    sim = Simulator([sc], study.spec.sim_config(rule={}), seed=study.spec.seed,
                    plants=[c.plant for _, cs in study.sets["train"] for c in cs],
                    keys=[c.key for _, cs in study.sets["train"] for c in cs])
    ise = sim.run(X).metrics["ise"][:, 0]
    got = np.array([r["objective"] for r in rows])
    assert np.allclose(got, ise, rtol=1e-9, atol=0)


@given(n=st.integers(1, 20000), n_jobs=st.integers(1, 8))
@settings(max_examples=60, deadline=None)
def test_sweep_chunks_cover_every_row_once_and_end_small(n, n_jobs):
    """Four chunks per lane (fewer when there are fewer points), every row once and in order, none empty,
    falling in size so that a study ends on its smallest (a seventh of the largest, to rounding)."""
    import numpy as np
    from types import SimpleNamespace

    from smc_tune.study.steps import sweep_chunks as _sweep_chunks

    ch = _sweep_chunks(SimpleNamespace(spec=SimpleNamespace(n_jobs=n_jobs)), n)
    sizes = [len(c) for c in ch]
    assert len(ch) == min(n, 4 * n_jobs) and min(sizes) >= 1
    assert np.array_equal(np.concatenate(ch), np.arange(n))
    if n >= 100 * len(ch):
        assert all(a >= b for a, b in zip(sizes, sizes[1:]))
        assert sizes[-1] == pytest.approx(sizes[0] / 7, rel=0.05)


@pytest.mark.parametrize("piece", [1, 5, 1000])
def test_a_sweep_chunk_in_pieces_gives_the_numbers_of_one_batch(monkeypatch, tmp_path, piece):
    """A sweep chunk evaluates its points in batches of SWEEP_PIECE (each asks for the free cores): the values
    and feasibility are bit for bit those of one batch of all the points, in their order."""
    import numpy as np

    from smc_tune.study import tasks

    data = {**SMALL, "scenarios": {"train": ["point_regulation", "paper_circle"], "test": ["paper_circle_free"]}}
    study = load_study(_write(tmp_path, data))
    sw = study.spec.sweeps[1]
    X = study.sweep_points(sw)[::-1]
    cases = [c for _, cs in study.sets["train"] for c in cs]
    ev = tasks._objective(study, study.space(False), cases, {}).evaluate_x(X)
    monkeypatch.setattr(tasks, "SWEEP_PIECE", piece)
    got = tasks.sweep_chunk(study, X, cases, {})
    assert np.array_equal(got["points"], X)
    assert np.array_equal(np.array(got["value"]), ev.value, equal_nan=True)
    assert got["feasible"] == ev.feasible.tolist()


def csv_rows(path):
    import csv

    with open(path) as fh:
        for r in csv.DictReader(fh):
            yield {k: float(v) for k, v in r.items()}


def _stamp(label):
    return label


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_tasks_go_longest_first_and_fillers_after_every_other(tmp_path, n_jobs):
    from smc_tune.study import tasks as T

    study = load_study(_write(tmp_path, {**SMALL, "n_jobs": n_jobs}))
    tasks = {"chunk big": T.Task("chunk big", _stamp, ("chunk big",), 1e6, filler=True),
             "chunk small": T.Task("chunk small", _stamp, ("chunk small",), 10.0, filler=True),
             "long": T.Task("long", _stamp, ("long",), 50.0), "short": T.Task("short", _stamp, ("short",), 5.0)}
    times = []
    got = T.parallel(study, tasks, quiet=True, times=times)
    assert got == {k: k for k in tasks}  # every result under its own key, in the order given
    if n_jobs == 1:  # one lane runs them in the dispatch order
        assert [label for _, label, _, _ in times] == ["long", "short", "chunk big", "chunk small"]


def _nap(seconds, value):
    import time

    time.sleep(seconds)
    return value


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_work_made_from_results_waits_for_what_it_needs_and_nothing_else(tmp_path, n_jobs):
    """An After's tasks are made from the results it needs, once they are in (another After's needs count once
    every task it made is in), while the other tasks still run; every result under its key."""
    from smc_tune.study import tasks as T

    study = load_study(_write(tmp_path, {**SMALL, "n_jobs": n_jobs}))
    tasks = {"slow": T.Task("slow", _nap, (1.2, 1), 9.0), "quick": T.Task("quick", _nap, (0.05, 2), 5.0)}
    seen = {}

    def from_quick(results):
        seen["quick"] = sorted(results)
        return {"made": T.Task("made", _nap, (0.05, results["quick"] * 10), 1.0)}

    def from_both(results):
        seen["both"] = sorted(results)
        return {"last": T.Task("last", _nap, (0.0, results["made"] + results["slow"]), 1.0)}

    after = {"m": T.After(("quick",), from_quick), "n": T.After(("m", "slow"), from_both),
             "none": T.After(("quick",), lambda results: {})}
    if n_jobs == 2:  # (the worker up first: its start is not what is tested)
        from smc_tune.pool import run_lanes

        run_lanes([(_nap, (0.5, 0)), (_nap, (0.0, 0))], 2, lambda k, r: None)
    times = []
    got = T.parallel(study, tasks, quiet=True, times=times, after=after)
    assert got == {"slow": 1, "quick": 2, "made": 20, "last": 21}
    assert seen["both"] == ["made", "quick", "slow"]
    at = {key: (start, start + took) for key, _, start, took in times}
    assert at["last"][0] >= max(at["made"][1], at["slow"][1]) - 0.01
    if n_jobs == 2:  # made from the quick result while the slow task still ran
        assert seen["quick"] == ["quick"] and at["made"][1] <= at["slow"][1]
    with pytest.raises(RuntimeError, match="never made"):
        T.parallel(study, tasks, quiet=True, after={"x": T.After(("no such task",), from_quick)})


def test_the_workers_start_once_the_file_is_valid_before_the_sets_are_drawn(tmp_path, monkeypatch):
    """run_study's loader hands the valid settings to start_lanes before it draws the sets (the worker starts
    and imports while this process draws); a worker imports this study's search libraries and the tasks module,
    all of them real modules; one job or Dask starts nothing."""
    import importlib.util

    from smc_tune import pool
    from smc_tune.study import schema as S
    from smc_tune.study import workers as W

    events = []
    drawn = S.Study.sets.func
    monkeypatch.setattr(S.Study, "sets", property(lambda self: (events.append("draw"), drawn(self))[1]))
    study = load_study(_write(tmp_path, SMALL), on_valid=lambda spec: events.append(("valid", spec.name)))
    assert events[0] == ("valid", "tiny") and "draw" in events[1:]
    mods = W.worker_imports(study.spec)
    assert mods == ("smc_tune.study.tasks", "casadi", "cma", "cvxpy", "scipy.optimize")
    assert all(importlib.util.find_spec(m) is not None for m in mods)
    only_nm = load_study(_write(tmp_path, {**SMALL, "optimizers": [SMALL["optimizers"][0]]}, "nm.yaml"))
    assert W.worker_imports(only_nm.spec) == ("smc_tune.study.tasks", "cvxpy", "scipy.optimize")
    pool.shutdown_workers()
    W.start_lanes(load_study(_write(tmp_path, {**SMALL, "n_jobs": 1}, "one.yaml")).spec)
    assert "executor" not in pool._pool
    W.start_lanes(study.spec)
    assert pool._pool["executor"]._max_workers == 1
    pool.shutdown_workers()


def test_the_study_package_names_resolve_on_first_use():
    """The package's names are imported on first use (PEP 562); an unknown one is an AttributeError."""
    import smc_tune.study as package
    from smc_tune.study.runner import execute
    from smc_tune.study.schema import load_study as loader

    assert package.execute is execute and package.load_study is loader
    assert set(package.__all__) <= set(dir(package))
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        package.nothing


def test_work_made_from_a_result_goes_before_the_waiting_fillers(tmp_path):
    from smc_tune.study import tasks as T

    study = load_study(_write(tmp_path, {**SMALL, "n_jobs": 1}))
    tasks = {"a": T.Task("a", _stamp, ("a",), 5.0), "f1": T.Task("f1", _stamp, ("f1",), 50.0, filler=True),
             "f2": T.Task("f2", _stamp, ("f2",), 40.0, filler=True)}
    after = {"m": T.After(("a",), lambda results: {"m": T.Task("m", _stamp, ("m",), 1.0)})}
    times = []
    T.parallel(study, tasks, quiet=True, times=times, after=after)
    assert [label for _, label, _, _ in times] == ["a", "m", "f1", "f2"]


POLISHED = {**SMALL, "seed": 2, "sweeps": [], "start": "free_paths",
            "optimizers": [{"method": "cma-es", "budget": 24, "seeds": 2, "options": {"popsize": 6}},
                           {"name": "polish", "method": "casadi", "polish": "cma-es", "budget": 3,
                            "options": {"starts": 1, "trust": 0.2, "surrogate": "free", "max_iter": 10}}],
            "analysis": {"bound": False, "sensitivity": False, "report": False, "own_budget": 12}}


def test_on_two_lanes_a_polish_runs_once_from_its_source_and_gives_the_one_job_result(tmp_path):
    """A polish is made once its source's runs are in, from the row the source chose: one polish task on one or
    two lanes, the same journal, and the same result (times aside)."""
    one = run_study(_write(tmp_path, {**POLISHED, "n_jobs": 1}, "one.yaml"), quiet=True, out=tmp_path / "one")
    two = run_study(_write(tmp_path, POLISHED, "two.yaml"), quiet=True, out=tmp_path / "two")
    for r in (one, two):
        assert [t.task for t in r.task_times["polish"]] == ["polish"]
    journal = tmp_path / "two" / "journal"
    assert sorted(p.name for p in journal.iterdir()) == ["cma-es#2.jsonl", "cma-es#3.jsonl", "polish.jsonl",
                                                          "study.json"]
    assert (journal / "polish.jsonl").read_text() == (tmp_path / "one" / "journal" / "polish.jsonl").read_text()
    skip = {"wall_time", "search_time", "phase_times", "task_times", "date", "wall_time_total", "file",
            "file_sha256", "optimizers", "n_jobs"}
    assert one.model_dump_json(exclude=skip) == two.model_dump_json(exclude=skip)
    for x, y in zip(one.optimizers, two.optimizers):
        assert x.model_dump_json(exclude={"wall_time", "runs"}) == y.model_dump_json(exclude={"wall_time", "runs"})


def test_the_literal_baseline_is_the_papers_rule_as_written_whatever_the_study_sets():
    """The baseline rows run the paper's rule (R_o 0.15 m, 0.05 m/s and 0.5 rad/s while avoiding, turning left):
    a study's own ``controller.avoidance`` (here the shipped one's stop-and-turn, u_avoid 0) is the start of its
    tuned rule, not the paper's; so the baseline's settings are ``smc-tune simulate``'s and one contact time
    holds everywhere."""
    from smc_tune.runtime.law import with_rule
    from smc_tune.runtime.records import ControllerSettings
    from smc_tune.study import load_study
    from smc_tune.study.steps import Run, baseline_rows
    from smc_tune.tuning.baseline import paper_rule

    rule = paper_rule()
    assert (rule["r_o"], rule["u_avoid"], rule["w_avoid"], rule["turn"], rule["wait"]) == (0.15, 0.05, 0.5, "left",
                                                                                             "off")
    st = load_study(Path(__file__).resolve().parent.parent / "studies" / "paper_circle.yaml")
    assert st.spec.sim_config().controller.avoidance.u_avoid == 0.0  # (the study's own starting rule)
    from dataclasses import replace

    lit, paper = with_rule(st.spec.sim_config().controller, rule), ControllerSettings()
    assert lit.avoidance.release_distance == paper.avoidance.release_distance == 0.15  # (None: R_o itself)
    assert replace(lit, avoidance=replace(lit.avoidance, release=None)) == paper
    rows = baseline_rows(Run(st, out=Path("/nonexistent"), resume=False, quiet=True))
    assert rows["baseline"].rule == rule and rows["ideal"].rule == rule
