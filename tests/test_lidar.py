import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from smc_tune.model.geometry import Box, Circle
from smc_tune.model.lidar import LidarConfig, geometric_features, raycast, sector_numbers
from smc_tune.runtime.ops import NP
from smc_tune.runtime.records import BIG_RANGE, AvoidanceSettings
from smc_tune.runtime.scan import scan_features

LID = LidarConfig()


def test_ranges_equal_analytic_distances_to_a_box():
    box = Box((0.5, 0.0), (0.1, 0.1), 0.0)
    r = raycast([0.0], [0.0], [0.0], [box], LID)[0]
    assert r[0] == pytest.approx(0.45)
    for deg in (1, 3, 5):  # the front face, at 0.45 / cos(theta)
        assert r[deg] == pytest.approx(0.45 / math.cos(math.radians(deg)))
        assert r[360 - deg] == pytest.approx(0.45 / math.cos(math.radians(deg)))
    assert r[90] == 0.0 and r[180] == 0.0  # no return: published as 0.0


def test_rotated_box_corner_and_circle():
    box = Box((0.5, 0.0), (0.1, 0.1), math.pi / 4)
    r = raycast([0.0], [0.0], [0.0], [box], LID)[0]
    assert r[0] == pytest.approx(0.5 - 0.05 * math.sqrt(2))
    circ = Circle((0.0, 0.8), 0.1)
    r = raycast([0.0], [0.0], [0.0], [circ], LID)[0]
    assert r[90] == pytest.approx(0.7)


def test_returns_under_range_min_are_invalid():
    box = Box((0.15, 0.0), (0.1, 0.4), 0.0)  # front face 0.10 m away, 0.4 m wide
    r = raycast([0.0], [0.0], [0.0], [box], LID)[0]
    assert r[0] == 0.0
    # Beams at larger angles reach the face farther than 0.12 m: valid.
    assert r[40] == pytest.approx(0.10 / math.cos(math.radians(40)))
    d, th, inv = scan_features(r, AvoidanceSettings())
    assert inv == 1.0
    assert d == pytest.approx(0.10 / math.cos(math.radians(34)))  # first beam past 0.12 m
    d2, _, _ = scan_features(r, AvoidanceSettings(invalid="too_close"))
    assert d2 == d  # the feature is the same; the rule reads invalid_any


def test_noise_is_added_before_the_validity_test():
    box = Box((0.5, 0.0), (0.1, 0.1), 0.0)
    noise = np.zeros((1, 360))
    noise[0, 0] = -0.34  # 0.45 - 0.34 < 0.12
    r = raycast([0.0], [0.0], [0.0], [box], LID, noise)[0]
    assert r[0] == 0.0 and r[1] > 0.4


def _off_beam(bearing_rad, psi):
    """True if a bearing (world) is not within 1e-6 deg of a beam (ill-posed, measure zero)."""
    rel = math.degrees(bearing_rad - psi)
    return abs(rel - round(rel)) > 1e-6


def _features_both(sx, sy, psi, ob, sector=180.0, lid=LID):
    av = AvoidanceSettings(sector_deg=sector)
    rng = raycast([sx], [sy], [psi], [ob], lid)
    d1, t1, i1 = scan_features(rng, av, angle_increment=math.radians(lid.angle_increment_deg),
                               range_min=lid.range_min, range_max=lid.range_max)
    L = sector_numbers(lid, sector)
    from types import SimpleNamespace
    if ob.kind == "box":
        boxes = [SimpleNamespace(cx=ob.center[0], cy=ob.center[1], hx=ob.size[0] / 2, hy=ob.size[1] / 2,
                                 c=math.cos(ob.yaw), s=math.sin(ob.yaw))]
        circles = []
    else:
        boxes, circles = [], [SimpleNamespace(cx=ob.center[0], cy=ob.center[1], r=ob.radius)]
    d2, t2, i2 = geometric_features(NP, sx, sy, math.cos(psi), math.sin(psi), boxes, circles, L)
    return (float(d1[0]), float(t1[0]), float(i1[0])), (float(d2), float(t2), float(i2))


