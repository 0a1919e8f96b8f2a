"""Nothing lost, nothing stale, nothing unsafe: journal integrity, fresh outputs, signals, a deployment that
refuses poison and stops on stale inputs."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from smc_tune.errors import InputError
from smc_tune.runtime.controller import SMCController
from smc_tune.runtime.deploy import anchored, SafeController, SafetyConfig
from smc_tune.runtime.params import load_gains
from smc_tune.runtime.params import read_parameters
from smc_tune.study.journal import Lock, checksum, scan_journal
from smc_tune.workflow import run_study

# Cheap: the ideal plant, one training scenario, one optimizer.
TINY = {"name": "tiny", "seed": 1, "n_jobs": 1, "config": {"profile": "ideal"},
        "scenarios": {"train": ["point_regulation"], "test": ["paper_circle_free"]},
        "optimizers": [{"method": "cma-es", "budget": 24, "options": {"popsize": 6}}],
        "analysis": {"bound": False, "sensitivity": False, "report": False, "traces": False}}


def _write(tmp_path, data, name="s.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "smc_tune.cli", *map(str, args)], capture_output=True, text=True,
                          **kw)


def test_resume_refuses_the_journal_of_an_edited_study_and_says_what_changed(tmp_path):
    out = tmp_path / "res"
    run_study(_write(tmp_path, TINY), quiet=True, out=out)
    edited = {**TINY, "objective": {"min_clearance": 0.06}}
    with pytest.raises(InputError, match=r"min_clearance: 0\.0 -> 0\.06.*without --resume"):
        run_study(_write(tmp_path, edited), quiet=True, out=out, resume=True)
    proc = _cli(_write(tmp_path, edited), "--resume", "--quiet", "--out", out)
    assert proc.returncode == 2 and "another version of this study" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    # The same study resumes (every evaluation replayed, the same result).
    again = run_study(_write(tmp_path, TINY), quiet=True, out=out, resume=True)
    assert again.optimizers[0].replayed == 24


def test_a_tampered_record_is_skipped_reported_and_evaluated_again(tmp_path, capfd):
    out = tmp_path / "res"
    ref = run_study(_write(tmp_path, TINY), quiet=True, out=out)
    j = out / "journal" / "cma-es.jsonl"
    lines = j.read_text().splitlines()
    rec = json.loads(lines[3])
    rec["value"] = -1000.0  # an edit by hand: the checksum no longer matches
    lines[3] = json.dumps(rec)
    lines[5] = json.dumps({"n": 5, "y": [1.0]})  # valid JSON, missing keys
    j.write_text("\n".join(lines) + "\n")
    cache, bad = scan_journal(j)
    assert bad == [4, 6] and len(cache) == 22
    res = run_study(_write(tmp_path, TINY), quiet=True, out=out, resume=True)
    err = capfd.readouterr().err
    assert "2 corrupt record(s) skipped (line 4, 6)" in err
    o, r = res.optimizers[0], ref.optimizers[0]
    assert o.replayed == 22 and o.gains == r.gains and o.fun == r.fun
    assert all(json.loads(l)["crc"] == checksum(json.loads(l)) for l in j.read_text().splitlines())


def _damage(lines: list, how: str) -> list:
    lines = list(lines)
    if how == "first-record-edited":
        rec = json.loads(lines[0])
        rec["value"] += 1.0
        lines[0] = json.dumps(rec)
    elif how == "garbage-in-the-middle":
        lines[len(lines) // 2] = "\x00\xff not json"
    elif how == "two-records-lost":
        del lines[7:9]
    elif how == "missing-keys-near-the-end":
        lines[-3] = json.dumps({"eval": 22})
    elif how == "last-line-cut":
        lines[-1] = lines[-1][: len(lines[-1]) // 2]
    return lines


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ref")
    out = tmp / "res"
    res = run_study(_write(tmp, TINY), quiet=True, out=out)
    return res, (out / "journal" / "cma-es.jsonl").read_bytes()


@pytest.mark.parametrize("how", ["first-record-edited", "garbage-in-the-middle", "two-records-lost",
                                 "missing-keys-near-the-end", "last-line-cut"])
def test_a_repaired_journal_is_the_uninterrupted_runs_and_so_is_the_result(tmp_path, uninterrupted, how):
    """Damage at five places; the resumed run evaluates what it lost again, each evaluation takes its original
    number and place, so the journal is the uninterrupted run's byte for byte, and the result (gains, J, the last
    improvements validation chooses among, every score) is the same."""
    ref, ref_journal = uninterrupted
    out = tmp_path / "res"
    out.mkdir()
    import shutil

    run_study(_write(tmp_path, TINY), quiet=True, out=out)
    j = out / "journal" / "cma-es.jsonl"
    lines = _damage(j.read_text(errors="replace").splitlines(), how)
    j.write_bytes("\n".join(lines).encode("utf-8", "surrogateescape") + (b"" if how == "last-line-cut" else b"\n"))
    res = run_study(_write(tmp_path, TINY), quiet=True, out=out, resume=True)
    assert j.read_bytes() == ref_journal
    def steady(d):  # (the record without what a resume changes by nature: times, replay counts)
        if isinstance(d, dict):
            return {k: steady(v) for k, v in d.items() if k not in ("wall_time", "replayed")}
        return [steady(v) for v in d] if isinstance(d, list) else d

    a, b = (steady(r.optimizers[0].model_dump(mode="json")) for r in (res, ref))
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert res.optimizers[0].replayed < ref.optimizers[0].n_evaluations
    shutil.rmtree(out)


def test_a_second_run_into_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "res"
    lock = Lock(out)
    try:
        proc = _cli(_write(tmp_path, TINY), "--quiet", "--out", out)
        assert proc.returncode == 2 and "in use by another smc-tune run" in proc.stderr
        assert "Traceback" not in proc.stderr
        assert not (out / "summary.json").exists()
    finally:
        lock.release()
    assert run_study(_write(tmp_path, TINY), quiet=True, out=out).best  # released: it runs


def test_a_rerun_that_finds_nothing_feasible_leaves_no_stale_export(tmp_path):
    out = tmp_path / "res"
    first = {**TINY, "sweeps": [{"name": "g", "kind": "grid", "params": {"lambda_p": [0.5, 2]}, "n": 3}]}
    run_study(_write(tmp_path, first), quiet=True, out=out)
    assert (out / "gains.yaml").exists() and (out / "sweeps" / "g.csv").exists()
    (out / "notes.txt").write_text("mine")
    none = {**TINY, "name": "nofeas", "objective": {"min_clearance": 5.0},
            "scenarios": {"train": ["line_obstacle"], "test": ["paper_circle_free"]}}
    s = run_study(_write(tmp_path, none), quiet=True, out=out)
    assert s.best is None
    assert not (out / "gains.yaml").exists() and not (out / "gains.json").exists()
    assert not (out / "sweeps").exists()  # the previous study's sweep is gone too
    assert (out / "notes.txt").read_text() == "mine"  # files smc-tune did not write are left alone
    ident = json.loads((out / "journal" / "study.json").read_text())
    assert ident["values"]["settings.name"] == "nofeas"


def test_sigterm_ends_like_ctrl_c_with_exit_143(tmp_path):
    data = {**TINY, "n_jobs": 2, "optimizers": [{"method": "cma-es", "budget": 3000, "options": {"popsize": 6}},
                                                 {"method": "nelder-mead", "budget": 3000}]}
    out = tmp_path / "res"
    proc = subprocess.Popen([sys.executable, "-m", "smc_tune.cli", str(_write(tmp_path, data)), "--quiet",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    journal = out / "journal" / "cma-es.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and not (
            journal.exists() and len(journal.read_text().splitlines()) > 20):
        time.sleep(0.02)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "--resume" in err and "Traceback" not in err
    # The worker pool is gone with it: no shared-memory folder or semaphore of that run is left behind.
    shm = Path("/dev/shm")
    if shm.is_dir():
        time.sleep(0.5)
        assert not [n for n in os.listdir(shm) if str(proc.pid) in n]
    # The journal is whole and names its study (resuming is tested on Ctrl-C in test_study.py).
    cache, bad = scan_journal(journal)
    assert len(cache) > 20 and not bad and (out / "journal" / "study.json").exists()


# ---------------------------------------------------------------------------
# The deployable controller
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("field,value,needle", [
    ("control_rate", ".nan", "parameter control_rate must be finite"),
    ("u_max", ".inf", "parameter u_max must be finite"),
    ("avoidance.r_o", ".nan", "avoidance.r_o must be finite"),
    ("avoidance.u_avoid", "-0.1", "u_avoid must be in [0, 0.22]"),
    ("avoidance.w_avoid", ".inf", "w_avoid must be finite"),
    ("reference.x", "[0.5, 0.0, .nan, 0.1, 0.0]", "reference.x must be a list of 5 finite numbers"),
])
def test_a_poisoned_gains_file_is_refused_naming_the_field(tmp_path, field, value, needle):
    src = Path(__file__).parent.parent / "results" / "paper_circle" / "gains.yaml"
    text = src.read_text()
    key = field.split(".")[-1]
    lines = text.splitlines()
    indent = "      " if "." in field else "    "
    for i, l in enumerate(lines):
        if l.startswith(f"{indent}{key}:"):
            lines[i] = f"{indent}{key}: {value}"
            break
    else:
        raise AssertionError(f"{field} not in the file")
    bad = tmp_path / "gains.yaml"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises((InputError, ValueError), match=needle.replace("[", r"\[").replace("]", r"\]")):
        SMCController.from_file(bad)
    proc = _cli("simulate", "--gains-file", bad, "--scenario", "point_regulation")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_step_takes_any_beam_count_and_refuses_a_malformed_scan_or_a_non_finite_pose():
    c = SMCController([1.0, 0.5, 1e-6, 0.01], reference=lambda t: ((1.0, 0.0), (0.0, 0.0)))
    with pytest.raises(ValueError, match="finite"):
        c.step(0.0, (0.0, math.nan, 0.0), [0.0] * 360)
    # Another LiDAR: 720 beams at half a degree, told by the scan's own angle_increment.
    u, w = c.step(0.0, (0.0, 0.0, 0.0), [0.0] * 720, angle_increment=math.radians(0.5))
    assert u == pytest.approx(0.22)
    c.step(0.1, (0.0, 0.0, 0.0), [0.0] * 10)  # ten beams of one degree: a partial scan, read as it is
    for bad, match in (({"angle_increment": 0.0}, "not a beam spacing"), ({"angle_increment": 1e-320}, "beam spacing"),
                       ({"angle_increment": math.nan}, "finite"), ({"range_max": -1.0}, "make no sense"),
                       ({"range_min": 4.0}, "make no sense"), ({"angle_min": math.inf}, "finite")):
        with pytest.raises(ValueError, match=match):
            c.step(0.2, (0.0, 0.0, 0.0), [1.0] * 360, **bad)
    with pytest.raises(ValueError, match="more than a full turn"):
        c.step(0.2, (0.0, 0.0, 0.0), [1.0] * 720)  # 720 beams of one degree


def _safe(**kw):
    ctrl = SMCController([1.0, 0.5, 1e-6, 0.01], reference=lambda t: ((1.0 + 0.1 * t, 0.0), (0.1, 0.0)))
    return SafeController(ctrl, start=(0.0, 0.0, 0.0), safety=SafetyConfig(**kw))


WALLS = [3.0] * 360  # a room: every beam returns at 3 m


def test_the_node_logic_stops_on_stale_or_missing_inputs():
    s = _safe()
    assert s.command(0.0)[2] == "no odometry yet"
    s.on_odom(0.0, (0.0, 0.0, 0.0))
    u, w, why = s.command(0.05)
    assert (u, w) == (0.0, 0.0) and why.startswith("no scan yet")
    s.on_scan(0.05, WALLS)
    u, w, why = s.command(0.1)
    assert why is None and u > 0
    u, w, why = s.command(0.1 + 0.3)  # odometry 0.4 s old
    assert (u, w) == (0.0, 0.0) and "odometry 0.40 s old" in why
    s.on_odom(0.6, (0.01, 0.0, 0.0))
    u, w, why = s.command(0.61)  # the scan is 0.56 s old
    assert (u, w) == (0.0, 0.0) and "scan 0.56 s old" in why
    s.on_scan(0.62, WALLS, angle_increment=0.0)  # an increment of 0 is a malformed scan, not "not given"
    u, w, why = s.command(0.63)
    assert (u, w) == (0.0, 0.0) and "refused scan" in why
    s.on_scan(0.64, [0.0] * 360)  # a dead LiDAR: no valid return
    u, w, why = s.command(0.65)
    assert (u, w) == (0.0, 0.0) and why.startswith("blind scan: 0 valid return(s)")
    s.on_odom(0.66, (math.nan, 0.0, 0.0))
    s.on_scan(0.66, WALLS)
    assert s.command(0.67)[2].startswith("non-finite odometry")
    blind = _safe(drive_blind=True)
    blind.on_odom(0.0, (0.0, 0.0, 0.0))
    assert blind.command(0.0)[2] is None


def test_the_reference_is_anchored_at_the_robots_pose_at_start():
    # The reference assumes a start at (0, 0, 0); the robot's odometry says it is at (1, 2, pi/2).
    ref = lambda t: ((0.5 + 0.1 * t, 0.0), (0.1, 0.0))
    moved = anchored(ref, (0.0, 0.0, 0.0), (1.0, 2.0, math.pi / 2))
    (hx, hy), (vx, vy) = moved(3.0)
    assert (hx, hy) == pytest.approx((1.0, 2.0 + 0.8)) and (vx, vy) == pytest.approx((0.0, 0.1))
    s = _safe()
    s.on_odom(0.0, (1.0, 2.0, math.pi / 2))
    s.on_scan(0.0, WALLS)
    u, w, _ = s.command(0.0)
    # The offset point is 0.9 m behind the anchored reference, straight ahead: drive straight at full speed.
    assert u == pytest.approx(0.22) and abs(w) < 1e-9
    off = _safe(anchor_reference=False)
    off.on_odom(0.0, (1.0, 2.0, math.pi / 2))
    off.on_scan(0.0, WALLS)
    assert abs(off.command(0.0)[1]) > 0.1  # unanchored: the reference is behind, off to the side


def test_exports_are_for_any_node_name_and_say_where_the_reference_starts(tmp_path):
    from smc_tune.cli import main

    out = tmp_path / "g.yaml"
    assert main(["export", str(Path(__file__).parent.parent / "results" / "paper_circle"), "--out", str(out)]) == 0
    data = yaml.safe_load(out.read_text())
    assert list(data) == ["/**"]
    flat = read_parameters(out)
    assert flat["reference.start"] == [0.0, 0.0, 0.0]
    g, st = load_gains(out, with_settings=True)
    assert st.avoidance.turn in ("left", "away")


def test_a_new_run_removes_its_own_outputs_and_leaves_the_users_files(tmp_path):
    out = tmp_path / "res"
    run_study(_write(tmp_path, TINY), quiet=True, out=out)
    mine = {out / "journal" / "notes.txt": "my notes", out / "figures" / "mine.pdf": "%PDF", out / "traces" /
            "README": "what these are", out / "other.txt": "kept"}
    stale = out / "journal" / "old-run.jsonl"
    stale.write_text("{}\n")
    for p, text in mine.items():
        p.parent.mkdir(exist_ok=True)
        p.write_text(text)
    run_study(_write(tmp_path, TINY), quiet=True, out=out)  # (not --resume: a new run)
    assert all(p.read_text() == text for p, text in mine.items())
    assert not stale.exists()  # (a journal of the old run is the study's own output: gone)
    assert (out / "journal" / "cma-es.jsonl").exists() and (out / "summary.json").exists()


def test_a_full_disk_leaves_no_part_file_and_names_the_file_it_could_not_write(tmp_path, monkeypatch, capsys):
    """Every output is written through one helper: on ENOSPC the temporary file goes, the target is untouched,
    and the error names the target; through the CLI it is one message and exit 2."""
    import errno

    from smc_tune.cli import main
    from smc_tune.files import replaced_whole

    target = tmp_path / "summary.json"
    target.write_text("old")
    with pytest.raises(OSError) as exc:
        with replaced_whole(target) as tmp:
            tmp.write_text("half")
            raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
    assert exc.value.filename == str(target) and target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    # A study whose summary meets a full disk.
    real = Path.write_text

    def full(self, text, *a, **kw):
        if self.name == "summary.json.part":
            real(self, text[: len(text) // 2])
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real(self, text, *a, **kw)

    monkeypatch.setattr(Path, "write_text", full)
    out = tmp_path / "res"
    assert main([str(_write(tmp_path, TINY)), "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "summary.json" in err and "No space left on device" in err and err.count("\n") == 1, err
    assert not list(out.rglob("*.part")) and not (out / "summary.json").exists()
