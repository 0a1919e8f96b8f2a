"""The validation gate on what leaves, and re-checking an export from the command line."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from smc_tune.workflow import run_study

ROOT = Path(__file__).resolve().parent.parent

CLI = [sys.executable, "-m", "smc_tune.cli"]
FAM = {"base": "paper_circle", "obstacles": {"count": [2, 2], "size": [0.1, 0.1], "lateral": [-0.03, 0.03]},
       "plant": {"cmd_latency": [0.0, 0.02]}}


def _run(tmp_path, data, name="s.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "res"
    return run_study(p, quiet=True, out=out), out


def test_a_best_that_fails_validation_is_not_exported_without_force(tmp_path):
    # Tuned on a point with no obstacle, judged on the paper's boxes: the literal rule collides there.
    data = {"name": "gate", "n_jobs": 1, "config": {"profile": "ideal"},
            "sets": {"train": {"scenarios": ["point_regulation"]}, "validation": {"scenarios": ["paper_circle"]}},
            "optimizers": [{"method": "cma-es", "budget": 12, "options": {"popsize": 6}}],
            "analysis": {"bound": False, "sensitivity": False, "traces": False}}
    s, out = _run(tmp_path, data)
    o = s.optimizers[0]
    assert o.feasible  # feasible on what it was tuned on ...
    (v,) = o.validation.values()
    assert v.collisions == "1/1" and not o.gate.passed  # ... and not on validation
    assert s.best is None and not (out / "gains.yaml").exists()
    proc = subprocess.run(CLI + ["export", str(out)], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "no result passes the validation set, so nothing is exported" in proc.stderr
    assert "collision on paper_circle" in proc.stderr and "--force" in proc.stderr
    proc = subprocess.run(CLI + ["export", str(out), "--optimizer", "cma-es"], capture_output=True, text=True)
    assert proc.returncode == 2 and "cma-es fails the validation set" in proc.stderr
    assert not (out / "gains.yaml").exists()
    proc = subprocess.run(CLI + ["export", str(out), "--force"], capture_output=True, text=True)
    assert proc.returncode == 0
    text = (out / "gains.yaml").read_text()
    assert "# gate: FAILS validation, exported with --force" in text and "# validation_contacts: paper_circle 1/1" in text
    # The summary table says it for every row, as k/N.
    table = subprocess.run(CLI + ["validate", str(tmp_path / "s.yaml")], capture_output=True, text=True)
    assert table.returncode == 0 and "1 training, 1 validation and 0 test case(s)" in table.stdout


@pytest.fixture(scope="module")
def family_study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fam")
    data = {"name": "famgate", "n_jobs": 2, "config": {"profile": "ideal"}, "families": {"boxes": FAM},
            "sets": {"train": {"family": "boxes", "n": 2, "seed": 1}, "validation": {"family": "boxes", "n": 3, "seed": 2},
                     "test": [{"family": "boxes", "n": 4, "seed": 3}, {"scenarios": ["paper_circle_free"]}]},
            "objective": {"min_clearance": 0.0},
            "search": {"rule": {"r_o": [0.2, 0.5], "w_avoid": [0.5, 2.0]},
                       "variants": [{"name": "left", "turn": "left"}, {"name": "away", "turn": "away"}]},
            "optimizers": [{"method": "cma-es", "budget": 24, "seeds": 2, "tune_rule": True,
                            "options": {"popsize": 6, "restarts": 1, "stagnation": 0.05}}],
            "analysis": {"bound": False, "sensitivity": False, "overlay": 2, "bootstrap": 200}}
    s, out = _run(tmp, data)
    return s, out


def test_runs_cover_seeds_and_variants_and_the_shown_one_is_chosen_on_validation(family_study):
    s, out = family_study
    o = s.optimizers[0]
    assert sorted(r.name for r in o.runs) == ["cma-es[away]#0", "cma-es[away]#1", "cma-es[left]#0",
                                                     "cma-es[left]#1"]
    assert {r.rule["turn"] for r in o.runs} == {"left", "away"}
    passing = [r for r in o.runs if r.gate.passed]
    if passing:
        vj = {r.name: sum(p.objective for p in r.validation.values()) for r in passing}
        assert o.run == min(vj, key=vj.get)
    assert o.spread.n_runs == 4
    (tp, fp) = o.test.values()
    assert tp.n_cases == 4 and fp.case_names == ["paper_circle_free"]
    assert "family_overlay.png" in (out / "report.md").read_text()


def test_simulate_gains_file_reproduces_the_summary_and_check_says_whether_it_holds(family_study):
    s, out = family_study
    if not (out / "gains.yaml").exists():
        subprocess.run(CLI + ["export", str(out), "--force"], check=True, capture_output=True)
    proc = subprocess.run(CLI + ["simulate", "--gains-file", str(out / "gains.yaml"), "--scenario",
                                 "paper_circle_free", "--profile", "ideal", "--json"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    shown = s.row(s.best or s.optimizers[0].name)
    ise = shown.test["paper_circle_free"].cases["ise"][0]
    assert json.loads(proc.stdout)["ise"] == pytest.approx(ise, rel=1e-12)
    # A fresh family set: check's verdict agrees with the contacts simulate --family counts.
    fam = subprocess.run(CLI + ["simulate", "--gains-file", str(out / "gains.yaml"), "--family", str(out),
                                "--n", "6", "--seed", "1003", "--profile", "ideal", "--json"],
                         capture_output=True, text=True)
    assert fam.returncode == 0, fam.stderr
    n_col = json.loads(fam.stdout)["n_collided"]
    chk = subprocess.run(CLI + ["check", str(out), "--n", "6"], capture_output=True, text=True)
    assert chk.returncode == (0 if n_col == 0 else 1), chk.stdout + chk.stderr
    assert ("HOLDS" if n_col == 0 else "DOES NOT HOLD") in chk.stdout
    assert f"contacts {n_col}/6" in chk.stdout and "seed 1003" in chk.stdout
    bad = subprocess.run(CLI + ["check", str(out), "--seed", "2"], capture_output=True, text=True)
    assert bad.returncode == 2 and "one the study's sets used" in bad.stderr


def test_check_on_another_set_up_uses_its_plant_and_lidar_and_no_family_plant_draws(monkeypatch):
    """``check --profile gazebo``: every fresh member runs on the gazebo plant itself (the family's layouts, none
    of its plant variations) with the gazebo LiDAR, and the verdict names the set-up."""
    from smc_tune.model.plant import load_lidar, load_profile
    from smc_tune.results import check

    seen = {}
    real = check.simulate_cases

    def spy(gains, settings, cases, config, seed=0, desc=None):
        seen.update(cases=cases, config=config)
        return real(gains, settings, cases, config, seed=seed, desc=desc)

    monkeypatch.setattr(check, "simulate_cases", spy)
    res, _ = check.check_result(ROOT / "results" / "paper_circle", n=3, profile="gazebo")
    assert len(seen["cases"]) == 3 and all(c.plant == load_profile("gazebo") for c in seen["cases"])
    assert seen["config"].lidar == load_lidar("gazebo") and seen["config"].plant == load_profile("gazebo")
    assert res.profile == "gazebo" and "on the gazebo plant" in res.text(0.02, 0.05)
    plain, _ = check.check_result(ROOT / "results" / "paper_circle", n=3)
    assert plain.profile == "" and "plant" not in plain.text(0.02, 0.05).split("(seed")[0]


def test_paired_draws_are_the_same_draws_for_both_and_their_verdict_is_counted_from_them():
    """Draw i of both controllers is the run keyed ``draw_keys(scenario, n)[i]`` (its content key, then
    ``case_key(content key, i)``) under the seed: each ISE equals an independent
    one-case simulation with that key; wins, the mean ratio and its interval are counted from those numbers; a
    controller against itself ties on every draw (0 wins, ratio 1 exactly)."""
    from smc_tune.model.family import case_key
    from smc_tune.model.plant import load_profile
    from smc_tune.model.scenario import load_scenario, scenario_key
    from smc_tune.study.draws import paired_draws
    from smc_tune.runtime.params import load_gains
    from smc_tune.runtime.records import ControllerSettings
    from smc_tune.sim import SimConfig, simulate
    from smc_tune.tuning.baseline import paper_gains

    g, cs = load_gains(ROOT / "results" / "paper_circle" / "gains.yaml", with_settings=True)
    sc, cfg, n, seed = load_scenario("point_regulation"), SimConfig(plant=load_profile("burger")), 5, 3
    v = paired_draws(g, cs, sc, cfg, n, seed)
    keys = [scenario_key(sc)] + [case_key(scenario_key(sc), i) for i in range(1, n)]
    for i in range(n):
        one = simulate([g.as_array()], [sc], SimConfig(plant=cfg.plant, controller=cs), seed=seed,
                       keys=[keys[i]])
        base = simulate([paper_gains().as_array()], [sc], SimConfig(plant=cfg.plant, controller=ControllerSettings()),
                        seed=seed, keys=[keys[i]])
        assert v.ise[i] == one.metrics["ise"][0, 0] and v.base_ise[i] == base.metrics["ise"][0, 0]
    assert np.ptp(v.base_ise) > 0  # (the burger plant's slip and noise move the ISE from draw to draw)
    assert v.wins == int(np.sum(v.ise < v.base_ise)) and v.mean_ratio == pytest.approx(v.ise.mean() / v.base_ise.mean())
    lo, hi = v.ratio_ci95
    assert lo <= v.mean_ratio <= hi
    same = paired_draws(paper_gains(), ControllerSettings(), sc, cfg, n, seed)
    assert same.wins == 0 and same.mean_ratio == 1.0 and same.ratio_ci95 == (1.0, 1.0)
    assert "wins 0/5" in same.text() and same.to_dict()["draws"] == 5


def test_the_summary_holds_the_export_against_the_paper_over_paired_draws_as_simulate_gives_them(tmp_path):
    """``analysis.draws``: each obstacle-free held-out case once, N draws on the burger plant; the numbers are
    those of ``smc-tune simulate --gains-file gains.yaml --draws N`` on the same case and seed, to the bit; the
    report shows them."""
    data = {"name": "draws", "n_jobs": 1, "seed": 4,
            "sets": {"train": {"scenarios": ["point_regulation"]}, "validation": {"scenarios": ["paper_circle_free"]},
                     "test": {"scenarios": ["point_regulation"]}},
            "optimizers": [{"method": "cma-es", "budget": 12, "options": {"popsize": 6}}],
            "analysis": {"bound": False, "sensitivity": False, "traces": False, "draws": 5}}
    s, out = _run(tmp_path, data)
    assert s.best is not None and (out / "gains.yaml").exists()
    assert [(d.scenario, d.set, d.draws, d.seed) for d in s.draws] == [("paper_circle_free", "validation", 5, 4),
                                                                       ("point_regulation", "test", 5, 4)]
    for d in s.draws:
        proc = subprocess.run(CLI + ["simulate", "--gains-file", str(out / "gains.yaml"), "--scenario", d.scenario,
                                     "--draws", "5", "--seed", "4", "--json"], capture_output=True, text=True,
                              check=True)
        js = json.loads(proc.stdout)
        assert js["ise"] == d.ise and js["paper_ise"] == d.paper_ise and js["wins"] == d.wins
        assert np.ptp(d.paper_ise) > 0  # (five different draws)
    assert "## Free paths over paired draws" in (out / "report.md").read_text()
