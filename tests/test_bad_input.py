"""A corpus of malformed studies, scenarios, gains files and --gains strings.

Each must end in one message that names what is wrong (the field, and its line where there is a file),
exit code 2, no traceback, nothing written, within 5 s: ``validate`` rejects everything a run would.
"""

import copy
import os
import re
import time
from pathlib import Path

import pytest
import yaml

from smc_tune.cli import main
from smc_tune.errors import InputError

ROOT = Path(__file__).parent.parent
BASE = {"name": "tiny", "seed": 1, "n_jobs": 1, "config": {"profile": "ideal"},
        "sets": {"train": {"scenarios": ["point_regulation"]}, "test": {"scenarios": ["paper_circle_free"]}},
        "families": {"fam": {"base": "paper_circle", "obstacles": {"count": [1, 2]}}},
        "search": {"rule": {"r_o": [0.12, 0.4]}},
        "optimizers": [{"method": "cma-es", "budget": 24, "tune_rule": True, "options": {"popsize": 6}}],
        "sweeps": [{"name": "g", "kind": "grid", "params": {"lambda_p": [0.5, 2]}, "n": 3}]}


def _set(d, path, value):
    d = copy.deepcopy(d)
    cur = d
    keys = path.split(".")
    for k in keys[:-1]:
        k = int(k) if isinstance(cur, list) else k
        cur = cur[k]
    last = int(keys[-1]) if isinstance(cur, list) else keys[-1]
    if value is DELETE:
        del cur[last]
    else:
        cur[last] = value
    return d


DELETE = object()
NAN, INF = float("nan"), float("inf")

