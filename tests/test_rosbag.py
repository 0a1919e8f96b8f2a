"""ROS 2 recordings: record, read back, calibrate, compare (bags written by the simulator with known plants)."""

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from smc_tune.cli import main
from smc_tune.errors import InputError
from smc_tune.model.plant import load_profile, read_profile
from smc_tune.model.scenario import load_scenario, scenario_from_dict
from smc_tune.recordings.bag import Messages, read_bag, write_bag
from smc_tune.recordings.calibrate import _arc_increments, calibrate
from smc_tune.recordings.compare import compare, relative_errors
from smc_tune.recordings.record import record_run
from smc_tune.runtime.records import ControllerSettings
from smc_tune.sim import SimConfig, simulate
from smc_tune.sim.openloop import replay

BASE = load_profile("burger")
GAINS = [1.0, 0.5, 1e-6, 0.02]
# The robot of the motion bag: other latency, lag and wheels than the burger profile (with its random slip,
# jitter, scan loss and noise).
MOVING = BASE.replace(cmd_latency=0.062, lag_tau=0.04, wheel_scale_left=1.012, wheel_scale_right=0.991,
                      track_scale=1.025, noise_sigma=0.012)
STILL = BASE.replace(cmd_latency=0.045, lag_tau=0.07, noise_sigma=0.009)


def _stand_still():
    # Regulation to a point with a small switching gain: the truncated commands reach 0 and the robot stands
    # still facing a box.
    d = load_scenario("point_regulation").model_dump(mode="json")
    d.update(name="stand_still", obstacles=[{"kind": "box", "center": [1.4, 1.0], "size": [0.3, 0.3], "yaw": 0.0}])
    return scenario_from_dict(d)


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    fig8 = load_scenario("figure_eight").model_copy(update={"duration": 40.0})
    moving, run_m = record_run(root / "moving", GAINS, fig8, SimConfig(plant=MOVING), seed=1, storage="sqlite3")
    still, run_s = record_run(root / "still", [1.0, 0.5, 1e-6, 0.005], _stand_still(), SimConfig(plant=STILL),
                              seed=2, storage="mcap")
    return {"moving": (moving, run_m, fig8), "still": (still, run_s, _stand_still())}


def test_both_storage_formats_are_written(bags):
    assert list(bags["moving"][0].glob("*.db3")) and list(bags["still"][0].glob("*.mcap"))
    assert read_bag(bags["moving"][0]).storage == "sqlite3"
    assert read_bag(bags["still"][0]).storage == "mcap"


def test_record_reads_back_as_simulate(bags):
    path, run, sc = bags["moving"]
    rec = read_bag(path, truth_topic="/ground_truth")
    res = simulate([GAINS], [sc], SimConfig(plant=MOVING), seed=1, traces=True)
    # The ground truth is the simulated pose at every physics step; the odometry at 20 Hz.
    assert len(rec.truth["t"]) == len(run.t)
    np.testing.assert_allclose(rec.truth["x"], run.x, atol=1e-12)
    np.testing.assert_allclose(rec.truth["y"], run.y, atol=1e-12)
    tr = res.traces
    step = int(round(run.physics_rate / 10.0))
    np.testing.assert_allclose(run.x[::step][:tr["x"].shape[-1]], tr["x"][0, 0], atol=1e-12)
    np.testing.assert_allclose(rec.odom["x"], run.xo[::5], atol=1e-12)
    np.testing.assert_allclose(rec.odom["stamp"], run.t[::5], atol=1e-8)
    np.testing.assert_allclose(rec.odom["t"] - rec.odom["stamp"], MOVING.odom_latency, atol=1e-8)
    assert len(rec.cmd["t"]) == len(run.t[::step])
    # The ISE of the recorded ground truth against the reference (rectangle rule on the physics grid, as
    # the simulator accumulates it) is the simulator's ISE.
    ref = np.array([sc.reference_at(t)[0] for t in rec.truth["stamp"]])
    a = SimConfig().controller.a
    hx = rec.truth["x"] + a * np.cos(rec.truth["psi"])
    hy = rec.truth["y"] + a * np.sin(rec.truth["psi"])
    ise = np.sum((ref[:, 0] - hx) ** 2 + (ref[:, 1] - hy) ** 2) / run.physics_rate
    assert ise == pytest.approx(res.metrics["ise"][0, 0], rel=1e-9)
    # Scans: one per rotation (5 Hz) less the lost ones, stamped at its end, 360 beams, 0.0 where nothing returns.
    assert rec.scan["ranges"].shape[1] == 360 and rec.scan["time_increment"] > 0
    assert len(rec.scan["t"]) <= 5 * 40
    np.testing.assert_allclose(rec.scan["t"] - rec.scan["stamp"], MOVING.scan_latency, atol=1e-8)


