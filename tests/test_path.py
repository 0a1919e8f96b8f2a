"""A reference along the user's own path (smc_tune.runtime.pathref): checked against the waypoints, a finely
sampled closed form of speed and curvature, the circle reference it approximates, and the engines' equality."""

import math

import numpy as np
import pytest
import yaml

from smc_tune.errors import InputError
from smc_tune.model.plant import load_profile
from smc_tune.model.scenario import load_scenario, scenario_from_dict
from smc_tune.runtime.ops import NP
from smc_tune.runtime.pathref import advance, evaluate, PathSpline
from smc_tune.sim import SimConfig, simulate

CORRIDOR = [[0.0, 0.0], [0.8, 0.0], [1.4, 0.1], [1.7, 0.5], [1.8, 1.2], [1.8, 2.0]]
G = [[1.0, 0.5, 1e-6, 0.01], [0.75, 0.4, 0.048, 0.0044]]


def _circle_points(n=16):
    th = np.linspace(0.0, 2 * np.pi, n + 1)[:-1]
    return [[float(0.5 + 0.5 * math.cos(a)), float(0.5 + 0.5 * math.sin(a))] for a in th]


@pytest.mark.parametrize("closed", [False, True])
def test_the_spline_passes_through_its_waypoints(closed):
    pts = _circle_points(9) if closed else CORRIDOR
    sp = PathSpline.through(pts, speed=0.05, u_limit=0.19, w_limit=2.37, closed=closed)
    hx, hy, _, _ = evaluate(NP, sp.view(), np.asarray(sp.x[:-1] if closed else sp.x))
    np.testing.assert_allclose(np.c_[hx, hy], np.asarray(pts), atol=1e-12)
    if not closed:  # (the end too; a closed one's end is its start)
        ex, ey, vx, vy = evaluate(NP, sp.view(), np.array([sp.end, sp.end + 1.0]))
        np.testing.assert_allclose([ex, ey], [[1.8, 1.8], [2.0, 2.0]], atol=1e-12)
        assert (vx == 0).all() and (vy == 0).all()  # it stops at its end


def _fine(sp, n=200001):
    """Speed and curvature of the spline from finely sampled positions (central differences in u)."""
    u = np.linspace(0.0, sp.end, n)
    hx, hy, _, _ = evaluate(NP, sp.view(), u)
    du = u[1] - u[0]
    dx, dy = np.gradient(hx, du), np.gradient(hy, du)
    ddx, ddy = np.gradient(dx, du), np.gradient(dy, du)
    kappa = np.abs(dx * ddy - dy * ddx) / np.hypot(dx, dy) ** 3
    return u[2:-2], kappa[2:-2]


def test_speed_is_the_set_speed_where_no_limit_binds_and_the_commands_stay_within_them_where_one_does():
    """On a gentle path the reference moves at 0.05 m/s to 1e-6; on a sharp one (a tight bend at 0.15 m/s
    with w_limit 0.3 rad/s) the timing law slows it so that w = v kappa stays within w_limit and v within u_limit, with
    kappa from finely sampled positions (not the spline's own derivatives)."""
    gentle = PathSpline.through(CORRIDOR, speed=0.05, u_limit=0.19, w_limit=2.37, closed=False)
    u, kappa = _fine(gentle)
    hx, hy, vx, vy = evaluate(NP, gentle.view(), u)
    v = np.hypot(vx, vy)
    free = kappa * 0.05 < 2.37 * (1 - 1e-3)
    assert free.all() and np.abs(v - 0.05).max() < 1e-6
    # Along time: positions a step apart are the speed times the step (the integrated parameter).
    h, _ = gentle.at_time(np.arange(0.0, 20.0, 0.01))
    step = np.hypot(*np.diff(h, axis=1))
    assert np.abs(step / 0.01 - 0.05).max() < 1e-5
    sharp_pts = [[0.0, 0.0], [0.5, 0.0], [0.6, 0.1], [0.6, 0.6]]
    sharp = PathSpline.through(sharp_pts, speed=0.15, u_limit=0.19, w_limit=0.3, closed=False)
    u, kappa = _fine(sharp)
    _, _, vx, vy = evaluate(NP, sharp.view(), u)
    v = np.hypot(vx, vy)
    assert (v * kappa <= 0.3 * (1 + 1e-4)).all() and (v <= 0.15 + 1e-12).all()
    binds = v * kappa > 0.3 * (1 - 1e-3)
    assert binds.any() and (v[binds] < 0.15 - 1e-3).any()  # it did slow down where the bend asked


def test_a_path_through_a_circles_points_tracks_as_the_circle_does():
    """The same gains on the paper's free circle and on a closed path through 16 of its points, the same
    random draws: ISE within 1 % on the ideal and the burger plant."""
    circ = load_scenario("paper_circle_free")
    path = scenario_from_dict({"name": "circle_path", "duration": circ.duration, "settle_time": circ.settle_time,
                               "reference": {"kind": "path", "waypoints": _circle_points(), "speed": 0.05,
                                             "closed": True}})
    for cfg in (SimConfig(), SimConfig(plant=load_profile("burger"))):
        ise = simulate(G, [circ, path], cfg, keys=[7, 7]).metrics["ise"]
        np.testing.assert_allclose(ise[:, 1], ise[:, 0], rtol=0.01)