#: (label, field path, value, words the message must hold)
STUDIES = [
    ("no name", "name", DELETE, "name"),
    ("name with a space", "name", "my study", "name"),
    ("name of 5000 characters", "name", "a" * 5000, "name"),
    ("seed true", "seed", True, "seed"),
    ("negative seed", "seed", -1, "seed"),
    ("seed 2**70", "seed", 2 ** 70, "seed"),
    ("seed a string", "seed", "abc", "seed"),
    ("n_jobs 0", "n_jobs", 0, "n_jobs"),
    ("n_jobs 1.5", "n_jobs", 1.5, "n_jobs"),
    ("unknown backend", "backend", "spark", "backend"),
    ("typo in a key", "optimisers", [], "optimisers"),
    ("no optimizers", "optimizers", [], "optimizers"),
    ("optimizers missing", "optimizers", DELETE, "optimizers"),
    ("unknown method", "optimizers.0.method", "bfgs", "unknown optimizer"),
    ("budget 0", "optimizers.0.budget", 0, "budget"),
    ("budget NaN", "optimizers.0.budget", NAN, "budget"),
    ("budget true", "optimizers.0.budget", True, "budget"),
    ("unknown option", "optimizers.0.options", {"popsize": 6, "foo": 1}, "foo"),
    ("negative popsize", "optimizers.0.options", {"popsize": -3}, "popsize"),
    ("seeds 0", "optimizers.0.seeds", 0, "seeds"),
    ("seeds 1000", "optimizers.0.seeds", 1000, "seeds"),
    ("optimizer seed -5", "optimizers.0.seed", -5, "seed"),
    ("duplicate optimizers", "optimizers", [{"method": "cma-es"}, {"method": "cma-es"}], "unique"),
    ("tune_rule without rule", "search.rule", {}, "tune_rule"),
    ("unknown variant", "optimizers.0.variants", ["nope"], "unknown variant"),
    ("mixed without variants", "optimizers.0.mixed", True, "mixed: true needs variants"),
    ("mixed nelder-mead", "optimizers", [{"method": "nelder-mead", "tune_rule": True, "mixed": True}],
     "mixed: true needs method: cma-es"),
    ("unknown cost", "objective", {"cost": "ise2"}, "cost"),
    ("NaN weight", "objective", {"weights": {"effort": NAN}}, "weights"),
    ("string weight", "objective", {"weights": {"effort": "a lot"}}, "weights"),
    ("unknown weight", "objective", {"weights": {"speed": 1.0}}, "speed"),
    ("negative min_clearance", "objective", {"min_clearance": -0.1}, "min_clearance"),
    ("infinite min_clearance", "objective", {"min_clearance": INF}, "min_clearance"),
    ("epsilon 2", "objective", {"epsilon": 2.0}, "epsilon"),
    ("unknown aggregate", "objective", {"aggregate": "median"}, "aggregate"),
    ("quantile 1.5", "objective", {"clearance_quantile": 1.5}, "clearance_quantile"),
    ("search_tighten 1", "objective", {"search_tighten": 1.0}, "search_tighten"),
    ("own_budget 0", "analysis", {"own_budget": 0}, "own_budget"),
    ("inverted bounds", "search.bounds", {"lambda_p": [2, 1], "lambda_i": [0.01, 1], "lambda_d": [1e-7, 1],
                                          "k": [1e-4, 0.5]}, "inverted"),
    ("zero lower bound", "search.bounds", {"lambda_p": [0, 1], "lambda_i": [0.01, 1], "lambda_d": [1e-7, 1],
                                           "k": [1e-4, 0.5]}, "lower bound"),
    ("bounds missing k", "search.bounds", {"lambda_p": [0.1, 1], "lambda_i": [0.01, 1], "lambda_d": [1e-7, 1]},
     "missing"),
    ("unknown gain", "search.bounds", {"lambda_p": [0.1, 1], "lambda_i": [0.01, 1], "lambda_d": [1e-7, 1],
                                       "k": [1e-4, 0.5], "lambda_x": [1, 2]}, "lambda_x"),
    ("NaN bound", "search.bounds", {"lambda_p": [NAN, 1], "lambda_i": [0.01, 1], "lambda_d": [1e-7, 1],
                                    "k": [1e-4, 0.5]}, "bounds"),
    ("no point meets the root condition", "search.bounds",
     {"lambda_p": [0.01, 0.02], "lambda_i": [5, 10], "lambda_d": [0.5, 1], "k": [1e-4, 0.5]}, "root condition"),
    ("root_margin 1.5", "search.root_margin", 1.5, "root_margin"),
    ("discrete_margin 1", "search.discrete_margin", 1.0, "discrete_margin"),
    ("no point meets the sampled loop's condition", "search",
     {"bounds": {"lambda_p": [0.05, 0.1], "lambda_i": [0.005, 1], "lambda_d": [0.01, 0.02], "k": [1e-4, 0.5]},
      "discrete_margin": 0.5}, "sampled loop"),
    ("negative r_o bound", "search.rule", {"r_o": [-0.1, 0.3]}, "r_o"),
    ("unknown rule setting", "search.rule", {"speed": [0, 1]}, "speed"),
    ("duplicate variants", "search.variants", [{"name": "a"}, {"name": "a"}], "unique"),
    ("sweep of 1e16 points", "sweeps.0", {"name": "g", "kind": "grid", "n": 10000,
                                          "params": {"lambda_p": [0.5, 2], "lambda_i": [0.1, 1],
                                                     "lambda_d": [1e-6, 1e-3], "k": [1e-3, 0.1]}}, "points"),
    ("unknown sweep kind", "sweeps.0.kind", "sobol", "kind"),
    ("sweep without params", "sweeps.0.params", {}, "at least one gain"),
    ("sweep name with a space", "sweeps.0.name", "a b", "name"),
    ("unknown profile", "config.profile", "waffle", "unknown plant profile"),
    ("unknown plant field", "config.plant", {"latency": 0.1}, "latency"),
    ("NaN latency", "config.plant", {"cmd_latency": NAN}, "cmd_latency"),
    ("latency of 5 s", "config.plant", {"cmd_latency": 5.0}, "cmd_latency"),
    ("control rate 1e6", "config.controller", {"control_rate": 1.0e6}, "steps"),
    ("control rate 7 Hz", "config", {"profile": "burger", "controller": {"control_rate": 7.0}}, "multiple"),
    ("unknown switching function", "config.controller", {"sig": "relay"}, "sig"),
    ("zero track", "config.robot", {"track": 0.0}, "track"),
    ("range_min beyond range_max", "config.lidar", {"range_min": 5.0}, "range_min"),
    ("no training set", "sets", {"test": {"scenarios": ["paper_circle_free"]}}, "train"),
    ("unknown scenario", "sets.train", {"scenarios": ["mars"]}, "mars"),
    ("unknown family", "sets.train", {"family": "nope", "n": 3, "seed": 1}, "unknown family"),
    ("unknown family base", "families.fam.base", "nowhere", "nowhere"),
    ("a seed shared by two sets", "sets", {"train": {"family": "fam", "n": 2, "seed": 1},
                                           "test": {"family": "fam", "n": 2, "seed": 1}}, "disjoint"),
    ("family of 0 members", "sets.train", {"family": "fam", "n": 0, "seed": 1}, "n"),
    ("inverted obstacle count", "families.fam.obstacles", {"count": [3, 2]}, "count"),
    ("unknown family plant field", "families.fam.plant", {"latency": [0, 1]}, "latency"),
    ("structural family plant field", "families.fam.plant", {"scan_rolling": {"choice": [True, False]}},
     "scan_rolling"),
    ("baseline breaks the root condition", "baseline", [1.0, 10.0, 10.0, 0.1], "root condition"),
    ("negative start", "start", [-1.0, 0.5, 1e-6, 0.01], "start"),
    ("negative bootstrap", "analysis", {"bootstrap": -1}, "bootstrap"),
    ("overlay 1000", "analysis", {"overlay": 1000}, "overlay"),
    ("a string for a mapping", "search", "fast", "search"),
    ("seed 1.5", "seed", 1.5, "seed"),
    # What validate once passed and the run then failed on (issue 22):
    ("u_avoid bound beyond u_max", "search.rule", {"r_o": [0.12, 0.4], "u_avoid": [0.0, 5.0]}, "u_max"),
    ("w_avoid bound beyond w_max", "search.rule", {"w_avoid": [0.1, 10.0]}, "w_max"),
    ("r_o bound beyond the LiDAR", "search.rule", {"r_o": [0.12, 9.0]}, "range_max"),
    ("wait_rate bound beyond 1", "search.rule", {"wait_rate": [0.1, 2.0]}, "wait_rate"),
    ("Nelder-Mead step 1e6", "optimizers", [{"method": "nelder-mead", "budget": 6, "options": {"step": 1e6}}],
     "step"),
    ("CMA-ES sigma0 1e6", "optimizers.0.options", {"sigma0": 1e6}, "sigma0"),
    ("a sweep over [1e-300, 1e300]", "sweeps.0.params", {"lambda_p": [1e-300, 1e300]}, "lambda_p"),
    ("gain bounds to 1e300", "search.bounds", {"lambda_p": [0.05, 1e300], "lambda_i": [0.005, 10.0],
                                               "lambda_d": [1e-7, 1.0], "k": [1e-4, 0.5]}, "lambda_p"),
    ("a Dask address that is none", "dask_scheduler", "not a url", "dask_scheduler"),
    ("a Dask address without backend dask", "dask_scheduler", "tcp://10.0.0.5:8786", "backend"),
    ("a family name of 300 characters", "families", {"x" * 300: {"base": "paper_circle"}}, "64"),
    ("a control rate the ideal baseline cannot take", "config", {"profile": "PROFILE120"}, "ideal plant"),
    ("a string among a plant field's choices", "families.fam.plant", {"cmd_latency": {"choice": [0.1, "fast"]}},
     "choice 'fast' is not a number"),
    ("a number among the limit sets", "families.fam.plant", {"limits": {"choice": ["spec", 3.0]}}, "limits"),
    ("a family plant field of no known form", "families.fam.plant", {"cmd_latency": "fast"},
     "cmd_latency: a variation is [lo, hi]"),
]