def test_calibration_recovers_latency_lag_and_wheels(bags):
    rec = read_bag(bags["moving"][0], truth_topic="/ground_truth")
    cal = calibrate(rec, BASE, n_boot=60)
    e = cal.estimates
    assert abs(e["cmd_latency"].value - MOVING.cmd_latency) <= 0.010
    assert abs(e["lag_tau"].value / MOVING.lag_tau - 1) <= 0.20
    for k in ("wheel_scale_left", "wheel_scale_right", "track_scale"):
        assert abs(e[k].value / getattr(MOVING, k) - 1) <= 0.01, k
        assert e[k].lo <= e[k].value <= e[k].hi
    assert e["slip_sigma"].value == pytest.approx(MOVING.slip_sigma, rel=0.3)
    assert e["odom_rate"].value == pytest.approx(20.0) and e["scan_rate"].value == pytest.approx(5.0)
    assert e["odom_latency"].value == pytest.approx(MOVING.odom_latency, abs=1e-6)
    assert e["scan_latency"].value == pytest.approx(MOVING.scan_latency, abs=1e-6)
    assert e["limits"].value == "firmware" and e["quantize"].value is True
    # The robot never stood still: the noise is not determined, and says so.
    assert "noise_sigma" in cal.undetermined and "stand still" in cal.undetermined["noise_sigma"]


def test_calibration_recovers_range_noise_when_standing_still(bags):
    rec = read_bag(bags["still"][0])
    cal = calibrate(rec, BASE, n_boot=60)
    e = cal.estimates
    assert abs(e["noise_sigma"].value / STILL.noise_sigma - 1) <= 0.20
    assert abs(e["cmd_latency"].value - STILL.cmd_latency) <= 0.010
    # No ground truth: the wheels are not determined and keep the base profile's values.
    assert "wheel_scale_left" in cal.undetermined and "ground-truth" in cal.undetermined["wheel_scale_left"]
    assert cal.plant().wheel_scale_left == BASE.wheel_scale_left


def test_calibrate_command_writes_a_profile_a_simulation_can_name(bags, tmp_path, capsys):
    out = tmp_path / "profiles" / "myrobot.yaml"
    assert main(["calibrate", str(bags["moving"][0]), "--out", str(out), "--truth-topic", "/ground_truth",
                 "--boot", "30"]) == 0
    text = capsys.readouterr().out
    assert "not determined by this bag" in text and "noise_sigma" in text
    prof = read_profile(out)
    assert prof.calibration["bag_sha256"] == read_bag(bags["moving"][0]).sha256
    assert "noise_sigma" in prof.calibration["not_determined"]
    assert abs(prof.plant.track_scale - MOVING.track_scale) < 0.01
    assert prof.sources["cmd_latency"].startswith("fit to moving")
    assert prof.lidar == read_profile("burger").lidar  # the base profile's LiDAR, kept
    assert main(["simulate", "--scenario", "point_regulation", "--profile", str(out)]) == 0