@given(px=st.floats(-0.6, 0.6), py=st.floats(-0.6, 0.6), psi=st.floats(-math.pi, math.pi),
       w=st.floats(0.03, 0.4), h=st.floats(0.03, 0.4), yaw=st.floats(0, math.pi),
       sector=st.sampled_from([180.0, 120.0, 90.0]))
@settings(max_examples=300, deadline=None)
def test_geometric_query_equals_the_beams_for_boxes(px, py, psi, w, h, yaw, sector):
    box = Box((px, py), (w, h), yaw)
    # The sensor at the origin must be outside the box.
    lx = math.cos(yaw) * (-px) + math.sin(yaw) * (-py)
    ly = -math.sin(yaw) * (-px) + math.cos(yaw) * (-py)
    assume(abs(lx) > w / 2 + 1e-3 or abs(ly) > h / 2 + 1e-3)
    # A beam through a corner exactly is a tie between two faces: leave those out.
    assume(all(_off_beam(math.atan2(cy, cx), psi) for cx, cy in box.corners()))
    ray, geo = _features_both(0.0, 0.0, psi, box, sector)
    assert geo[0] == pytest.approx(ray[0], rel=1e-9, abs=1e-9)
    if ray[0] < BIG_RANGE:
        assert geo[1] == pytest.approx(ray[1], abs=1e-6) or geo[0] == pytest.approx(ray[0], abs=1e-12)
    assert geo[2] == ray[2]


@given(px=st.floats(-0.6, 0.6), py=st.floats(-0.6, 0.6), psi=st.floats(-math.pi, math.pi),
       r=st.floats(0.02, 0.3))
@settings(max_examples=200, deadline=None)
def test_geometric_query_equals_the_beams_for_circles(px, py, psi, r):
    D = math.hypot(px, py)
    assume(D > r + 1e-3)
    # A beam tangent to the circle exactly is ill-posed: leave those out.
    half = math.asin(r / D)
    assume(_off_beam(math.atan2(py, px) + half, psi) and _off_beam(math.atan2(py, px) - half, psi))
    ray, geo = _features_both(0.0, 0.0, psi, Circle((px, py), r))
    # A beam tangent to the circle is ill-conditioned: both ranges carry an
    # error of order sqrt(machine epsilon) * r, a few 1e-9 m.
    assert geo[0] == pytest.approx(ray[0], rel=1e-9, abs=1e-7)
    assert geo[2] == ray[2]


def test_obstacle_behind_is_not_seen_in_the_front_sector():
    box = Box((-0.2, 0.0), (0.1, 0.1), 0.0)
    ray, geo = _features_both(0.0, 0.0, 0.0, box)
    assert ray[0] == BIG_RANGE and geo[0] == BIG_RANGE


def test_avoidance_switches_on_exactly_when_the_box_enters_r_o():
    from smc_tune.sim import SimConfig, simulate

    res = simulate([[1.0, 0.5, 1e-6, 0.01]], ["line_obstacle"], engine="numpy", traces=True, config=SimConfig())
    tr = {k: v[0, 0] for k, v in res.traces.items()}
    mode, d = tr["mode"], tr["d_near"]
    k_on = int(np.flatnonzero(mode > 0.5)[0])
    assert k_on % 2 == 0  # at a scan instant (5 Hz scans, 10 Hz control)
    assert d[k_on] < 0.15 <= d[k_on - 2]
    assert not np.any(mode[:k_on])
    # The nearest beam's range against the analytic distance from the sensor to the box
    # (face at x = 0.95 m): between the true distance and distance / cos(0.5 deg).
    sx = tr["x"][k_on] - 0.032 * tr["c"][k_on]
    sy = tr["y"][k_on] - 0.032 * tr["s"][k_on]
    dx = max(0.95 - sx, 0.0)
    dy = max(abs(sy) - 0.05, 0.0)
    true = math.hypot(dx, dy)
    assert true - 1e-12 <= d[k_on] <= true / math.cos(math.radians(0.5)) + 1e-12


