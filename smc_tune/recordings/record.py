"""Simulated runs written as ROS 2 recordings, with the robot's own topics and types.

``smc-tune record`` simulates a controller (an exported gains file, or rows of a
study's results) on a scenario or family member and writes a rosbag2 folder
(MCAP by default) that opens in Foxglove, RViz or ``ros2 bag play`` beside a
real recording:

==================  ================================  =======================================
topic               type                              what
==================  ================================  =======================================
``/cmd_vel``        ``geometry_msgs/msg/Twist``       the law's command, at its send time
``/odom``           ``nav_msgs/msg/Odometry``         the encoders' pose and twist, stamped at
                                                      the sample, received ``odom_latency`` later
``/tf``             ``tf2_msgs/msg/TFMessage``        ``odom -> base_footprint`` with each odometry
``/scan``           ``sensor_msgs/msg/LaserScan``     each rotation of the LDS-01 (beam ``j`` from
                                                      the pose of its own instant when rolling),
                                                      stamped at its end, received ``scan_latency``
                                                      later; lost scans are missing
``/ground_truth``   ``nav_msgs/msg/Odometry``         the true pose at every physics step (as a
                                                      motion-capture system would give it)
``/tf_static``      ``tf2_msgs/msg/TFMessage``        ``base_footprint -> base_scan`` (transient local)
``/reference``      ``nav_msgs/msg/Path``             the reference of the offset point (transient local)
``/obstacles``      ``visualization_msgs/msg/MarkerArray``  boxes and cylinders, once a second (transient local)
==================  ================================  =======================================

The bag is rosbag2 metadata version 8 by default (Humble's ``ros2 bag`` reads it, and later ones), its storage
file named after it; its clock starts at 0 unless ``start`` (``--start now``) puts it on the wall clock (else
play it with ``ros2 bag play --clock`` and run RViz with ``use_sim_time:=true``).

The odometry frame is the scenario's world frame (the simulated odometry starts
at the true start pose).  The run's poses and commands are those of
``smc-tune simulate`` to the last bit (the same kernel, seed and case key); the
scans are cast again from the recorded poses, with range noise of the plant's
``noise_sigma`` drawn from the record's own seed (so a bag's ranges are not
the draws the controller saw), and lost scans drawn with ``scan_drop``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..model.lidar import LidarConfig, raycast, sensor_pose, step_beams
from ..runtime.ops import NP
from ..runtime.records import N_GAINS
from ..sim import SimConfig, Simulator
from ..sim.openloop import Trajectory
from .bag import Messages, write_bag

__all__ = ["RecordedRun", "simulate_run", "run_streams", "record_run"]


@dataclass
class RecordedRun(Trajectory):
    """A rollout at every physics step (1-D arrays over the steps up to its end)."""

    u_cmd: np.ndarray  #: the law's command (at control steps)
    w_cmd: np.ndarray
    tau: np.ndarray  #: send time of the command of a control step
    metrics: dict
    n_ctrl: int
    physics_rate: float


def simulate_run(gains, scenario, config: SimConfig, *, seed: int = 0, plant=None, key=None) -> RecordedRun:
    """One rollout traced at every physics step (the kernel, seed and key of ``smc-tune simulate``)."""
    sim = Simulator([scenario], config, seed=seed, plants=None if plant is None else [plant],
                    keys=None if key is None else [key])
    res = sim.run(np.asarray(gains, float).reshape(1, N_GAINS), traces=True, trace_every_step=True)
    tr = {k: v[0, 0] for k, v in res.traces.items()}
    m = {k: float(v[0, 0]) for k, v in res.metrics.items()}
    on = config if plant is None else config.with_plant(plant)
    f = on.physics_rate
    end = m["collision_time"] if m["collided"] > 0.5 else scenario.duration
    n = min(len(tr["t"]), int(round(end * f)) + 1)
    return RecordedRun(t=tr["t"][:n], x=tr["x"][:n], y=tr["y"][:n], psi=tr["psi"][:n], xo=tr["xo"][:n],
                       yo=tr["yo"][:n], psio=tr["psio"][:n], u=tr["u"][:n], w=tr["w"][:n],
                       u_cmd=tr["u_cmd"][:n], w_cmd=tr["w_cmd"][:n], tau=tr["tau"][:n], metrics=m,
                       n_ctrl=on.steps_per_control, physics_rate=f)


def _scans(run: RecordedRun, scenario, config: SimConfig, plant, rng):
    """``[(stamp, bag time, ranges), ...]``: each rotation (rolling) or snapshot, as the driver publishes it."""
    lid: LidarConfig = config.lidar
    f = run.physics_rate
    n_scan, phase = plant.scan_steps(f)
    obstacles = scenario.obstacle_list()
    sx, sy = sensor_pose(run.x, run.y, np.cos(run.psi), np.sin(run.psi), lid.offset_x)
    n = len(run.t)
    out = []
    # Beam j of a rotation is taken at its step i (the simulator's lidar.step_beams).
    j0, j1 = step_beams(NP, np.arange(n_scan, dtype=float), lid.n_beams / n_scan)
    beam_step = np.zeros(lid.n_beams, dtype=int)
    for i, (a, b) in enumerate(zip(j0.astype(int), j1.astype(int))):
        beam_step[a:b + 1] = i
    r = 0
    while True:
        k0 = phase + r * n_scan  # rotation r takes steps k0 .. k0 + n_scan - 1 ...
        k_pub = k0 + n_scan  # ... and is published as the next begins
        if k_pub >= n:
            break
        if plant.scan_rolling:
            if obstacles:
                raw = _true_ranges(sx[k0:k_pub], sy[k0:k_pub], run.psi[k0:k_pub], obstacles, lid)
                true = raw[beam_step, np.arange(lid.n_beams)]
            else:
                true = np.full(lid.n_beams, np.inf)
            hit = np.isfinite(true)
        else:
            k = k_pub
            raw = _true_ranges(sx[k:k + 1], sy[k:k + 1], run.psi[k:k + 1], obstacles, lid) if obstacles else None
            true = raw[0] if raw is not None else np.full(lid.n_beams, np.inf)
            hit = np.isfinite(true)
        noisy = np.where(hit, true + plant.noise_sigma * rng.standard_normal(lid.n_beams), np.inf)
        ranges = np.where(np.isfinite(noisy) & (noisy >= lid.range_min) & (noisy <= lid.range_max), noisy,
                          lid.no_return)
        t_pub = run.t[k_pub]
        if not rng.uniform() < plant.scan_drop:
            out.append((t_pub, t_pub + plant.scan_latency, ranges))
        r += 1
    return out


def _true_ranges(sx, sy, psi, obstacles, lid: LidarConfig):
    """Noise-free first-hit ranges (inf: no hit) of every beam from each pose."""
    big = replace(lid, range_min=1e-9, range_max=1e9)
    r = raycast(sx, sy, psi, obstacles, big, None)
    return np.where(r > 0.0, r, np.inf)


def run_streams(run: RecordedRun, scenario, config: SimConfig, *, plant=None, seed: int = 0,
                t0: float = 0.0) -> list:
    """The topics of a run: ``[(topic, msgtype, [(bag time, message), ...](, latched)), ...]``; ``t0`` [s] is
    added to every message's stamp (:func:`record_run` adds it to the bag times)."""
    plant = plant or config.plant
    M = Messages(t0)
    rng = np.random.default_rng([int(seed), 0x5CA7])
    f = run.physics_rate
    n_odom = int(round(f / plant.odom_rate)) if plant.odom_rate else 1
    ks = np.arange(len(run.t))
    cmd = [(float(run.tau[k]), M.twist(float(run.u_cmd[k]), float(run.w_cmd[k])))
           for k in ks[::run.n_ctrl]]
    odom, tf = [], []
    for k in ks[::n_odom]:
        t = float(run.t[k])
        odom.append((t + plant.odom_latency, M.odometry(t, run.xo[k], run.yo[k], run.psio[k], run.u[k], run.w[k])))
        tf.append((t + plant.odom_latency, M.tf(t, run.xo[k], run.yo[k], run.psio[k])))
    truth = [(float(run.t[k]), M.odometry(float(run.t[k]), run.x[k], run.y[k], run.psi[k], 0.0, 0.0,
                                          child="base_footprint_true")) for k in ks]
    lid = config.lidar
    scans = [(tb, M.scan(tp, r, angle_increment=math.radians(lid.angle_increment_deg),
                         time_increment=1.0 / (plant.scan_rate * lid.n_beams) if plant.scan_rolling else 0.0,
                         scan_time=1.0 / plant.scan_rate, range_min=lid.published_limits[0],
                         range_max=lid.published_limits[1]))
             for tp, tb, r in _scans(run, scenario, config, plant, rng)]
    ts = np.arange(0.0, scenario.duration + 1e-9, 0.5)
    ref = np.array([scenario.reference_at(t)[0] for t in ts])
    streams = [("/cmd_vel", "geometry_msgs/msg/Twist", cmd), ("/odom", "nav_msgs/msg/Odometry", odom),
               ("/tf", "tf2_msgs/msg/TFMessage", tf), ("/scan", "sensor_msgs/msg/LaserScan", scans),
               ("/ground_truth", "nav_msgs/msg/Odometry", truth),
               ("/reference", "nav_msgs/msg/Path", [(0.0, M.path(0.0, ref[:, 0], ref[:, 1]))], True),
               # Where the scan is taken on the robot (as the TurtleBot3's robot_state_publisher has it), latched:
               ("/tf_static", "tf2_msgs/msg/TFMessage",
                [(0.0, M.tf(0.0, lid.offset_x, 0.0, 0.0, frame="base_footprint", child="base_scan"))], True)]
    obs = scenario.obstacle_list()
    if obs:
        streams.append(("/obstacles", "visualization_msgs/msg/MarkerArray",
                        [(float(t), M.markers(float(t), obs)) for t in np.arange(0.0, run.t[-1] + 1e-9, 1.0)],
                        True))
    return streams


def record_run(path, gains, scenario, config: SimConfig, *, seed: int = 0, plant=None, key=None,
               storage: str = "mcap", version: int = 8, start: float = 0.0) -> tuple[Path, RecordedRun]:
    """Simulate and write one run as a rosbag2 folder; returns its path and the run.

    ``version``: the rosbag2 metadata version (8: Humble and later; 9: Jazzy and later); ``start`` [s since the
    epoch]: when the recording starts (0: the run's own clock, as simulated; ``time.time()`` for wall-clock
    stamps, which RViz and Foxglove show without ``--clock``)."""
    if not (0 <= int(seed) < 2**26):
        raise InputError(f"--seed must be in [0, 2**26), got {seed}")
    if not (isinstance(start, (int, float)) and math.isfinite(start) and 0.0 <= start < 2**31):
        raise InputError(f"--start must be 'now' or seconds since 1970 in [0, 2**31), got {start!r}")
    run = simulate_run(gains, scenario, config, seed=seed, plant=plant, key=key)
    out = write_bag(path, run_streams(run, scenario, config, plant=plant, seed=seed, t0=start), storage=storage,
                    version=version, t0=start)
    return out, run
