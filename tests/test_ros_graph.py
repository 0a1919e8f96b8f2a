"""The node in a real ROS 2 graph: real rclpy (the Jazzy wheels) over DDS on localhost, against the TurtleBot3
twin (``smc_tune_ros.twin``), each a process of its own in an isolated domain.

The Python they run in is ``SMC_TUNE_ROS_PYTHON`` when set, else a venv of its own that the first of them builds
from the package registry (``ros-jazzy-rclpy[fastrtps]``, the message wheels and the toolkit's runtime
dependencies; about 30 s, kept in the cache folder beside the compiled kernels).  Where the registry cannot be
reached they are skipped with pip's reason.  The fast tests of the node's logic are ``test_ros_node.py``
(against a stand-in).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from smc_tune.model.plant import load_lidar, load_profile
from smc_tune.model.scenario import load_scenario
from smc_tune.runtime.params import load_gains
from smc_tune.sim import SimConfig, simulate

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ros" / "smc_tune_ros"
GAINS = ROOT / "results" / "paper_circle" / "gains.yaml"
#: What the venv holds: ROS 2 Jazzy's Python client over Fast DDS, the messages, and what the node's and the twin's
#: imports of the toolkit need.
ROS_WHEELS = ("ros-jazzy-rclpy[fastrtps]", "ros-jazzy-geometry-msgs", "ros-jazzy-sensor-msgs", "ros-jazzy-nav-msgs",
              "ros-jazzy-std-msgs", "ros-jazzy-builtin-interfaces", "ros-jazzy-rcl-interfaces",
              "ros-jazzy-diagnostic-msgs", "ros-jazzy-lifecycle-msgs",
              "numpy", "scipy", "pyyaml", "pydantic")

pytestmark = pytest.mark.slow


def _ros_python() -> str:
    """A Python that imports rclpy: ``SMC_TUNE_ROS_PYTHON``, or the cached venv (built once, under a lock)."""
    if os.environ.get("SMC_TUNE_ROS_PYTHON"):
        return os.environ["SMC_TUNE_ROS_PYTHON"]
    import fcntl

    from smc_tune.sim.engines import kernel_cache_dir, machine_tag

    import hashlib

    key = hashlib.sha256(" ".join(ROS_WHEELS).encode()).hexdigest()[:8]  # (a new wheel list: a new venv)
    venv = kernel_cache_dir().parent / f"ros-jazzy-venv-{machine_tag()}-{key}"  # (beside the kernels' own folder)
    venv.parent.mkdir(parents=True, exist_ok=True)
    py = venv / "bin" / "python"
    with open(venv.parent / f"{venv.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # (two test workers: one builds, the other waits)
        ok = venv / ".complete"
        if not ok.exists():
            subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True)
            r = subprocess.run([str(py), "-m", "pip", "install", "-q", *ROS_WHEELS], capture_output=True, text=True)
            if r.returncode != 0:
                pytest.skip(f"the ROS 2 Jazzy wheels did not install from the package registry: "
                            f"{(r.stderr or r.stdout).strip().splitlines()[-1:]}")
            ok.write_text("")
    return str(py)


@pytest.fixture(scope="module")
def ros_python():
    return _ros_python()


def _env(domain: int) -> dict:
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{PKG}", ROS_DISTRO="jazzy", ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env.pop("PYTHONHOME", None)
    return env


def _graph(ros_python, tmp_path, domain, seconds, twin_args=(), node_args=(), stop=signal.SIGINT):
    """Run the twin and the node together for ``seconds``, stop the node with ``stop``, then the twin; the twin's
    log as arrays and the node's output."""
    log = tmp_path / f"twin{domain}.csv"
    env = _env(domain)
    twin = subprocess.Popen([ros_python, "-m", "smc_tune_ros.twin", "--ros-args", "-p", f"log:={log}",
                             *[a for kv in twin_args for a in ("-p", kv)]], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(2.0)
    node = subprocess.Popen([ros_python, "-m", "smc_tune_ros.node", "--ros-args", "--params-file", str(GAINS),
                             "-p", "pose_source:=odom", *[a for kv in node_args for a in ("-p", kv)]],
                            env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(seconds)
        node.send_signal(stop)
        out_node = node.communicate(timeout=20)[0]
        time.sleep(0.5)
    finally:
        for p in (node, twin):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        out_twin = twin.communicate(timeout=20)[0]
        node.kill() if node.poll() is None else None
    return np.genfromtxt(log, delimiter=",", names=True), out_node, out_twin


def _moving_from(d):
    return int(np.argmax(np.abs(d["u"]) + np.abs(d["w"]) > 0)) - 1


def _tracking(d, scenario):
    """ISE over the first 20 s of the tracked point against the scenario's reference, and |e| at 20 s, the
    clock starting with the first command (the node's own t = 0)."""
    k0 = _moving_from(d)
    t = d["t"][k0:] - d["t"][k0]
    cx, cy = load_scenario(scenario).reference.coefficients()
    ref = lambda c, t: c[0] + c[1] * t + c[2] * np.cos(c[3] * t + c[4])  # noqa: E731
    hx = d["x"][k0:] + 0.1 * np.cos(d["psi"][k0:])
    hy = d["y"][k0:] + 0.1 * np.sin(d["psi"][k0:])
    e2 = (ref(cx, t) - hx) ** 2 + (ref(cy, t) - hy) ** 2
    m = t <= 20.0
    return float(np.trapezoid(e2[m], t[m])), float(np.sqrt(e2[m][-1]))


def test_in_gazebos_empty_world_the_node_tracks_as_the_simulator_says(ros_python, tmp_path):
    # Every return +inf (REP 117: nothing in range): the node drives, and tracks the free circle as
    # `smc-tune simulate` on the gazebo profile says (a kinematic twin without lag is that profile's plant).
    d, out, _ = _graph(ros_python, tmp_path, 61, 24.0, twin_args=["scenario:=paper_circle_free", "scan_layout:=gazebo"])
    ise, e20 = _tracking(d, "paper_circle_free")
    gains, settings = load_gains(GAINS, with_settings=True)
    cfg = SimConfig(controller=settings, plant=load_profile("gazebo"), lidar=load_lidar("gazebo"))
    tr = simulate(gains.as_array()[None, :], [load_scenario("paper_circle_free")], cfg, traces=True).traces
    tt, ee = tr["t"][0, 0], tr["ex"][0, 0] ** 2 + tr["ey"][0, 0] ** 2
    want = float(np.trapezoid(ee[tt <= 20.0], tt[tt <= 20.0]))
    assert e20 < 0.05, out
    assert ise == pytest.approx(want, rel=0.10), out
    # SIGINT: the last command the robot received is zero.
    assert d["u"][-1] == 0.0 and d["w"][-1] == 0.0


@pytest.mark.parametrize("profile,domain", [("burger", 62), ("burger_lds02", 63)])
def test_with_a_box_on_the_path_the_node_avoids_it_without_contact(ros_python, tmp_path, profile, domain):
    # The paper's circle with its first box at about 20 s, LDS-01 or LDS-02 scans in the driver's layout
    # (invalid returns 0.0); the footprint's clearance to every box, exact, stays positive; SIGTERM stops it.
    d, out, _ = _graph(ros_python, tmp_path, domain, 40.0, twin_args=["scenario:=paper_circle", f"profile:={profile}"],
                       stop=signal.SIGTERM)
    sc = load_scenario("paper_circle")
    k0 = _moving_from(d)
    assert d["t"][-1] - d["t"][k0] > 30.0, out  # it ran
    clear = min(_box_gap(ob, x, y, p) for ob in sc.obstacle_list()
                for x, y, p in zip(d["x"][k0::5], d["y"][k0::5], d["psi"][k0::5]))
    assert clear > 0.0, out
    # The robot went past the first box (not stopped before it): the circle's first box is at the top.
    assert d["x"][k0:].min() < 0.3, out
    assert d["u"][-1] == 0.0 and d["w"][-1] == 0.0


def _box_gap(ob, x, y, psi, half_len=0.069, half_wid=0.089, back=0.032):
    """The smallest distance from the Burger's footprint outline (138 x 178 mm about a point 3.2 cm behind the
    axle, sampled every 3.5-4.5 mm) to a box, by the box's signed distance (negative: the outline is inside)."""
    c, s = np.cos(psi), np.sin(psi)
    u = np.linspace(-1, 1, 41)
    # The footprint's outline, sampled.
    px = np.concatenate([u * half_len, np.full(41, half_len), u * half_len, np.full(41, -half_len)]) - back
    py = np.concatenate([np.full(41, half_wid), u * half_wid, np.full(41, -half_wid), u * half_wid])
    wx, wy = x + c * px - s * py, y + s * px + c * py
    cz, sz = np.cos(ob.yaw), np.sin(ob.yaw)
    lx, ly = cz * (wx - ob.center[0]) + sz * (wy - ob.center[1]), -sz * (wx - ob.center[0]) + cz * (wy - ob.center[1])
    dx, dy = np.abs(lx) - ob.size[0] / 2, np.abs(ly) - ob.size[1] / 2
    out = np.hypot(np.maximum(dx, 0), np.maximum(dy, 0))
    inside = (dx < 0) & (dy < 0)
    return float(np.min(np.where(inside, np.maximum(dx, dy), out)))


@pytest.mark.parametrize("what", ["odom", "scan"])
def test_when_odometry_or_scans_stop_the_robot_stops_within_0_6_s(ros_python, tmp_path, what):
    d, out, _ = _graph(ros_python, tmp_path, 64 if what == "odom" else 65, 16.0,
                       twin_args=["scenario:=paper_circle_free", "scan_layout:=gazebo", f"{what}_stops_at:=10.0"])
    stopped = d["t"][(d["t"] > 10.0) & (np.abs(d["u"]) + np.abs(d["w"]) == 0.0)]
    assert stopped.size and stopped[0] - 10.0 < 0.6, out
    assert np.all(np.abs(d["u"][d["t"] > stopped[0]]) + np.abs(d["w"][d["t"] > stopped[0]]) == 0.0)


@pytest.mark.parametrize("stamped", [False, True])
def test_enable_stamped_cmd_vel_chooses_twist_or_twiststamped(ros_python, tmp_path, stamped):
    # The twin listens for the type given; the node publishes what enable_stamped_cmd_vel says: the robot moves.
    v = "true" if stamped else "false"
    d, out, _ = _graph(ros_python, tmp_path, 66 + stamped, 8.0, twin_args=["scenario:=paper_circle_free", "scan_layout:=gazebo",
                                                                f"enable_stamped_cmd_vel:={v}"],
                       node_args=[f"enable_stamped_cmd_vel:={v}"])
    assert np.abs(d["u"]).max() > 0.05, out


#: A lifecycle client in the graph: ``transition id`` per argument, each after the given delay [s].
LIFECYCLE_CLIENT = """
import sys, time
import rclpy
from lifecycle_msgs.srv import ChangeState
rclpy.init()
node = rclpy.create_node("lifecycle_client")
cli = node.create_client(ChangeState, "/smc_controller/change_state")
assert cli.wait_for_service(timeout_sec=20.0), "no /smc_controller/change_state"
for arg in sys.argv[1:]:
    delay, tid = arg.split(":")
    time.sleep(float(delay))
    req = ChangeState.Request()
    req.transition.id = int(tid)
    fut = cli.call_async(req)
    rclpy.spin_until_future_complete(node, fut, timeout_sec=10.0)
    print("transition", tid, fut.result().success, flush=True)
rclpy.shutdown()
"""


def test_the_lifecycle_activates_and_deactivates_in_the_graph(ros_python, tmp_path):
    # autostart:=false: nothing moves until activate (transition 3, after configure 1); deactivate (4) leaves a
    # zero command, and nothing moves after it.
    env = _env(68)
    client = subprocess.Popen([ros_python, "-c", LIFECYCLE_CLIENT, "4:1", "1:3", "6:4"], env=env, cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    d, out, _ = _graph(ros_python, tmp_path, 68, 16.0, twin_args=["scenario:=paper_circle_free",
                                                                 "scan_layout:=gazebo"],
                       node_args=["autostart:=false"])
    said = client.communicate(timeout=30)[0]
    assert said.count("True") == 3, said + out
    moving = np.abs(d["u"]) + np.abs(d["w"]) > 0.0
    t_on, t_off = d["t"][moving][0], d["t"][moving][-1]
    assert t_on > 4.0 and 4.0 < t_off - t_on < 8.0, (t_on, t_off, out)  # moved only while active (about 6 s)
    assert d["u"][-1] == 0.0 and d["w"][-1] == 0.0


DIAGNOSTICS_LISTENER = """
import sys, time
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
rclpy.init()
node = rclpy.create_node("diagnostics_listener")
got = []
node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: got.extend(m.status), 10)
end = time.time() + float(sys.argv[1])
while time.time() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
for st in got[-3:]:
    print(int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level), st.message, flush=True)
rclpy.shutdown()
"""


def test_the_node_reports_on_diagnostics(ros_python, tmp_path):
    env = _env(69)
    listener = subprocess.Popen([ros_python, "-c", DIAGNOSTICS_LISTENER, "12"], env=env, cwd=tmp_path,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    d, out, _ = _graph(ros_python, tmp_path, 69, 8.0, twin_args=["scenario:=paper_circle_free", "scan_layout:=gazebo"])
    said = listener.communicate(timeout=30)[0].strip().splitlines()
    assert said and said[-1].split(" ", 1) == ["0", "tracking"], said  # OK, tracking
