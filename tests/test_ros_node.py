"""The ROS 2 package (ros/smc_tune_ros): its package files by the rules of package format 3 and ament_python, and
its node driven through a stand-in with rclpy's API (tests/ros_standin.py: there is no ROS installation here)."""

import ast
import math
import re
import signal
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import ros_standin
from smc_tune.runtime import PARAMETERS, read_parameters

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "ros" / "smc_tune_ros"
GAINS = ROOT / "results" / "paper_circle" / "gains.yaml"
WALLS = [3.0] * 360


def test_package_xml_follows_format_3_and_names_what_the_node_needs():
    root = ET.parse(PKG / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    name = root.findtext("name")
    assert re.fullmatch(r"[a-z][a-z0-9_]*[a-z0-9]", name) and "__" not in name  # REP 144
    assert re.fullmatch(r"\d+\.\d+\.\d+", root.findtext("version"))
    assert root.findtext("description").strip() and root.findtext("license")
    m = root.find("maintainer")
    assert m is not None and m.text and re.fullmatch(r"[^@\s]+@[^@\s]+", m.get("email"))
    deps = {e.text for e in root.findall("exec_depend")} | {e.text for e in root.findall("depend")}
    assert {"rclpy", "geometry_msgs", "nav_msgs", "sensor_msgs", "std_msgs", "rcl_interfaces", "tf2_ros_py",
            "python3-numpy", "python3-yaml"} <= deps
    assert root.find("export").findtext("build_type") == "ament_python"
    # Elements in the order the format 3 schema requires.
    order = ["name", "version", "description", "maintainer", "license", "url", "author", "buildtool_depend",
             "build_depend", "build_export_depend", "buildtool_export_depend", "exec_depend", "depend", "doc_depend",
             "test_depend", "conflict", "replace", "group_depend", "member_of_group", "export"]
    seen = [order.index(c.tag) for c in root if c.tag in order]
    assert seen[:5] == [0, 1, 2, 3, 4]  # (the first five are required and come first)


def test_setup_files_build_the_node_as_ament_python_expects():
    tree = ast.parse((PKG / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    kw = {k.arg: k.value for k in call.keywords}
    assert "PACKAGE" in (PKG / "setup.py").read_text() and ast.literal_eval(kw["entry_points"].keys[0]) == \
        "console_scripts"
    assert (PKG / "resource" / "smc_tune_ros").exists()
    cfg = (PKG / "setup.cfg").read_text()
    assert "script_dir=$base/lib/smc_tune_ros" in cfg and "install_scripts=$base/lib/smc_tune_ros" in cfg
    # The entry point imports (against the stand-in) and is a function.
    ros_standin.install({})
    sys.path.insert(0, str(PKG))
    try:
        import smc_tune_ros.node as node

        assert callable(node.main)
    finally:
        sys.path.remove(str(PKG))
    launch = ast.parse((PKG / "launch" / "smc_controller.launch.py").read_text())
    names = {ast.literal_eval(n.args[0]) for n in ast.walk(launch) if isinstance(n, ast.Call)
             and getattr(n.func, "id", "") == "DeclareLaunchArgument"}
    assert {"params_file", "use_sim_time", "enable_stamped_cmd_vel", "fixed_frame", "pose_source", "namespace"} <= names


def _flat_overrides():
    return dict(read_parameters(GAINS))


def _start(monkeypatch, distro="humble", **extra):
    monkeypatch.setenv("ROS_DISTRO", distro)
    state = ros_standin.install({**_flat_overrides(), **extra})
    state.ok = True  # (as after rclpy.init)
    monkeypatch.syspath_prepend(str(PKG))
    import smc_tune_ros.node as mod

    return state, mod, mod.SMCControllerNode()


def _tick(node, state, t, odom=True, scan=True):
    state.time = t
    if odom:
        node.subs["odom"][1](ros_standin.odometry(0.02 * t, 0.0, 0.0))
    if scan:
        node.subs["scan"][1](ros_standin.LaserScan(ranges=WALLS, angle_min=0.0, angle_increment=math.radians(1.0),
                                                   range_min=0.12, range_max=3.5))
    node.timers[0][1]()
    return node.pubs["cmd_vel"].sent[-1]


@pytest.mark.parametrize("distro,stamped", [("humble", False), ("jazzy", True), ("rolling", True)])
def test_the_node_publishes_twist_on_humble_and_twiststamped_after_it(monkeypatch, distro, stamped):
    state, mod, node = _start(monkeypatch, distro)
    msg = _tick(node, state, 1.0)
    twist = msg.twist if stamped else msg
    assert isinstance(msg, ros_standin.TwistStamped if stamped else ros_standin.Twist)
    assert twist.linear.x > 0.0  # the robot drives
    if stamped:
        assert msg.header.frame_id == "base_footprint" and msg.header.stamp.sec == 1
    _, _, forced = _start(monkeypatch, distro, enable_stamped_cmd_vel=False)
    assert forced.pubs["cmd_vel"].msg_type is ros_standin.Twist
    _, _, forced = _start(monkeypatch, distro, enable_stamped_cmd_vel=True)
    assert forced.pubs["cmd_vel"].msg_type is ros_standin.TwistStamped
    # A bool, as turtlebot3_bringup's (`-p enable_stamped_cmd_vel:=true` gives one), declared as one:
    assert isinstance(node.get_parameter("enable_stamped_cmd_vel").value, bool)


def test_parameters_are_declared_with_descriptors_and_changed_only_when_safe(monkeypatch):
    state, mod, node = _start(monkeypatch)
    for name, _, description in PARAMETERS:
        d = node.descriptors[name]
        # the gains and the rule's settings change at run time (checked), the rest of the controller cannot
        assert d.description == description and d.read_only == (name not in mod.RUNTIME)
    assert node.descriptors["safety.max_odom_age"].floating_point_range[0].to_value == 2.0
    P = ros_standin.Parameter
    ok, = node.set_parameters([P("safety.max_odom_age", 0.1)])
    assert ok.successful and node.safe.safety.max_odom_age == 0.1
    bad, = node.set_parameters([P("safety.blind", "hope")])
    assert not bad.successful and "safety.blind must be 'stop' or 'crawl'" in bad.reason
    assert node.safe.safety.blind == "stop"
    for name in ("control_rate", "safety.u_limit", "safety.anchor_reference"):
        res, = node.set_parameters([P(name, 1.0)])
        assert not res.successful and "read-only" in res.reason


def test_the_node_stops_on_stale_inputs_publishes_its_mode_and_the_reference(monkeypatch):
    state, mod, node = _start(monkeypatch)
    assert _tick(node, state, 1.0).linear.x > 0.0
    assert node.pubs["~/mode"].sent[-1].data == "tracking"
    ref = node.pubs["~/reference"]
    assert ref.qos.durability == "transient_local" and len(ref.sent) == 1 and len(ref.sent[0].poses) > 100
    stale = _tick(node, state, 2.0, odom=False)  # odometry 1 s old
    assert (stale.linear.x, stale.angular.z) == (0.0, 0.0)
    assert node.pubs["~/mode"].sent[-1].data.startswith("stopped: odometry 1.00 s old")
    assert len(ref.sent) == 1  # (once)
    warnings = [m for level, m in node.logger.lines if level == "warning"]
    _tick(node, state, 2.1, odom=False)
    assert [m for level, m in node.logger.lines if level == "warning"] == warnings  # logged once per cause
    _tick(node, state, 2.1 + mod.LOG_EVERY, odom=False)  # ... until LOG_EVERY has passed: then once more
    again = [m for level, m in node.logger.lines if level == "warning"]
    assert len(again) == len(warnings) + 1 and "odometry" in again[-1]


def test_the_pose_comes_from_tf2_and_falls_back_to_the_odom_topic(monkeypatch):
    state, mod, node = _start(monkeypatch, fixed_frame="map")
    state.transforms = lambda target, source: ros_standin.transform(1.0, 2.0, 0.5, 1.0)
    _tick(node, state, 1.0)
    assert node.safe.pose == (1.0, 2.0, pytest.approx(0.5))  # from map -> base_footprint, not from /odom
    state.transforms = None  # (AMCL not up yet)
    _tick(node, state, 1.1)
    assert node.safe.pose[0] == pytest.approx(0.022)  # the odom topic's


@pytest.mark.parametrize("how", ["sigterm", "sigint", "external", "external-context-gone"])
def test_a_zero_command_is_sent_however_the_node_stops(monkeypatch, how):
    monkeypatch.setenv("ROS_DISTRO", "humble")
    state = ros_standin.install(_flat_overrides())
    monkeypatch.syspath_prepend(str(PKG))
    import smc_tune_ros.node as mod

    spins = []

    def on_spin(node):
        spins.append(1)
        if len(spins) < 4:
            _tick(node, state, 0.1 * len(spins))  # drives
            return
        if how in ("sigterm", "sigint"):
            sig = signal.SIGTERM if how == "sigterm" else signal.SIGINT
            signal.getsignal(sig)(sig, None)  # the node's own handler (rclpy's is off)
        else:
            if how == "external-context-gone":
                state.ok = False
            raise ros_standin.ExternalShutdownException()

    state.on_spin = on_spin
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    assert mod.main() == 0
    assert state.init_kwargs["signal_handler_options"] == "no"
    assert {s: signal.getsignal(s) for s in before} == before  # handlers given back
    node = state.nodes[-1]
    sent = node.pubs["cmd_vel"].sent
    assert sent[2].linear.x > 0.0  # it was driving
    if how == "external-context-gone":
        assert state.shutdowns == 0 and node.destroyed  # nothing could be sent; no error escaped
    else:
        assert [(m.linear.x, m.angular.z) for m in sent[-3:]] == [(0.0, 0.0)] * 3
        assert state.shutdowns == 1 and node.destroyed


def test_the_package_builds_with_the_runtime_inside(tmp_path):
    """``setup.py build`` (what colcon's ament_python build runs) puts the node and every module of the runtime
    in the package."""
    import subprocess

    pytest.importorskip("setuptools")  # (what colcon builds with; a venv of Python 3.12+ has none by default)

    proc = subprocess.run([sys.executable, "setup.py", "-q", "build", "--build-base", str(tmp_path / "b"),
                           "egg_info", "--egg-base", str(tmp_path)], cwd=PKG, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lib = tmp_path / "b" / "lib"
    from smc_tune.runtime import MODULES

    for m in MODULES + ("smc_tune_ros.node",):
        p = lib.joinpath(*m.split("."))
        assert (p / "__init__.py").exists() or p.with_suffix(".py").exists(), m


def test_the_scan_frame_is_placed_from_tf_or_the_scan_mount_parameter(monkeypatch):
    state, mod, node = _start(monkeypatch, scan_mount=[0.05, 0.0, 0.0])
    assert node.safe.lidar == {"offset_x": pytest.approx(-0.032), "range_min": pytest.approx(0.12)}

    def scan(frame_id):
        msg = ros_standin.LaserScan(ranges=WALLS, angle_min=0.0, angle_increment=math.radians(1.0),
                                    range_min=0.12, range_max=3.5)
        msg.header.frame_id = frame_id
        node.subs["scan"][1](msg)

    scan("laser")
    assert node.safe.mount == (0.05, 0.0, 0.0)  # no tf yet: the parameter's
    state.transforms = lambda target, source: ros_standin.transform(-0.032, 0.0, math.pi, 0.0)
    scan("laser")
    assert node.safe.mount == (-0.032, 0.0, pytest.approx(math.pi))  # base_footprint -> laser, from tf
    state.transforms = None
    scan("laser")
    assert node.safe.mount[2] == pytest.approx(math.pi)  # kept: a LiDAR does not move on the robot


def test_the_node_follows_an_exported_path_reference(monkeypatch):
    """The corridor study's file: the node's controller follows the path (numpy only), from the robot's start."""
    from smc_tune.model.scenario import load_scenario

    flat = dict(read_parameters(Path(__file__).parent.parent / "results" / "corridor" / "gains.yaml"))
    monkeypatch.setenv("ROS_DISTRO", "jazzy")
    state = ros_standin.install(flat)
    state.ok = True
    monkeypatch.syspath_prepend(str(PKG))
    import smc_tune_ros.node as mod

    node = mod.SMCControllerNode()
    sc = load_scenario(Path(__file__).parent.parent / "studies" / "scenarios" / "corridor.yaml")
    for t in (0.0, 10.0, 40.0):
        (hx, hy), _ = node.safe._base_ref(t)
        h, _ = sc.reference_at(t)
        assert (hx, hy) == pytest.approx(tuple(h), abs=1e-9)


def test_the_node_follows_a_path_received_on_its_topic_retimed_as_the_toolkit_does(monkeypatch):
    from smc_tune.runtime.pathref import PathSpline

    state, mod, node = _start(monkeypatch, path_topic="/plan")
    assert _tick(node, state, 1.0).linear.x > 0.0  # (the exported reference, anchored)
    msg = ros_standin.Path()
    pts = [(0.0, 0.0), (0.5, 0.0), (1.0, 0.3), (1.2, 0.9)]
    for x, y in pts:
        ps = ros_standin.PoseStamped()
        ps.pose.position.x, ps.pose.position.y = x, y
        msg.poses.append(ps)
    node.subs["/plan"][1](msg)
    sp = PathSpline.through(pts, speed=0.05, u_limit=0.19, w_limit=2.37, closed=False)  # (the file has no path)
    for t in (0.0, 7.0, 20.0):
        (hx, hy), _ = node.safe.ctrl.reference(t)
        h, _ = sp.at_time(t)
        assert (hx, hy) == pytest.approx((h[0, 0], h[1, 0]), abs=1e-9)
    assert node.safe.t0 is None and node.reference_sent is False  # (its clock starts at the next command)
    _tick(node, state, 1.1)
    assert node.safe.t0 == pytest.approx(1.1) and node.reference_sent
    bad = ros_standin.Path()
    node.subs["/plan"][1](bad)  # no pose: refused, the path kept
    assert [m for lv, m in node.logger.lines if lv == "warning" and "refused" in m]


def test_the_node_warns_when_its_control_rate_is_where_the_gains_chatter_without_lag(monkeypatch):
    # The shipped export is stable without lag at 10 Hz; at 40 Hz its derivative side breaks (Gains.stable_rates).
    _, _, node = _start(monkeypatch)
    assert not [m for lv, m in node.logger.lines if lv == "warning" and "control_rate" in m]
    _, _, fast = _start(monkeypatch, control_rate=40.0)
    msgs = [m for lv, m in fast.logger.lines if lv == "warning" and "control_rate 40 Hz is outside" in m]
    assert len(msgs) == 1 and "Gazebo" in msgs[0]


def _stamped(msg, t):
    msg.header.stamp = ros_standin.Time(int(t // 1), int(round((t % 1) * 1e9)))
    return msg


@pytest.mark.parametrize("offset,moves", [(0.0, True), (-0.1, True), (5.0, False), (-2.0, False)])
def test_message_ages_count_from_their_header_stamps(monkeypatch, offset, moves):
    # Odometry stamped `offset` s from the clock: 0.1 s old is fresh; 5 s ahead or 2 s old stops the robot,
    # though it was received just now.
    state, mod, node = _start(monkeypatch)
    state.time = 1.0
    node.subs["odom"][1](_stamped(ros_standin.odometry(0.02, 0.0, 0.0), 1.0 + offset))
    node.subs["scan"][1](ros_standin.LaserScan(ranges=WALLS, angle_min=0.0, angle_increment=math.radians(1.0),
                                               range_min=0.12, range_max=3.5))
    node.timers[0][1]()
    cmd = node.pubs["cmd_vel"].sent[-1]
    assert (cmd.linear.x > 0.0) is moves
    if not moves:
        assert "ahead of the clock" in node.pubs["~/mode"].sent[-1].data or "old" in node.pubs["~/mode"].sent[-1].data


def test_a_transform_a_little_older_than_the_last_message_is_the_pose_not_a_clock_jump(monkeypatch):
    # tf's latest transform is always a little behind the newest message: its stamp is its age, not the clock.
    state, mod, node = _start(monkeypatch, fixed_frame="odom")
    moved = 0
    for k in range(1, 30):
        t = 1.0 + 0.1 * k
        state.transforms = lambda target, source, t=t: ros_standin.transform(0.02 * t, 0.0, 0.0, t - 0.05)
        moved += _tick(node, state, t).linear.x > 0.0
    assert moved == 29 and node.safe.jumped is None


@pytest.mark.parametrize("value,moves", [(float("inf"), True), (float("nan"), False), (0.0, False)])
def test_an_open_scan_is_open_space_and_an_all_invalid_one_is_blind(monkeypatch, value, moves):
    # REP 117: +inf is "nothing within range_max" (Gazebo's empty world), NaN and the drivers' 0.0 are faults.
    state, mod, node = _start(monkeypatch)
    state.time = 1.0
    node.subs["odom"][1](ros_standin.odometry(0.02, 0.0, 0.0))
    node.subs["scan"][1](ros_standin.LaserScan(ranges=[value] * 360, angle_min=0.0,
                                               angle_increment=math.radians(1.0), range_min=0.12, range_max=3.5))
    node.timers[0][1]()
    assert (node.pubs["cmd_vel"].sent[-1].linear.x > 0.0) is moves
    if not moves:
        assert node.pubs["~/mode"].sent[-1].data.startswith("stopped: blind scan")


def test_ros2_param_set_of_a_gain_is_checked_and_taken_at_the_next_control_instant(monkeypatch):
    state, mod, node = _start(monkeypatch)
    _tick(node, state, 1.0)
    P = ros_standin.Parameter
    lp = node.get_parameter("lambda_p").value
    # lambda_d so large that lambda_p^2 > 4 lambda_d lambda_i fails: refused with the reason, nothing changes.
    bad, = node.set_parameters([P("lambda_d", lp * lp)])
    assert not bad.successful and "root condition" in bad.reason
    assert node.safe.ctrl.gains.lambda_d == node.get_parameter("lambda_d").value
    assert node.descriptors["lambda_p"].floating_point_range[0].to_value == 1e3
    ok, = node.set_parameters([P("lambda_p", 2.0 * lp)])
    assert ok.successful and node.safe.ctrl.gains.lambda_p == lp  # (not yet: at the next control instant)
    mem = dict(node.safe.ctrl._mem)
    node.timers[0][1]()
    assert node.safe.ctrl.gains.lambda_p == 2.0 * lp and node.safe.ctrl._P.lp == 2.0 * lp
    assert mem["ix"] != 0.0 and node.safe.ctrl._mem["ix"] != 0.0  # (the law's memory kept: no restart)
    ok, = node.set_parameters([P("avoidance.r_o", 0.2)])
    node.timers[0][1]()
    assert ok.successful and node.safe.ctrl.settings.avoidance.r_o == 0.2
    # (the rule's own checks: the release distance may not fall below R_o)
    bad, = node.set_parameters([P("avoidance.r_o", node.get_parameter("avoidance.release").value + 0.1)])
    assert not bad.successful and "must be >= avoidance.r_o" in bad.reason
    bad, = node.set_parameters([P("avoidance.w_avoid", 9.0)])
    assert not bad.successful and "w_avoid" in bad.reason


def test_the_node_is_a_lifecycle_node_that_waits_for_activate_without_autostart(monkeypatch):
    state, mod, node = _start(monkeypatch, autostart=False)
    assert node.lifecycle_state == "unconfigured" and not node.pubs  # nothing built, nothing sent
    node.trigger_configure()
    assert node.lifecycle_state == "inactive"
    state.time = 1.0
    node.subs["odom"][1](ros_standin.odometry(0.02, 0.0, 0.0))
    node.timers[0][1]()
    assert node.pubs["cmd_vel"].sent == []  # inactive: no command at all
    node.trigger_activate()
    assert _tick(node, state, 1.1).linear.x > 0.0
    node.trigger_deactivate()
    last = node.pubs["cmd_vel"].sent[-1]
    assert node.lifecycle_state == "inactive" and (last.linear.x, last.angular.z) == (0.0, 0.0)
    n = len(node.pubs["cmd_vel"].sent)
    _tick(node, state, 1.2)
    assert len(node.pubs["cmd_vel"].sent) == n  # (and nothing after)
    node.trigger_activate()  # the reference starts again from its start
    assert _tick(node, state, 1.3).linear.x > 0.0 and node.safe.t0 == 1.3


def test_with_autostart_the_node_configures_and_activates_itself(monkeypatch):
    state, mod, node = _start(monkeypatch)
    assert node.lifecycle_state == "active" and node.active


def test_diagnostics_say_ok_while_tracking_error_while_stopped_and_warn_while_inactive(monkeypatch):
    state, mod, node = _start(monkeypatch)
    S = ros_standin.DiagnosticStatus
    _tick(node, state, 1.0)
    node.timers[1][1]()
    st = node.pubs["/diagnostics"].sent[-1].status[0]
    values = {kv.key: kv.value for kv in st.values}
    assert st.level == S.OK and st.message == "tracking" and values["avoidance"] == "detour"
    assert values["odometry age [s]"] == "0.000" and values["gains (lambda_p, lambda_i, lambda_d, k)"].count(",") == 3
    _tick(node, state, 2.0, odom=False)  # odometry 1 s old: stopped
    node.timers[1][1]()
    st = node.pubs["/diagnostics"].sent[-1].status[0]
    assert st.level == S.ERROR and st.message.startswith("stopped: odometry 1.00 s old")
    node.trigger_deactivate()
    node.timers[1][1]()
    assert node.pubs["/diagnostics"].sent[-1].status[0].level == S.WARN