@pytest.mark.parametrize("label,path,value,needle", STUDIES, ids=[s[0] for s in STUDIES])
def test_a_malformed_study_is_one_message_naming_the_field(tmp_path, capsys, label, path, value, needle):
    """``validate`` refuses it, and a run refuses it with the same message, writing nothing: validate's verdict
    is the run's."""
    if value == {"profile": "PROFILE120"}:
        # A profile on a 120 Hz grid and a 12 Hz controller: fine there, but the baseline is also scored on the
        # ideal plant, whose grid is the control rate, and 12 Hz does not hold its 5 Hz scans.
        prof = yaml.safe_load((ROOT / "smc_tune/model/profiles/burger.yaml").read_text())
        prof.update(name="p120", plant={**prof["plant"], "physics_rate": 120.0})
        (tmp_path / "p120.yaml").write_text(yaml.safe_dump(prof))
        value = {"profile": str(tmp_path / "p120.yaml"), "controller": {"control_rate": 12.0}}
    data = _set(BASE, path, value)
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False, width=10**9) if not isinstance(data, str) else data)
    before = set(os.listdir(tmp_path))
    t0 = time.perf_counter()
    code = main(["validate", str(p)])
    took = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert code == 2, f"{label}: accepted"
    assert err.startswith("smc-tune: error: ") and err.count("\n") == 1, err
    assert needle in err, err
    assert "Traceback" not in err and "np.float64" not in err and "tuple[" not in err, err
    assert len(err) < 600, err
    assert set(os.listdir(tmp_path)) == before
    assert took < 5.0
    assert main([str(p), "--quiet", "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == err
    assert set(os.listdir(tmp_path)) == before


RAW = [
    ("not a mapping", "- a\n- b\n", "mapping"),
    ("invalid YAML", "name: [unclosed\n", "not valid YAML"),
    ("empty file", "", "mapping"),
    ("deeply nested description", "name: x\ndescription: " + "[" * 20000 + "]" * 20000 + "\n", "nest"),
    # (libyaml's composer recurses in C: half a million levels would overflow its stack, not raise)
    ("nested half a million deep", "name: x\ndescription: " + "[" * 450_000 + "]" * 450_000 + "\n", "nest"),
    ("nested in blocks", "name: x\ndescription:\n" + "".join("  " * i + f"k{i}:\n" for i in range(80)), "nest"),
    ("many unknown keys", "name: x\n" + "".join(f"k{i}: {i}\n" for i in range(200_000)), "MB"),
    ("a FIFO", None, "regular file"),
    ("a folder", "DIR", "folder"),
]


@pytest.mark.parametrize("label,text,needle", RAW, ids=[r[0] for r in RAW])
def test_a_study_file_that_is_not_a_study_is_refused_fast(tmp_path, capsys, label, text, needle):
    p = tmp_path / "s.yaml"
    if text is None:
        os.mkfifo(p)
    elif text == "DIR":
        p.mkdir()
    else:
        p.write_text(text)
    t0 = time.perf_counter()
    code = main(["validate", str(p)])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and err.count("\n") == 1, err
    assert time.perf_counter() - t0 < 5.0


SCENARIO = {"name": "s", "duration": 10.0, "settle_time": 5.0, "start": {"x": 0.0, "y": 0.0, "psi": 0.0},
            "reference": {"kind": "circle", "center": [0.5, 0.5], "radius": 0.5, "omega": 0.1, "phase": 0.0},
            "obstacles": [{"kind": "box", "center": [1.0, 0.5], "size": [0.1, 0.1], "yaw": 0.0}]}
SCENARIOS = [
    ("no duration", "duration", DELETE, "duration"),
    ("negative duration", "duration", -1.0, "duration"),
    ("NaN duration", "duration", NAN, "duration"),
    ("a year long", "duration", 3.2e7, "duration"),
    ("unknown reference", "reference", {"kind": "spiral"}, "reference"),
    ("negative radius", "reference.radius", -0.5, "radius"),
    ("infinite omega", "reference.omega", INF, "omega"),
    ("short centre", "reference.center", [1.0], "center"),
    ("zero-size box", "obstacles.0.size", [0.0, 0.1], "size"),
    ("unknown obstacle kind", "obstacles.0.kind", "triangle", "kind"),
    ("NaN yaw", "obstacles.0.yaw", NAN, "yaw"),
    ("NaN start heading", "start.psi", NAN, "psi"),
    ("start x a word", "start.x", "zero", "start.x"),
    ("unknown key", "colour", "red", "colour"),
    ("unknown reference key", "reference.spin", 1.0, "spin"),
    ("zero-radius cylinder", "obstacles", [{"kind": "circle", "center": [1, 1], "radius": 0.0}], "radius"),
    ("negative random count", "random_obstacles", {"count": -1, "seed": 1}, "count"),
    ("duration true", "duration", True, "duration"),
]


@pytest.mark.parametrize("label,path,value,needle", SCENARIOS, ids=[s[0] for s in SCENARIOS])
def test_a_malformed_scenario_is_one_message(tmp_path, capsys, label, path, value, needle):
    p = tmp_path / "sc.yaml"
    p.write_text(yaml.safe_dump(_set(SCENARIO, path, value), sort_keys=False))
    code = main(["simulate", "--scenario", str(p), "--profile", "ideal"])
    out, err = capsys.readouterr()
    assert code == 2 and needle in err and err.count("\n") == 1 and not out, err
    assert "Traceback" not in err


GAINS_FILE = (ROOT / "results" / "paper_circle" / "gains.yaml").read_text()


def _gains_with(line_key, value):
    lines = GAINS_FILE.splitlines()
    for i, l in enumerate(lines):
        if l.strip().startswith(f"{line_key}:"):
            ind = l[: len(l) - len(l.lstrip())]
            lines[i] = f"{ind}{line_key}: {value}" if value is not DELETE else ""
            return "\n".join(lines) + "\n"
    raise AssertionError(line_key)


GAINS_FILES = [
    ("gain as a string", _gains_with("lambda_p", "'fast'"), "lambda_p"),
    ("missing k", _gains_with("k", DELETE), "missing parameter"),
    ("integer double", _gains_with("lambda_p", "1"), "decimal point"),
    ("NaN control rate", _gains_with("control_rate", ".nan"), "control_rate"),
    ("NaN r_o", _gains_with("r_o", ".nan"), "r_o"),
    ("negative u_avoid", _gains_with("u_avoid", "-0.1"), "u_avoid"),
    ("infinite w_avoid", _gains_with("w_avoid", ".inf"), "w_avoid"),
    ("unknown switching function", _gains_with("sig", "relay"), "sig"),
    ("gain of 1e300", _gains_with("lambda_i", "1.0e+300"), "lambda_i"),
    ("two nodes", GAINS_FILE + "other:\n  ros__parameters: {}\n", "one node"),
    ("not YAML", "a: [b\n", "not valid YAML"),
    ("truncated JSON", None, "gains JSON"),
]


@pytest.mark.parametrize("label,text,needle", GAINS_FILES, ids=[g[0] for g in GAINS_FILES])
def test_a_malformed_gains_file_is_one_message(tmp_path, capsys, label, text, needle):
    if text is None:
        p = tmp_path / "g.json"
        p.write_text('{"parameters": {"lambda_p": 1.0')
    else:
        p = tmp_path / "g.yaml"
        p.write_text(text)
    code = main(["simulate", "--gains-file", str(p), "--scenario", "point_regulation", "--profile", "ideal"])
    out, err = capsys.readouterr()
    assert code == 2 and needle in err and err.count("\n") == 1 and not out, err


GAIN_STRINGS = [("1,,0.5,1e-6,0.01", "empty"), ("1e300,0.5,1e-6,0.01", "at most"),
                ("nan,0.5,1e-6,0.01", "finite"), ("1,0.5,1e-6", "4 comma-separated"), ("a,b,c,d", "numbers")]


@pytest.mark.parametrize("text,needle", GAIN_STRINGS)
def test_a_malformed_gains_string_is_one_message(capsys, text, needle):
    code = main(["simulate", "--gains", text, "--scenario", "point_regulation", "--profile", "ideal"])
    out, err = capsys.readouterr()
    assert code == 2 and needle in err and err.count("\n") == 1 and not out, err


def test_a_sweep_too_large_for_memory_and_a_file_of_too_many_keys_are_refused(tmp_path, capsys):
    data = _set(BASE, "sweeps.0", {"name": "g", "kind": "grid", "n": 1000,
                                   "params": {"lambda_p": [0.5, 2], "lambda_i": [0.1, 1]}})  # 1e6 points
    data = _set(data, "sets.train", {"scenarios": ["point_regulation"] * 1 + ["paper_circle_free", "figure_eight"]})
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err
    assert "GiB at once" in err and "sweeps.0.n" in err
    p.write_text("name: x\n" + "".join(f"k{i}: {i}\n" for i in range(20_000)))  # 0.2 MB, 20,000 keys
    t0 = time.perf_counter()
    assert main(["validate", str(p)]) == 2
    assert "20,001 keys" in capsys.readouterr().err and time.perf_counter() - t0 < 5.0


def test_the_nesting_limit_is_exact():
    from smc_tune.files import MAX_DEPTH, load_yaml

    def flow(d):
        return "a: " + "[" * (d - 1) + "]" * (d - 1) + "\n"  # the top mapping is one level

    assert load_yaml("ok.yaml", flow(MAX_DEPTH))[1]["a"] is not None
    with pytest.raises(InputError, match=f"nesting limit of {MAX_DEPTH}"):
        load_yaml("deep.yaml", flow(MAX_DEPTH + 1))


_LAUGHS = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join([f'*{chr(97 + i)}'] * 9)}]\n" for i in range(8))


