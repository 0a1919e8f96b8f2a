"""The typed result: one object from run_study and from load_result, one clear error for a folder that has none,
an older or foreign one, or one of the wrong shape; a flat table of rows x sets x parts."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from smc_tune.errors import InputError
from smc_tune.study.result import SCHEMA_VERSION, StudyResult, load_result

SHIPPED = Path(__file__).parent.parent / "results" / "paper_circle"
CLI = [sys.executable, "-m", "smc_tune.cli"]


def _folder(tmp_path, data) -> Path:
    out = tmp_path / "res"
    out.mkdir(exist_ok=True)
    (out / "summary.json").write_text(data if isinstance(data, str) else json.dumps(data))
    return out


@pytest.fixture(scope="module")
def shipped() -> dict:
    return json.loads((SHIPPED / "summary.json").read_text())


def test_the_shipped_result_reads_back_and_writes_the_same_file(tmp_path, shipped):
    r = load_result(SHIPPED)
    assert r.schema_version == SCHEMA_VERSION and r.best == shipped["best"]
    assert r.best_row is r.row(shipped["best"]) and r.best_row.gate.passed
    r.write(tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text()) == shipped  # (NaN written as null, as read)


def test_the_table_is_one_record_per_row_set_and_part(shipped):
    r = load_result(SHIPPED)
    table = r.table()
    want = sum(len(row.scores(s)) for row in r.rows() for s in ("train", "validation", "test"))
    assert len(table) == want
    rec = next(t for t in table if t["row"] == "baseline" and t["set"] == "test" and t["part"] == "paper_circle_free")
    part = shipped["baseline"]["test"]["paper_circle_free"]
    assert rec["mean"] == part["mean"] and rec["collisions"] == part["collisions"]
    assert rec["lambda_p"] == shipped["baseline"]["gains"]["lambda_p"]
    # plain values only: what pandas.DataFrame(records) takes as columns
    assert all(isinstance(v, (str, int, float, bool, type(None))) for t in table for v in t.values())


@pytest.mark.parametrize("edit,needle", [
    (lambda d: d.pop("schema_version"), "older smc_tune (result schema 1"),
    (lambda d: d.update(schema_version=1), "older smc_tune (result schema 1"),
    (lambda d: d.update(schema_version=SCHEMA_VERSION + 1), "another smc_tune"),
    (lambda d: d.pop("optimizers"), "optimizers: required field is missing"),
    (lambda d: d["baseline"].update(gains="fast"), "baseline.gains"),
    (lambda d: d.update(best=7), "best"),
])
def test_a_summary_of_another_version_or_shape_is_refused_in_one_line(tmp_path, shipped, edit, needle):
    data = json.loads(json.dumps(shipped))
    edit(data)
    out = _folder(tmp_path, data)
    with pytest.raises(InputError) as exc:
        load_result(out)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("text,needle", [("{}", "not an smc_tune study summary"), ("[]", "not an smc_tune study"),
                                         ('{"study": "x", "optim', "partial or damaged")])
def test_a_foreign_or_partial_summary_is_refused(tmp_path, text, needle):
    with pytest.raises(InputError, match=needle):
        load_result(_folder(tmp_path, text))


def test_a_folder_without_a_result_is_refused(tmp_path):
    with pytest.raises(InputError, match="no summary.json"):
        load_result(tmp_path)
    with pytest.raises(InputError, match="no such results folder"):
        load_result(tmp_path / "nowhere")


@pytest.mark.parametrize("command", [["report"], ["export"], ["check", "--n", "2"], ["record", "--out", "bags"],
                                     ["simulate", "--gains", "1,0.5,1e-6,0.01", "--family"]])
def test_every_reader_of_an_old_summary_says_so_and_exits_2(tmp_path, shipped, command):
    data = dict(shipped, schema_version=1)
    out = _folder(tmp_path, data)
    (out / "gains.yaml").write_text((SHIPPED / "gains.yaml").read_text())
    args = CLI + [command[0], str(out), *command[1:]] if command[0] != "simulate" else CLI + [*command, str(out)]
    proc = subprocess.run(args, capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "result schema 1" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0


def test_run_study_returns_what_load_result_reads(tmp_path):
    import yaml

    from smc_tune.workflow import run_study

    study = {"name": "typed", "seed": 1, "n_jobs": 1, "config": {"profile": "ideal"},
             "scenarios": {"train": ["point_regulation"], "test": ["paper_circle_free"]},
             "optimizers": [{"method": "cma-es", "budget": 12, "options": {"popsize": 6}}],
             "analysis": {"bound": False, "sensitivity": False, "report": False, "traces": False}}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(study))
    got = run_study(p, quiet=True, out=tmp_path / "out")
    back = load_result(tmp_path / "out")
    assert isinstance(got, StudyResult)
    assert got.model_dump_json() == back.model_dump_json()
    # the records are typed: the test ISE is a float, contacts k/N, the gate a record
    part = back.optimizers[0].test["paper_circle_free"]
    assert math.isfinite(part.objective) and part.collisions == "0/1" and back.optimizers[0].gate.on == "train"
