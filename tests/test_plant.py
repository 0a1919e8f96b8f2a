"""The realistic plant against theory: timing, contact, slip, odometry, noise, and the profiles."""

import math

import numpy as np
import pytest

from smc_tune.errors import InputError
from smc_tune.model.plant import PLANT_FIELDS, PlantConfig, list_profiles, load_profile, read_profile
from smc_tune.model.scenario import scenario_from_dict
from smc_tune.runtime.ops import NP
from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings
from smc_tune.sim import SimConfig, simulate
from smc_tune.sim.engines import NumpyEngine
from smc_tune.sim.layout import Layout, Structure

# A plant with the realistic timing grid but no randomness: 100 Hz physics, 10 Hz control.
GRID = PlantConfig(physics_rate=100.0)
DTP = 0.01
V = 0.22  # the spec limit: a far target saturates u there from the first instant


def _drive(duration=20.0, obstacles=(), target=(5.0, 0.0)):
    """Drive straight along +x at the speed limit (the target is far; e_y = 0 keeps w = 0)."""
    return scenario_from_dict({"name": "drive", "duration": duration, "settle_time": duration / 2,
                               "reference": {"kind": "point", "position": list(target)},
                               "obstacles": [dict(o) for o in obstacles]})


DRIVE_GAINS = [[1.0, 0.5, 0.0, 0.0]]
NO_AVOID = ControllerSettings(avoidance=AvoidanceSettings(enabled=False))


def _states(cfg, sc, gains, n):
    """The numpy engine's state before each of n physics steps (dicts of floats)."""
    L = Layout(Structure.of(cfg, sum(o.kind == "box" for o in sc.obstacle_list()), 0))
    Pm = L.param_matrix(gains, cfg, [sc])
    Z = L.initial_state([sc], 1, cfg)
    eng = NumpyEngine(L)
    P = L.unpack_params(Pm)
    out = []
    for _ in range(n):
        out.append({k: float(v[0]) for k, v in L.unpack_state(Z).items()})
        Z = eng._step(P, Z)
    return out


# -- profiles ----------------------------------------------------------------------------------

def test_profiles_load_and_ideal_is_the_paper_reading():
    assert set(list_profiles()) >= {"ideal", "burger"}
    assert load_profile("ideal") == PlantConfig()  # SimConfig() reads the paper as before


def test_every_number_of_the_burger_profile_names_its_source():
    prof = read_profile("burger")
    for f in PLANT_FIELDS:
        assert f in prof.sources and len(prof.sources[f]) > 10, f
    assert prof.plant.limits == "firmware" and prof.plant.quantize and prof.plant.odom_rate == 20.0


def test_the_remote_profile_names_its_sources_and_spans_the_reported_wifi_latencies():
    prof = read_profile("burger_remote")
    for f in PLANT_FIELDS:
        assert f in prof.sources and len(prof.sources[f]) > 10, f
    p = prof.plant
    lo, hi = p.cmd_latency + p.odom_latency, p.cmd_latency + p.cmd_latency_jitter + p.odom_latency
    assert 0.1 <= lo and hi <= 0.3 + 1e-9  # command to odometry: the 50-300 ms of the reports
    assert p.scan_latency_jitter > 0 and p.cmd_latency_jitter > 0


def test_the_gazebo_profile_names_its_sources_and_is_exact_where_the_simulator_is():
    """turtlebot3_gazebo's Burger: every number sourced; no clamp, truncation, latency or lag; exact 30 Hz
    odometry (no slip, true radii and track), so the odometry's ISE is the true pose's to the bit; a free run
    commands what the law asks, unclipped, and the LiDAR publishes +inf for no return."""
    from smc_tune.model.lidar import MODELS
    from smc_tune.model.plant import load_lidar

    prof = read_profile("gazebo")
    for f in PLANT_FIELDS:
        assert f in prof.sources and len(prof.sources[f]) > 10, f
    p = prof.plant
    assert (p.limits, p.wheel_max, p.quantize, p.cmd_latency, p.lag_tau) == ("none", None, False, 0.0, 0.0)
    assert p.odom_rate == 30.0 and not p.scan_rolling and p.noise_sigma == 0.01
    assert not p.odometry_differs
    lid = load_lidar("gazebo")
    assert MODELS[lid.model][2] == math.inf and (lid.range_min, lid.range_max, lid.offset_x) == (0.12, 3.5, -0.032)
    cfg = SimConfig(plant=load_profile("gazebo"), lidar=lid)
    res = simulate([[1.0, 0.5, 1e-6, 0.01]], ["paper_circle_free"], cfg, seed=0)
    assert res.metrics["ise_odom"][0, 0] == res.metrics["ise"][0, 0]