def test_compare_predicts_the_recording_with_the_right_plant_and_not_with_a_wrong_one(bags, tmp_path, capsys):
    path, run, sc = bags["moving"]
    rec = read_bag(path, truth_topic="/ground_truth")
    right = compare(rec, MOVING, closed_loop=(GAINS, ControllerSettings(), sc, 1))
    wrong = compare(rec, BASE)
    ol = right["open_loop"]
    # The open-loop replay (a separate implementation of the plant) reproduces the simulator's odometry.
    assert ol["odometry"]["max"] < 0.005 and ol["truth"]["max"] < 0.01
    assert right["closed_loop"]["drift"]["max"] < 0.005  # the same kernel, seed and draws from the same start
    # The burger profile's nominal wheels drift from the ground truth (2.5 % track error).
    assert wrong["open_loop"]["truth"]["max"] > 0.05 and not wrong["open_loop"]["truth"]["whole_run"]
    r = wrong["open_loop"]["rpe_truth"]
    assert r[10.0]["median"] > r[1.0]["median"]
    out = tmp_path / "cmp"
    assert main(["compare", str(path), "--profile", "burger", "--truth-topic", "/ground_truth",
                 "--out", str(out)]) == 0
    assert (out / "compare.png").stat().st_size > 10_000 and "ground truth" in (out / "report.md").read_text()
    # Every number in compare.json is one (strict JSON: no NaN or Infinity), and no trust outlasts the bag.
    doc = json.loads((out / "compare.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))

    def horizons(d):
        if isinstance(d, dict):
            yield from ([d["trusted_for"]] if "trusted_for" in d else [])
            for v in d.values():
                yield from horizons(v)

    assert all(0 <= h <= rec.duration + 1e-9 for h in horizons(doc)) and list(horizons(doc))


def test_replay_of_a_constant_arc_matches_the_closed_form():
    # u, w constant from t = 0 on the ideal plant: the exact arc.
    pl = load_profile("ideal").replace(physics_rate=100.0)
    u, w = 0.1, 0.5
    r = replay([0.0], [u], [w], pl, start=(0.0, 0.0, 0.0), t_end=4.0)
    t = r.t - r.t[0]
    np.testing.assert_allclose(r.psi, w * t, atol=1e-12)
    np.testing.assert_allclose(r.x, u / w * np.sin(w * t), atol=1e-12)
    np.testing.assert_allclose(r.y, u / w * (1 - np.cos(w * t)), atol=1e-12)
    # The arc between two poses of a circle is its length, whatever the chord.
    ds, dpsi = _arc_increments(r.x[::50], r.y[::50], r.psi[::50])
    np.testing.assert_allclose(ds, u * 0.5, rtol=1e-9)
    np.testing.assert_allclose(dpsi, w * 0.5, rtol=1e-9)


def test_relative_error_is_zero_for_a_perfect_prediction_and_the_offset_otherwise():
    t = np.linspace(0, 20, 401)
    m = (0.1 * t, np.zeros_like(t), np.zeros_like(t))
    assert all(v["median"] == 0 for v in relative_errors(t, m, m).values())
    slow = (0.09 * t, np.zeros_like(t), np.zeros_like(t))  # 10 % short: 1 cm per second of horizon
    r = relative_errors(t, m, slow)
    for h, v in r.items():
        assert v["median"] == pytest.approx(0.01 * h, rel=1e-9)


def _bag(tmp_path, name, streams, storage="mcap"):
    return write_bag(tmp_path / name, streams, storage=storage)


def _streams_without(what):
    M = Messages()
    t = np.arange(0, 5, 0.05)
    out = [("/cmd_vel", "geometry_msgs/msg/Twist", [(float(x), M.twist(0.1, 0.0)) for x in t]),
           ("/odom", "nav_msgs/msg/Odometry", [(float(x), M.odometry(float(x), 0.1 * x, 0, 0, 0.1, 0)) for x in t])]
    if what == "odom":
        return out[:1]
    if what == "type":
        return [("/cmd_vel", "nav_msgs/msg/Odometry", out[1][2]), out[1]]
    return out


@pytest.mark.parametrize("kind,needle", [("odom", "no odom topic /odom"), ("type", "/cmd_vel is nav_msgs/msg/Odometry"),
                                         ("truncated", "truncated or corrupt"), ("notabag", "not a rosbag2")])
def test_bad_bags_are_one_message_exit_2_and_nothing_written(tmp_path, kind, needle):
    if kind == "notabag":
        bag = tmp_path / "empty"
        bag.mkdir()
    else:
        bag = _bag(tmp_path, "b", _streams_without(kind if kind != "truncated" else ""))
        if kind == "truncated":
            f = next(bag.glob("*.mcap"))
            data = f.read_bytes()
            f.write_bytes(data[: len(data) // 2])
    out = tmp_path / "p.yaml"
    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", "calibrate", str(bag), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1
    assert main(["compare", str(bag), "--profile", "burger", "--out", str(tmp_path / "cmp")]) == 2
    assert not out.exists() and not (tmp_path / "cmp").exists()


def test_a_bag_is_never_overwritten(tmp_path, bags):
    with pytest.raises(InputError, match="exists already"):
        write_bag(bags["still"][0], [], storage="mcap")
    assert read_bag(bags["still"][0]).storage == "mcap"


def test_record_command_writes_one_bag_per_row_of_a_results_folder(tmp_path, capsys):
    out = tmp_path / "bags"
    res = Path(__file__).parent.parent / "results" / "paper_circle"
    assert main(["record", str(res), "--out", str(out), "--case", "1"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert "baseline" in names and "cma-es" in names and not any("ideal" in n for n in names)
    rec = read_bag(out / "cma-es")
    assert rec.topics["/obstacles"] == "visualization_msgs/msg/MarkerArray"
    assert rec.topics["/reference"] == "nav_msgs/msg/Path"


@pytest.mark.parametrize("truth", ["pose", "tf"])
def test_twist_stamped_commands_and_pose_or_tf_ground_truth_are_read(tmp_path, truth):
    M = Messages()
    T = M.T
    t = np.arange(0.0, 3.0, 0.1)
    cmd = [(float(x), T["geometry_msgs/msg/TwistStamped"](header=M.header(float(x), "base_link"),
                                                           twist=M.twist(0.1, 0.2))) for x in t]
    odom = [(float(x) + 0.01, M.odometry(float(x), 0.1 * x, 0.0, 0.2 * x, 0.1, 0.2)) for x in t]
    if truth == "pose":
        gt = [(float(x), T["geometry_msgs/msg/PoseStamped"](header=M.header(float(x), "world"),
                                                            pose=M.pose(0.1 * x, 1.0, 0.2 * x))) for x in t]
        streams = [("/cmd_vel", "geometry_msgs/msg/TwistStamped", cmd), ("/odom", "nav_msgs/msg/Odometry", odom),
                   ("/mocap", "geometry_msgs/msg/PoseStamped", gt)]
        kw = {"truth_topic": "/mocap"}
    else:
        gt = [(float(x), M.tf(float(x), 0.1 * x, 1.0, 0.2 * x, frame="world", child="burger")) for x in t]
        other = [(float(x), M.tf(float(x), 5.0, 5.0, 0.0, frame="world", child="other")) for x in t]
        streams = [("/cmd_vel", "geometry_msgs/msg/TwistStamped", cmd), ("/odom", "nav_msgs/msg/Odometry", odom),
                   ("/tf", "tf2_msgs/msg/TFMessage", gt + other)]
        kw = {"truth_topic": "/tf", "truth_frame": "burger"}
    bag = write_bag(tmp_path / "b", streams, storage="sqlite3")
    rec = read_bag(bag, scan_topic=None, **kw)
    np.testing.assert_allclose(rec.cmd["u"], 0.1)
    np.testing.assert_allclose(rec.cmd["w"], 0.2)
    np.testing.assert_allclose(rec.truth["x"], 0.1 * t, atol=1e-12)
    np.testing.assert_allclose(rec.truth["y"], 1.0)
    np.testing.assert_allclose(rec.truth["psi"], 0.2 * t, atol=1e-12)
    np.testing.assert_allclose(rec.odom["t"] - rec.odom["stamp"], 0.01, atol=1e-9)
    if truth == "tf":
        with pytest.raises(InputError, match="--truth-frame"):
            read_bag(bag, scan_topic=None, truth_topic="/tf")


def test_record_command_of_a_gains_file_matches_simulate(tmp_path, capsys):
    gains = Path(__file__).parent.parent / "results" / "paper_circle" / "gains.yaml"
    out = tmp_path / "run"
    assert main(["record", "--gains-file", str(gains), "--scenario", "point_regulation", "--profile", "ideal",
                 "--out", str(out), "--storage", "sqlite3"]) == 0
    assert "ros2 bag play" in capsys.readouterr().out
    assert main(["simulate", "--gains-file", str(gains), "--scenario", "point_regulation", "--profile", "ideal",
                 "--json"]) == 0
    ise = json.loads(capsys.readouterr().out)["ise"]
    rec = read_bag(out, truth_topic="/ground_truth")
    sc = load_scenario("point_regulation")
    ref = np.array([sc.reference_at(t)[0] for t in rec.truth["stamp"]])
    a = SimConfig().controller.a
    e2 = (ref[:, 0] - rec.truth["x"] - a * np.cos(rec.truth["psi"])) ** 2 + \
         (ref[:, 1] - rec.truth["y"] - a * np.sin(rec.truth["psi"])) ** 2
    dt = rec.truth["stamp"][1] - rec.truth["stamp"][0]
    assert float(np.sum(e2) * dt) == pytest.approx(ise, rel=1e-6)
    assert main(["record", "--gains-file", str(gains), "--out", str(out)]) == 2  # never overwritten


def _humble_metadata(bag):
    """metadata.yaml read with the rules of Humble's rosbag2 (version 8: every QoS list is a YAML string)."""
    import yaml

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 8
    topics = {}
    for t in info["topics_with_message_count"]:
        meta = t["topic_metadata"]
        assert isinstance(meta["offered_qos_profiles"], str)  # (Humble fails on a list: version 9)
        topics[meta["name"]] = yaml.safe_load(meta["offered_qos_profiles"]) or []
    return info, topics


def test_bags_play_on_humble_show_in_foxglove_and_place_the_scan(bags):
    bag = bags["still"][0]
    info, topics = _humble_metadata(bag)
    # The storage file is named after the bag and visible (not the writer's hidden temporary name).
    files = info["relative_file_paths"]
    assert files and all(f.startswith(bag.name) and not f.startswith(".") for f in files)
    assert all((bag / f).exists() for f in files)
    # The scan's frame is placed on the robot, latched; the reference and the obstacles are latched too.
    for topic in ("/tf_static", "/reference", "/obstacles"):
        assert [q["durability"] for q in topics[topic]] == [1], topic  # 1: transient local
    rec = read_bag(bag)
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/tf_static")
        (_, _, raw), = list(reader.messages(connections=[conn]))
        tr = reader.deserialize(raw, conn.msgtype).transforms[0]
    assert (tr.header.frame_id, tr.child_frame_id) == ("base_footprint", "base_scan")
    assert tr.transform.translation.x == pytest.approx(-0.032)
    assert rec.storage == "mcap"


def test_a_bag_can_start_on_the_wall_clock_and_be_written_as_version_9(tmp_path, capsys):
    import time

    import yaml

    from smc_tune.cli import main

    out = tmp_path / "now"
    t_before = time.time()
    assert main(["record", "--out", str(out), "--scenario", "point_regulation", "--profile", "ideal",
                 "--start", "now"]) == 0
    info, _ = _humble_metadata(out)
    start = info["starting_time"]["nanoseconds_since_epoch"] * 1e-9
    assert t_before - 1.5 <= start <= time.time() + 1.0  # on the wall clock, not in 1970
    from rosbags.highlevel import AnyReader

    with AnyReader([out]) as reader:  # the messages' own stamps are on the wall clock too
        conn = next(c for c in reader.connections if c.topic == "/odom")
        _, t_bag, raw = next(iter(reader.messages(connections=[conn])))
        stamp = reader.deserialize(raw, conn.msgtype).header.stamp
    assert abs(stamp.sec + 1e-9 * stamp.nanosec - start) < 1.0 and t_bag * 1e-9 >= start
    v9 = tmp_path / "v9"
    assert main(["record", "--out", str(v9), "--scenario", "point_regulation", "--profile", "ideal",
                 "--bag-version", "9"]) == 0
    assert yaml.safe_load((v9 / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["version"] == 9
    assert main(["record", "--out", str(tmp_path / "x"), "--start", "yesterday"]) == 2
    assert "--start must be 'now' or seconds since 1970" in capsys.readouterr().err


def _damaged(tmp_path, how):
    """A short recording of the burger plant with one kind of damage a fit must not trust."""
    import dataclasses

    from smc_tune.recordings.bag import write_bag
    from smc_tune.recordings.record import run_streams, simulate_run

    sc = load_scenario("figure_eight").model_copy(update={"duration": 20.0, "settle_time": 5.0})
    cfg = SimConfig(plant=BASE)
    run = simulate_run(GAINS, sc, cfg, seed=1)
    streams = [list(s) for s in run_streams(run, sc, cfg, seed=1)]
    by = {s[0]: s for s in streams}
    cmd, odom = by["/cmd_vel"][2], by["/odom"][2]

    def twist(m, u):
        return dataclasses.replace(m, linear=dataclasses.replace(m.linear, x=u))

    if how == "nan commands":
        for k in range(10, 20):
            cmd[k] = (cmd[k][0], twist(cmd[k][1], math.nan))
    elif how == "huge commands":
        for k in range(10, 20):
            cmd[k] = (cmd[k][0], twist(cmd[k][1], 1e300))
    elif how == "stamps reversed":
        stamps = [m.header.stamp for _, m in odom][::-1]
        for k, (t, m) in enumerate(odom):
            odom[k] = (t, dataclasses.replace(m, header=dataclasses.replace(m.header, stamp=stamps[k])))
    elif how == "stamp jump":
        for k in range(len(odom) // 2, len(odom)):
            t, m = odom[k]
            st = dataclasses.replace(m.header.stamp, sec=m.header.stamp.sec + 1000)
            odom[k] = (t + 1000.0, dataclasses.replace(m, header=dataclasses.replace(m.header, stamp=st)))
    elif how == "zero quaternion":
        t, m = odom[5]
        q = dataclasses.replace(m.pose.pose.orientation, x=0.0, y=0.0, z=0.0, w=0.0)
        pose = dataclasses.replace(m.pose, pose=dataclasses.replace(m.pose.pose, orientation=q))
        odom[5] = (t, dataclasses.replace(m, pose=pose))
    elif how == "one time":
        by["/cmd_vel"][2] = [(0.0, m) for _, m in cmd]
    return write_bag(tmp_path / "bag", [tuple(s) for s in streams])


@pytest.mark.parametrize("how,needle", [
    ("nan commands", "non-finite value(s) in u"),
    ("huge commands", "beyond 5"),
    ("stamps reversed", "stamps go back"),
    ("stamp jump", "jump by 1e+03 s"),
    ("zero quaternion", "zero quaternion"),
    ("one time", "at one time"),
])
def test_a_damaged_recording_is_refused_and_no_profile_is_written(tmp_path, capsys, how, needle):
    from smc_tune.cli import main

    bag = _damaged(tmp_path, how)
    with pytest.raises(InputError, match=re.escape(needle)):
        read_bag(bag)
    out = tmp_path / "profile.yaml"
    assert main(["calibrate", str(bag), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and not out.exists()


def test_each_calibration_stage_keeps_to_its_time_budget_and_says_when_it_cut_the_bootstrap(bags):
    """A budget of zero: every stage stops its bootstrap at the ten resamples an interval needs, the point
    estimates are those of the full calibration, and the profile's fit block says which stages were cut."""
    rec = read_bag(bags["moving"][0], truth_topic="/ground_truth")
    full = calibrate(rec, BASE, n_boot=60)
    cut = calibrate(rec, BASE, n_boot=60, budget=0.0)
    for k, e in full.estimates.items():
        if e.determined:
            assert cut.estimates[k].value == e.value, k
    assert "bootstrap_cut" not in full.fit
    assert set(cut.fit["bootstrap_cut"]) >= {"timing", "actuation", "wheels"}
    assert all(v.startswith("10 of 60 resamples") for v in cut.fit["bootstrap_cut"].values())


def test_the_open_loop_replay_takes_the_simulators_physics_grid_by_default():
    """On a plant without a physics rate of its own (the ideal one) the simulator steps at the control rate;
    the replay of recorded commands steps on that same grid, and on the plant's own rate when it has one."""
    from smc_tune.model.plant import PlantConfig
    from smc_tune.sim import SimConfig

    for plant in (PlantConfig(), PlantConfig(physics_rate=200.0)):
        r = replay([0.0], [0.1], [0.0], plant, t_end=1.0)
        assert r.t[1] - r.t[0] == pytest.approx(SimConfig(plant=plant).physics_dt, rel=1e-12)
    assert replay([0.0], [0.1], [0.0], PlantConfig(), t_end=1.0, control_rate=20.0).t[1] == pytest.approx(0.05)