@pytest.mark.parametrize("text", [_LAUGHS, "a: &a [*a]\n"], ids=["billion-laughs", "self-reference"])
@pytest.mark.parametrize("where", ["study", "scenario", "profile", "gains", "bag"])
def test_yaml_aliases_are_refused_at_once_everywhere_a_file_is_read(tmp_path, capsys, text, where):
    """A kilobyte of nested aliases expands to 387 million nodes, and ``a: &a [*a]`` without end: every reader of
    an input file refuses an alias from the parser's events, before anything is built (one message, exit 2)."""
    from smc_tune.cli import main

    p = tmp_path / f"{where}.yaml"
    p.write_text(text)
    args = {"study": ["validate", str(p)], "scenario": ["simulate", "--scenario", str(p)],
            "profile": ["simulate", "--profile", str(p)], "gains": ["simulate", "--gains-file", str(p)]}
    if where == "bag":
        bag = tmp_path / "bag"
        bag.mkdir()
        (bag / "metadata.yaml").write_text(text)
        from smc_tune.recordings.bag import read_bag

        with pytest.raises(InputError, match="aliases"):
            read_bag(bag)
    else:
        assert main(args[where]) == 2
        err = capsys.readouterr().err
        assert "YAML aliases (*a) are not read" in err and "Traceback" not in err