@pytest.mark.parametrize("scenario,profile", [("paper_circle", "ideal"), ("random_obstacles", "ideal"),
                                              ("line_obstacle", "ideal"), ("paper_circle", "rolling")])
def test_geometric_query_gives_the_beams_decisions_along_trajectories(scenario, profile):
    # The beams cast one by one (the path range noise takes, in the compiled kernel) against the
    # exact geometric query: the same decisions, on snapshot and on rolling scans.
    from smc_tune.model.plant import load_profile
    from smc_tune.model.scenario import load_scenario
    from smc_tune.sim import SimConfig, simulate

    plant = load_profile("burger").replace(noise_sigma=0.0) if profile == "rolling" else load_profile("ideal")
    cfg = SimConfig(plant=plant)
    sc = load_scenario(scenario).model_copy(update={"duration": 40.0})
    G = [[1.0, 0.5, 1e-6, 0.01], [2.0, 1.0, 0.05, 0.05]]
    a = simulate(G, [sc], cfg, lidar="raycast", traces=True)
    b = simulate(G, [sc], cfg, lidar="geometric", traces=True)
    np.testing.assert_array_equal(a.traces["mode"], b.traces["mode"])
    # Ranges agree where decisions are made.  (Farther away they may differ where one
    # obstacle hides another from the sensor, which the geometric query does not model.)
    near = np.minimum(a.traces["d_near"], b.traces["d_near"]) < 0.5
    np.testing.assert_allclose(a.traces["d_near"][near], b.traces["d_near"][near], rtol=1e-9)
    for k in ("ise", "collision_time", "min_clearance"):
        np.testing.assert_allclose(a.metrics[k], b.metrics[k], rtol=1e-12)


@given(sx=st.floats(-0.5, 0.5), sy=st.floats(-0.5, 0.5), ang=st.floats(-math.pi, math.pi),
       w=st.floats(0.03, 0.4), h=st.floats(0.03, 0.4), yaw=st.floats(0, math.pi), r=st.floats(0.02, 0.3))
@settings(max_examples=300, deadline=None)
def test_one_beam_range_equals_the_vectorised_ray_caster(sx, sy, ang, w, h, yaw, r):
    # lidar.beam_range (written once for numpy and the compiled kernel) against lidar.raycast.
    from types import SimpleNamespace

    from smc_tune.model.lidar import beam_range

    lid = LidarConfig(n_beams=1, range_min=1e-9, range_max=1e3)
    box, circ = Box((0.2, 0.1), (w, h), yaw), Circle((-0.1, 0.3), r)
    nb = SimpleNamespace(cx=0.2, cy=0.1, hx=w / 2, hy=h / 2, c=math.cos(yaw), s=math.sin(yaw))
    nc = SimpleNamespace(cx=-0.1, cy=0.3, r=r)
    for ob, ns in ((box, nb), (circ, nc)):
        ref = raycast([sx], [sy], [ang], [ob], lid)[0, 0]
        got = beam_range(NP, sx, sy, math.cos(ang), math.sin(ang), ns, ob.kind)
        if ref == 0.0:  # no hit, or the sensor inside the obstacle
            assert got == BIG_RANGE or got < 1e-9
        else:
            assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)


def test_a_beam_almost_parallel_to_a_box_side_hits_it_at_its_distance_without_a_warning():
    """A beam whose direction differs from a box side's by a subnormal angle: the slab limits overflow to
    +-inf (exact), the range is the distance to the near face, and numpy warns of nothing."""
    import warnings

    lid = LidarConfig(n_beams=1, range_min=1e-9, range_max=1e3)
    box = Box((1.0, 0.0), (0.2, 0.2), 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = raycast([0.0], [0.0], [1e-310], [box], lid)[0, 0]
    assert r == pytest.approx(0.9, abs=1e-15)
