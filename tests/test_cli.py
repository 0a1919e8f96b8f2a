import json
import subprocess
import sys
from pathlib import Path

import pytest

from smc_tune.cli import main


def test_simulate_json_prints_the_metrics(capsys):
    args = ["simulate", "--scenario", "paper_circle_free", "--gains", "1,0.5,1e-6,0.01", "--json"]
    assert main(args + ["--profile", "ideal"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["ise"] == pytest.approx(2.0207, rel=1e-3)  # the paper's reading
    assert row["collision_time"] is None
    assert main(args) == 0  # the default plant is the burger profile: latency, lag, limits cost tracking
    burger = json.loads(capsys.readouterr().out)
    assert burger["ise"] > row["ise"] and burger["ise_odom"] != burger["ise"]


def test_simulate_reports_a_contact_instead_of_a_score(capsys):
    assert main(["simulate", "--scenario", "paper_circle", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["collided"] == 1.0 and 19.5 < row["collision_time"] < 22.5
    assert row["ise"] is None and row["chattering"] is None


def test_simulate_table(capsys):
    # The numpy engine on the ideal plant (the burger profile's 100 Hz rolling scans are slow in numpy).
    assert main(["simulate", "--scenario", "point_regulation", "--engine", "numpy", "--profile", "ideal"]) == 0
    out = capsys.readouterr().out
    assert "ise" in out and "point_regulation" in out


@pytest.mark.parametrize("args,needle", [
    (["simulate", "--gains", "1,0.5,1"], "4 comma-separated"),
    (["simulate", "--gains", "1,0.5,10,0.1"], "root condition"),
    (["simulate", "--scenario", "nowhere"], "unknown scenario"),
    (["simulate", "--scenario", "missing/file.yaml"], "file not found"),
    (["simulate", "--rate", "7"], "whole multiple"),
    (["simulate", "--draws", "0"], "--draws must be at least 1"),
    (["check", "results/paper_circle", "--profile", "nosuch"], "unknown plant profile 'nosuch'"),
    (["simulate", "--scenario", "README.md"], "README.md:{line}: not valid YAML"),
])
def test_bad_input_is_one_message_and_exit_2(args, needle):
    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", *args], capture_output=True, text=True,
                          cwd=Path(__file__).parent.parent)
    assert proc.returncode == 2
    if "{line}" in needle:  # (the line PyYAML itself stops at, an independent reading of the file)
        needle = needle.format(line=_yaml_error_line(Path(__file__).parent.parent / "README.md"))
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1


def _yaml_error_line(path) -> int:
    import yaml

    try:
        yaml.safe_load(Path(path).read_text())
    except yaml.MarkedYAMLError as exc:
        return exc.problem_mark.line + 1
    raise AssertionError(f"{path} is valid YAML")


def test_help_everywhere():
    for args in ([], ["simulate"], ["scenarios"]):
        proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", *args, "--help"],
                              capture_output=True, text=True)
        assert proc.returncode == 0 and "usage" in proc.stdout


def test_the_study_bench_refuses_a_missing_study_file(capsys):
    from smc_tune.bench import main as bench_main

    with pytest.raises(SystemExit) as exc:
        bench_main(["study", "--studies", "no/such/study.yaml"])
    assert exc.value.code == 2 and "no such study file: no/such/study.yaml" in capsys.readouterr().err


@pytest.mark.parametrize("cold", [False, True])
def test_the_study_bench_times_both_settings_and_finds_the_same_results(tmp_path, cold):
    """n_jobs 1 and 2 alternate; the speed-up is the ratio of the walls, pair by pair too; with --cold each run
    is a new smc-tune process (its summary read from its folder)."""
    import io

    import yaml

    from smc_tune.bench import run_studies

    study = {"name": "benchy", "seed": 1, "config": {"profile": "ideal"},
             "scenarios": {"train": ["point_regulation"], "test": ["paper_circle_free"]},
             "optimizers": [{"method": "cma-es", "budget": 6, "options": {"popsize": 6}}],
             "analysis": {"bound": False, "sensitivity": False, "report": False, "traces": False}}
    p = tmp_path / "b.yaml"
    p.write_text(yaml.safe_dump(study))
    text = io.StringIO()
    (row,) = run_studies((str(p),), out=text, repeats=1, cold=cold, probe_rounds=int(cold), probe_seconds=0.3)
    assert row["cold"] is cold and row["identical"]
    assert len(row["cores"]) == (2 if cold else 0) and all(0.5 < r < 2.5 for r in row["cores"])
    assert ("the ceiling of the speed-up" in text.getvalue()) is cold
    assert len(row["runs_1"]) == len(row["runs_2"]) == 1 and min(row["runs_1"] + row["runs_2"]) > 0
    assert row["speedup"] == pytest.approx(row["wall_1"] / row["wall_2"]) == row["pair_speedups"][0]
    assert "identical results for n_jobs 1 and 2: True" in text.getvalue()
    assert ("new smc-tune process" in text.getvalue()) is cold


def test_the_cold_bench_compiles_only_missing_or_stale_bytecode_and_the_import_system_takes_it(tmp_path):
    """compile_bytecode writes the bytecode the import system looks for (its path, its source time), and only
    where it is missing or older than the source: run again, it compiles nothing."""
    import importlib.util
    import os

    from smc_tune.bench import compile_bytecode

    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("X = 1\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "mod.py").write_text("Y = 2\n")
    assert compile_bytecode(pkg) == (3, 0)
    assert compile_bytecode(pkg) == (0, 0)
    mod = pkg / "sub" / "mod.py"
    cached = importlib.util.cache_from_source(str(mod))
    head = open(cached, "rb").read(16)
    assert head[:4] == importlib.util.MAGIC_NUMBER and int.from_bytes(head[8:12], "little") == int(mod.stat().st_mtime)
    mod.write_text("Y = 3\n")
    os.utime(mod, (mod.stat().st_atime, mod.stat().st_mtime + 5))  # (a later edit)
    assert compile_bytecode(pkg) == (1, 0)
    code = ("import sys, importlib.util; sys.path.insert(0, sys.argv[1]); m = importlib.import_module('pkg.sub.mod'); "
            "print(m.Y, m.__cached__ == importlib.util.cache_from_source(m.__file__))")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["3", "True"]
    (pkg / "ro").mkdir()
    (pkg / "ro" / "mod.py").write_text("Z = 4\n")
    (pkg / "ro" / "__pycache__").write_text("")  # (where no bytecode can be written, even by root: counted)
    assert compile_bytecode(pkg) == (0, 1)


def test_every_command_explains_itself_with_an_example_and_the_main_help_gives_the_exit_codes(capsys):
    from smc_tune import __version__
    from smc_tune.cli import COMMANDS, _parser

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"smc-tune {__version__}"
    with pytest.raises(SystemExit):
        main(["--help"])
    top = capsys.readouterr().out
    assert all(f"  {c}" in top for c in ("0 ", "1 ", "2 ", "130", "143")) and "exit codes" in top
    ap = _parser()
    sub = next(a for a in ap._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)
    for name, p in sub.choices.items():
        with pytest.raises(SystemExit):
            main([name, "--help"])
        text = capsys.readouterr().out
        assert "example:\n  smc-tune" in text, name
        for act in p._actions:  # every option says what it is
            if act.option_strings and act.dest != "help":
                assert act.help, f"{name} {act.option_strings[0]} has no help"


def test_a_notebook_and_the_command_line_give_the_same_number(capsys):
    """The same call in Python and on the command line: the same default plant (burger), the same ISE."""
    from smc_tune.sim import DEFAULT_PROFILE, simulate

    assert main(["simulate", "--scenario", "paper_circle_free", "--gains", "1,0.5,1e-6,0.01", "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    api = simulate([[1.0, 0.5, 1e-6, 0.01]], ["paper_circle_free"]).row()
    assert DEFAULT_PROFILE == "burger" and api["ise"] == cli["ise"]


def test_simulate_family_reads_its_base_beside_the_family_file(tmp_path, monkeypatch, capsys):
    """A family file's ``base`` that is a relative scenario file is read beside the family file (as a study
    reads it), whatever the working folder: the same members as with the absolute path."""
    import shutil

    d = tmp_path / "mine"
    d.mkdir()
    shipped = Path(__file__).parent.parent / "studies" / "scenarios"
    shutil.copy(shipped / "line_free.yaml", d / "line.yaml")
    body = "start: {x: [-0.1, 0.1], psi: [-0.5, 0.5]}\n"
    (d / "rel.yaml").write_text("base: line.yaml\n" + body)
    (d / "abs.yaml").write_text(f"base: {d / 'line.yaml'}\n" + body)
    monkeypatch.chdir(tmp_path)
    got = []
    for f in ("rel.yaml", "abs.yaml"):
        assert main(["simulate", "--family", str(Path("mine") / f), "--n", "3", "--json", "--profile", "ideal"]) == 0
        got.append(json.loads(capsys.readouterr().out))
    assert got[0]["mean_ise"] == got[1]["mean_ise"] and got[0]["mean_ise"] > 0


def test_the_program_entry_returns_mains_code_and_freezes_the_collector(monkeypatch):
    """``smc-tune`` is cli.script: main's exit code, then gc.freeze (the exit skips the last full collections)."""
    import gc

    from smc_tune import cli

    monkeypatch.setattr(cli, "main", lambda argv=None: 7)
    try:
        assert cli.script() == 7
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()


def test_simulate_over_paired_draws_prints_the_verdict_and_its_json():
    """``--draws N``: the paper's gains against themselves tie on every draw (wins 0/N, ratio 1.000)."""
    root = Path(__file__).parent.parent
    txt = subprocess.run([sys.executable, "-m", "smc_tune.cli", "simulate", "--scenario", "point_regulation",
                          "--draws", "3"], capture_output=True, text=True, cwd=root, check=True).stdout
    assert "3 paired draws" in txt and "ratio 1.000 [95 % CI 1.000, 1.000]; wins 0/3" in txt
    js = json.loads(subprocess.run([sys.executable, "-m", "smc_tune.cli", "simulate", "--scenario",
                                    "point_regulation", "--draws", "3", "--json"], capture_output=True, text=True,
                                   cwd=root, check=True).stdout)
    assert (js["draws"], js["wins"], js["mean_ratio"], js["contacts"]) == (3, 0, 1.0, 0) and len(js["ise"]) == 3