@pytest.mark.parametrize("name,text,needle", [
    ("g.yaml", "/**:\n  ros__parameters: [1, 2]\n", "ros__parameters must be a mapping"),
    ("g.json", '{"parameters": [1, 2]}', "'parameters' must be a mapping"),
    ("g.json", '{"parameters": "lambda_p"}', "'parameters' must be a mapping"),
    ("g.json", "[" * 100_000 + "]" * 100_000, "not an smc_tune gains JSON file"),
    ("g.yaml", "/**:\n  ros__parameters:\n    a: " + "[" * 2000 + "]" * 2000 + "\n", "nest"),
])
def test_a_gains_file_of_the_wrong_shape_is_one_message(tmp_path, capsys, name, text, needle):
    from smc_tune.cli import main
    from smc_tune.runtime.params import load_gains

    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError, match=re.escape(needle)):
        load_gains(p)
    assert main(["simulate", "--gains-file", str(p)]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


@pytest.mark.parametrize("args", [["check", "results/paper_circle", "--seed", "-1"], ["calibrate", "x", "--seed", "-1"],
                                  ["simulate", "--seed", str(2**26)], ["record", "--out", "b", "--seed", "1e9"]])
def test_a_seed_out_of_range_is_one_message_on_every_command(args, capsys):
    from smc_tune.cli import main

    with pytest.raises(SystemExit) as exc:
        main(args)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "argument --seed: must be a whole number in [0, 2**26)" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("node", ["", "a: b\nc", "1abc", "bad name", "a__b"])
def test_export_refuses_a_node_name_ros_would_not_take_and_writes_nothing(tmp_path, capsys, node):
    from smc_tune.cli import main

    out = tmp_path / "g.yaml"
    with pytest.raises(SystemExit) as exc:
        main(["export", str(Path(__file__).parent.parent / "results" / "paper_circle"), "--node", node,
              "--out", str(out)])
    assert exc.value.code == 2 and "not a ROS 2 node name" in capsys.readouterr().err and not out.exists()


def test_export_takes_a_namespaced_node_name_and_reads_it_back(tmp_path):
    from smc_tune.cli import main
    from smc_tune.runtime.params import read_parameters

    out = tmp_path / "g.yaml"
    assert main(["export", str(Path(__file__).parent.parent / "results" / "paper_circle"), "--node",
                 "/robot1/smc_controller", "--out", str(out)]) == 0
    assert read_parameters(out)["lambda_p"] > 0


@pytest.mark.parametrize("args,needle", [
    (["simulate", "--scenario", "point_regulation", "--profile", "ideal", "--rate", "1e7"], "physics steps"),
    (["record", "--scenario", "LONG", "--profile", "FAST", "--out", "OUT"], "physics steps"),
    (["export", "results/paper_circle", "--out", "a\nb.yaml"], "control character"),
    (["export", "results/paper_circle", "--out", ""], "empty"),
    (["export", "results/paper_circle", "--out", "x" * 300 + ".yaml"], "255"),
    (["simulate", "--scenario", "MANY"], "at most 64"),
])
def test_every_command_has_a_step_limit_an_obstacle_limit_and_checks_its_out(tmp_path, capsys, monkeypatch, args,
                                                                            needle):
    monkeypatch.chdir(ROOT)
    if "MANY" in args:
        many = {"name": "many", "duration": 30.0, "reference": {"kind": "point", "position": [1.0, 0.5]},
                "obstacles": [{"kind": "box", "center": [5 + 0.3 * i, 5.0], "size": [0.1, 0.1]} for i in range(65)]}
        (tmp_path / "many.yaml").write_text(yaml.safe_dump(many))
        args = [str(tmp_path / "many.yaml") if a == "MANY" else a for a in args]
    if "LONG" in args:  # an hour on a 1 kHz physics grid: 3.6 million steps
        long = {"name": "long", "duration": 3600.0, "reference": {"kind": "point", "position": [1.0, 0.5]},
                "settle_time": 1.0}
        (tmp_path / "long.yaml").write_text(yaml.safe_dump(long))
        prof = yaml.safe_load((ROOT / "smc_tune/model/profiles/burger.yaml").read_text())
        prof.update(name="fast", plant={**prof["plant"], "physics_rate": 1000.0, "control_jitter": 0.0005})
        (tmp_path / "fast.yaml").write_text(yaml.safe_dump(prof))
        args = [str(tmp_path / "long.yaml") if a == "LONG" else str(tmp_path / "fast.yaml") if a == "FAST" else a
                for a in args]
    args = [str(tmp_path / "bag") if a == "OUT" else a for a in args]
    before = sorted(os.listdir(ROOT / "results" / "paper_circle"))
    t0 = time.perf_counter()
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2 and needle in err and err.count("\n") == 1 and "Traceback" not in err, err
    assert "--rate" not in err or "--rate" in args
    assert time.perf_counter() - t0 < 5.0
    assert sorted(os.listdir(ROOT / "results" / "paper_circle")) == before and not (tmp_path / "bag").exists()