def test_a_bad_profile_names_the_field_and_line(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("name: p\nplant:\n  cmd_latency: 0.1\n  odom_rat: 20.0\n")
    with pytest.raises(InputError, match=r"p.yaml:4: plant.odom_rat: unknown key"):
        load_profile(p)
    p.write_text("name: p\nplant:\n  scan_drop: 1.5\n")
    with pytest.raises(InputError, match="scan_drop"):
        load_profile(p)
    with pytest.raises(InputError, match="unknown plant profile"):
        load_profile("mars")


# -- contact ------------------------------------------------------------------------------------

@pytest.mark.parametrize("plant", [GRID, PlantConfig(physics_rate=1000.0)])
def test_a_straight_drive_into_a_wall_touches_at_the_analytic_instant(plant):
    # Footprint front edge: x + rect_offset + length / 2 = x + 0.037; the wall's face at 0.95 m.
    sc = _drive(obstacles=[{"kind": "box", "center": [1.0, 0.0], "size": [0.1, 1.0]}])
    m = simulate(DRIVE_GAINS, [sc], SimConfig(plant=plant, controller=NO_AVOID)).row()
    t_star = (0.95 - 0.037) / V
    dtp = 1.0 / plant.physics_rate
    assert m["collided"] == 1.0
    assert t_star < m["collision_time"] <= t_star + dtp + 1e-12  # within one physics step, never early
    assert m["collision_x"] == pytest.approx(V * m["collision_time"], abs=1e-12)
    assert -V * dtp <= m["min_clearance"] < 0.0


# -- timing ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("latency", [0.03, 0.25])
def test_command_latency_shifts_the_applied_commands_by_itself(latency):
    # Free run, closed loop; the wheels must follow the commands exactly `latency` late.
    sc = scenario_from_dict({"name": "c", "duration": 4.0, "settle_time": 1.0, "start": {"x": 0, "y": 0, "psi": 0},
                             "reference": {"kind": "circle", "center": [0.5, 0.5], "radius": 0.5}})
    cfg = SimConfig(plant=GRID.replace(cmd_latency=latency), controller=NO_AVOID)
    st = _states(cfg, sc, [[1.0, 0.5, 1e-6, 0.05]], 400)
    sent = {round(s["kp"]): (st[i + 1]["cq_vr0"], st[i + 1]["cq_vl0"]) for i, s in enumerate(st[:-1])
            if s["kc"] == 0}
    shift = round(latency / DTP)
    checked = 0
    for i in range(1, len(st) - 1):
        k = round(st[i]["kp"])
        applied = (st[i + 1]["wr"], st[i + 1]["wl"])  # no lag: the wheels take the arrived command
        issued = max((kk for kk in sent if kk + shift <= k), default=None)
        expected = sent[issued] if issued is not None else (0.0, 0.0)
        assert applied == expected, k
        checked += issued is not None
    assert checked > 300


def test_jittered_latency_keeps_order_and_stays_within_its_band():
    # Wi-Fi: each command arrives cmd_latency plus U[0, jitter) after it is sent, never before the one sent
    # before it; the draws spread over the band (mean about half of it).
    sc = scenario_from_dict({"name": "c", "duration": 30.0, "settle_time": 1.0, "start": {"x": 0, "y": 0, "psi": 0},
                             "reference": {"kind": "circle", "center": [0.5, 0.5], "radius": 0.5}})
    lat, jit = 0.08, 0.12
    cfg = SimConfig(plant=GRID.replace(cmd_latency=lat, cmd_latency_jitter=jit), controller=NO_AVOID)
    st = _states(cfg, sc, [[1.0, 0.5, 1e-6, 0.05]], 3000)
    arrivals, delays = [], []
    for i, s in enumerate(st[:-1]):
        if s["kc"] == 0:  # a control instant: the command is queued in slot 0
            sent, arrive = s["kp"] * DTP, st[i + 1]["cq_t0"]
            delays.append(arrive - sent)
            arrivals.append(arrive)
    d = np.array(delays)
    assert np.all(np.diff(arrivals) >= 0)                       # in order
    assert d.min() >= lat - 1e-9 and d.max() < lat + jit + 1e-9  # within the band (held back: still inside)
    assert abs(np.mean(d) - (lat + jit / 2)) < 0.015            # 300 draws: sd of the mean ~ 2 ms
    assert np.ptp(d) > 0.8 * jit


def test_wheel_lag_is_first_order_with_its_time_constant():
    sc = _drive(duration=2.0)
    tau = 0.2
    cfg = SimConfig(plant=GRID.replace(lag_tau=tau), controller=NO_AVOID)
    st = _states(cfg, sc, DRIVE_GAINS, 60)
    # Step to V at t = 0: v(k dt) = V (1 - exp(-k dt / tau)) after k steps (ZOH-exact discrete lag).
    for k in (1, 10, 40):
        assert st[k]["wr"] == pytest.approx(V * (1 - math.exp(-k * DTP / tau)), rel=1e-12)


def test_the_rule_triggers_when_the_scan_age_says():
    # Rolling 5 Hz scans delivered 30 ms after each rotation; the robot drives at V toward a wall.  An
    # independent model of the driver: beam j of rotation r is taken at r T + floor(j / 18) dt from the
    # pose of that instant, x(t) = V t; the scan arrives at (r + 1) T + latency.
    lat, T, R_o = 0.03, 0.2, 0.15
    plant = GRID.replace(scan_rolling=True, scan_latency=lat)
    cfg = SimConfig(plant=plant, controller=ControllerSettings(avoidance=AvoidanceSettings(r_o=R_o)))
    sc = _drive(duration=6.0, obstacles=[{"kind": "box", "center": [1.0, 0.0], "size": [0.1, 1.0]}])
    tr = simulate(DRIVE_GAINS, [sc], cfg, traces=True).traces
    t, mode = tr["t"][0, 0], tr["mode"][0, 0]
    t_on = t[np.argmax(mode > 0.5)]

    def scan_min(r):
        best = math.inf
        for j in list(range(0, 91)) + list(range(270, 360)):
            tj = r * T + (j // 18) * DTP
            d = (0.95 - (V * tj - 0.032)) / math.cos(math.radians(j))
            if d >= 0.12:
                best = min(best, d)
        return best

    r_star = next(r for r in range(100) if scan_min(r) < R_o)
    t_expect = math.ceil(((r_star + 1) * T + lat) / 0.1 - 1e-9) * 0.1  # the next control instant
    assert t_on == pytest.approx(t_expect, abs=1e-9)
    # The true distance at the trigger: R_o less what the robot drove since the nearest beam was taken.
    d_true = 0.95 - (V * t_on - 0.032)
    age_max = t_on - r_star * T
    assert R_o - V * age_max - 1e-9 <= d_true < R_o
    # A snapshot at the control instants (the ideal plant) reacts earlier.
    ideal = simulate(DRIVE_GAINS, [sc], SimConfig(controller=cfg.controller), traces=True).traces
    assert ideal["t"][0, 0][np.argmax(ideal["mode"][0, 0] > 0.5)] < t_on


# -- slip and odometry ------------------------------------------------------------------------------

def test_one_sided_slip_bends_a_straight_command_into_the_predicted_arc():
    # The encoders (odometry) see a straight line, so the law commands w = 0; the right wheel loses 10 %:
    # v_r = 0.9 V, v_l = V, radius R = (track / 2) (v_l + v_r) / (v_l - v_r), turning right.
    slip = 0.1
    cfg = SimConfig(plant=GRID.replace(slip_right=slip), controller=NO_AVOID)
    tr = simulate(DRIVE_GAINS, [_drive(duration=8.0)], cfg, traces=True).traces
    x, y = tr["x"][0, 0], tr["y"][0, 0]
    R = 0.08 * (2 - slip) / slip
    np.testing.assert_allclose(np.hypot(x, y + R), R, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tr["yo"][0, 0], 0.0)  # odometry: a straight line
    assert np.all(np.diff(tr["xo"][0, 0]) > 0)


def test_wheel_scale_errors_separate_the_true_pose_from_odometry():
    cfg = SimConfig(plant=GRID.replace(wheel_scale_left=1.05, wheel_scale_right=1.05), controller=NO_AVOID)
    res = simulate(DRIVE_GAINS, [_drive(duration=8.0)], cfg, traces=True)
    tr = res.traces
    # True wheels 5 % larger: the robot goes 5 % farther than its odometry says.
    np.testing.assert_allclose(tr["x"][0, 0], 1.05 * tr["xo"][0, 0], rtol=1e-12, atol=1e-15)
    m = res.row()
    assert m["ise"] != m["ise_odom"]


# -- noise ------------------------------------------------------------------------------------------

def test_range_noise_has_its_mean_and_deviation_and_both_engines_draw_the_same():
    # A robot at rest 0.40 m from a wall, reading only its front beam (a 1-degree sector): every scan
    # gives the true range plus one draw.
    sigma = 0.01
    sc = scenario_from_dict({"name": "wall", "duration": 90.0, "settle_time": 10.0,
                             "reference": {"kind": "point", "position": [0.1, 0.0]},
                             "obstacles": [{"kind": "box", "center": [0.418 + 0.05, 0.0], "size": [0.1, 1.0]}]})
    cfg = SimConfig(plant=PlantConfig(noise_sigma=sigma),
                    controller=ControllerSettings(avoidance=AvoidanceSettings(sector_deg=1.0, r_o=0.12)))
    a = simulate([[1.0, 0.5, 0.0, 0.0]], [sc], cfg, traces=True, seed=7).traces["d_near"][0, 0][::2]
    true = 0.418 + 0.032
    n = len(a)
    assert n == 450
    assert abs(a.mean() - true) < 4 * sigma / math.sqrt(n)
    # The deviation of n draws: within 4 standard errors of sigma (se ~ sigma / sqrt(2 n)).
    assert abs(a.std(ddof=1) - sigma) < 4 * sigma / math.sqrt(2 * n)
    assert np.abs(a - true).max() <= 2 * math.sqrt(3) * sigma  # bounded deviates
    b = simulate([[1.0, 0.5, 0.0, 0.0]], [sc], cfg, traces=True, seed=7, engine="numpy").traces["d_near"][0, 0][::2]
    np.testing.assert_array_equal(a, b)


def test_counter_based_draws_are_uniform_and_independent():
    from smc_tune.model import rng

    h = rng.key(NP, 3.0, np.arange(64.0)[:, None, None], rng.STREAMS["noise"])
    z = rng.normal(NP, h, np.arange(50.0)[None, :, None], np.arange(360.0)[None, None, :])
    n = z.size
    assert abs(z.mean()) < 4 / math.sqrt(n) and abs(z.var() - 1.0) < 0.02
    assert abs(np.corrcoef(z[..., :-1].ravel(), z[..., 1:].ravel())[0, 1]) < 4 / math.sqrt(n)
    assert abs(np.corrcoef(z[:, :-1].ravel(), z[:, 1:].ravel())[0, 1]) < 4 / math.sqrt(n)
    u = rng.uniform(NP, h[..., 0], np.arange(1000.0)[None, :])
    hist, _ = np.histogram(u, bins=20, range=(0, 1))
    chi2 = ((hist - u.size / 20) ** 2 / (u.size / 20)).sum()
    assert chi2 < 50  # 19 degrees of freedom: p < 1e-4 beyond this
    # Exact modular arithmetic: the same bits from Python integers.
    x = np.array([12345678.0, 67108858.0, 3.0])
    assert list(rng._mod(NP, x * x)) == [float((int(v) * int(v)) % int(rng.P)) for v in x]