@pytest.mark.parametrize("profile", ["ideal", "burger"])
def test_the_compiled_engine_equals_numpy_on_paths_mixed_with_a_closed_form(profile):
    cfg = SimConfig(plant=load_profile(profile))
    corridor = scenario_from_dict({"name": "corridor", "duration": 30.0, "settle_time": 5.0,
                                   "reference": {"kind": "path", "waypoints": CORRIDOR, "speed": 0.06},
                                   "obstacles": [{"kind": "box", "center": [1.05, 0.05], "size": [0.1, 0.1]}]})
    scs = [corridor, load_scenario("point_regulation")]
    a = simulate(G, scs, cfg, engine="numpy", traces=True)
    b = simulate(G, scs, cfg, engine="casadi", traces=True)
    for k in a.metrics:
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k], err_msg=k)
    for k in ("hdx", "hdy", "x", "y"):
        np.testing.assert_array_equal(a.traces[k], b.traces[k], err_msg=k)
    # The traced reference is the path's (the scenario's own account of it, integrated on a 10 ms grid: the
    # ideal plant's is the 100 ms control period, the midpoint rule's error between the two well below 1e-5 m).
    t = a.traces["t"][0, 0]
    h, _ = corridor.reference_at(t)
    np.testing.assert_allclose(a.traces["hdx"][0, 0], h[0], atol=1e-5)


def test_waypoints_from_a_csv_file_and_from_a_bags_nav_msgs_path_give_the_same_reference(tmp_path):
    from smc_tune.recordings.bag import Messages, write_bag

    xs, ys = [p[0] for p in CORRIDOR], [p[1] for p in CORRIDOR]
    (tmp_path / "points.csv").write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in CORRIDOR))
    M = Messages(0.0)
    write_bag(tmp_path / "plan", [("/plan", "nav_msgs/msg/Path", [(0.5, M.path(0.5, xs, ys))])])
    base = {"duration": 30.0, "settle_time": 5.0}
    inline = scenario_from_dict({**base, "name": "a", "reference": {"kind": "path", "waypoints": CORRIDOR}})
    for name, ref in (("csv", {"file": "points.csv"}), ("bag", {"bag": "plan", "topic": "/plan"})):
        f = tmp_path / f"{name}.yaml"
        f.write_text(yaml.safe_dump({**base, "name": name, "reference": {"kind": "path", **ref}}))
        sc = load_scenario(f)
        np.testing.assert_array_equal(sc.path.x, inline.path.x)
        np.testing.assert_array_equal(sc.path.c, inline.path.c)


@pytest.mark.parametrize("ref,needle", [
    ({"waypoints": [[0, 0], [1, 0]], "file": "p.csv"}, "one of waypoints, file or bag"),
    ({"waypoints": [[0, 0]]}, "waypoints"),
    ({"waypoints": [[0, 0], [0, 0], [1, 0]]}, "coincide"),
    ({"waypoints": [[0, 0], [1, 0]], "speed": 1.0}, "speed"),
    ({"file": "missing.csv"}, "not found"),
    ({"bag": "nowhere"}, "not a rosbag2 folder"),
    ({"waypoints": [[float(i), 0.0] for i in range(60)]}, "2 to 48 waypoints"),
])
def test_a_bad_path_is_one_message(tmp_path, ref, needle):
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump({"name": "s", "duration": 10.0, "settle_time": 1.0,
                                 "reference": {"kind": "path", **ref}}))
    with pytest.raises(InputError, match=needle):
        load_scenario(f)


def test_the_exported_file_carries_the_path_and_the_robots_controller_follows_it(tmp_path):
    """Export a path reference, read it back with the runtime (numpy only), and the deployable controller's
    reference is the simulator's; the integration of the path parameter is the simulator's midpoint rule."""
    from smc_tune.runtime.controller import SMCController
    from smc_tune.runtime.params import parameters_of
    from smc_tune.runtime.records import ControllerSettings, Gains
    from smc_tune.runtime.params import read_parameters, write_ros2

    sc = scenario_from_dict({"name": "c", "duration": 30.0, "settle_time": 5.0,
                             "reference": {"kind": "path", "waypoints": CORRIDOR, "speed": 0.06}})
    flat = parameters_of(Gains(1.0, 0.5, 1e-6, 0.01), ControllerSettings(), sc.ref_coefficients, (0, 0, 0),
                         path=sc.path.params())
    p = write_ros2(tmp_path / "g.yaml", flat)
    ctrl = SMCController.from_file(p)
    for t in (0.0, 3.3, 12.0, 29.0):
        (hx, hy), (vx, vy) = ctrl.reference(t)
        h, v = sc.reference_at(t)
        assert (hx, hy) == pytest.approx(tuple(h), abs=1e-9) and (vx, vy) == pytest.approx(tuple(v), abs=1e-9)
    assert len(read_parameters(p)["reference.path.knots"]) == len(CORRIDOR)
    u = np.array([0.0])
    for _ in range(100):
        u = advance(NP, sc.path.view(), u, 0.01)
    # One second at 0.06 m/s: the arc length from u = 0 to the integrated u (finely sampled) is 0.06 m.
    us = np.linspace(0.0, float(u[0]), 20001)
    hx, hy, _, _ = evaluate(NP, sc.path.view(), us)
    assert float(np.hypot(np.diff(hx), np.diff(hy)).sum()) == pytest.approx(0.06, rel=1e-6)


@pytest.mark.parametrize("closed", [False, True])
def test_the_robots_numpy_only_spline_is_scipys(closed):
    pts = _circle_points(11) if closed else CORRIDOR
    a = PathSpline.through(pts, speed=0.05, u_limit=0.19, w_limit=2.37, closed=closed)
    b = PathSpline.through(pts, speed=0.05, u_limit=0.19, w_limit=2.37, closed=closed, numpy_only=True)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_allclose(b.c, a.c, rtol=0, atol=1e-12)
