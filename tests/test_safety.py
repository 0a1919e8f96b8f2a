"""SafeController cannot be talked into moving unsafely: property-based tests over clocks (jumps back, inputs
ahead of the clock, stalls), poses (huge, NaN, inf) and scans (blind, NaN, malformed limits, any beam count),
checked against an independent account of what is stale, non-finite or blind; and the scan layouts of the
LDS-01, the LDS-02 and Gazebo read beam by beam as the simulator's LiDAR sees the same obstacle."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smc_tune.runtime.controller import SMCController
from smc_tune.runtime.deploy import JUMP, MAX_POSE, SafeController, SafetyConfig
from smc_tune.runtime.scan import scan_features

GAINS = [1.0, 0.5, 1e-6, 0.01]


def _safe(**kw):
    ctrl = SMCController(GAINS, reference=lambda t: ((1.0 + 0.1 * t, 0.2 * math.sin(t)), (0.1, 0.2 * math.cos(t))))
    return SafeController(ctrl, start=(0.0, 0.0, 0.0), safety=SafetyConfig(**kw))


def _sector_valid(ranges, fields, floor):
    """Valid returns in the front 180 degrees, counted independently of the controller's code."""
    a0, inc = fields.get("angle_min", 0.0), fields.get("angle_increment", math.radians(1.0))
    rmin, rmax = max(fields.get("range_min", 0.12), floor + 1e-9), fields.get("range_max", 3.5)
    n = 0
    for i, r in enumerate(ranges):
        b = math.atan2(math.sin(a0 + i * inc), math.cos(a0 + i * inc))
        # (REP 117: +inf is a valid "nothing within range", NaN, -inf and 0.0 are not)
        if abs(b) <= math.pi / 2 + 1e-9 and ((math.isfinite(r) and rmin <= r <= rmax) or r == math.inf):
            n += 1
    return n


def _well_formed(n, fields):
    vals = [fields.get(k, d) for k, d in (("angle_min", 0.0), ("angle_increment", math.radians(1.0)),
                                          ("range_min", 0.12), ("range_max", 3.5))]
    if not all(math.isfinite(v) for v in vals):
        return False
    a0, inc, rmin, rmax = vals
    return abs(inc) >= 1e-4 and n >= 1 and (n - 2) * abs(inc) <= 2 * math.pi and 0 <= rmin < rmax


# Mostly well-behaved inputs (so that the robot also drives), with every kind of bad one mixed in.
floats = st.one_of(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), st.floats(-5.0, 5.0),
                   st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308]))
ranges = st.one_of(st.floats(0.0, 4.0), st.sampled_from([0.0, -1.0, math.nan, math.inf, 0.05, 0.13, 1.0, 3.0]))
steps = st.one_of(st.floats(0.005, 0.1), st.floats(0.005, 0.1), st.floats(-0.6, 0.6))
fields = st.fixed_dictionaries({}, optional={
    "angle_min": st.sampled_from([0.0, -math.pi, 0.1, math.nan]),
    "angle_increment": st.sampled_from([math.radians(1.0), 2 * math.pi / 359, math.radians(0.5), 0.0, 1e-320,
                                        -math.radians(1.0), math.nan]),
    "range_min": st.sampled_from([0.0, 0.12, -1.0, math.nan, 5.0]),
    "range_max": st.sampled_from([3.5, 8.0, -1.0, math.inf, 0.1]),
})
good_pose = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-3.2, 3.2))
poses = st.one_of(good_pose, good_pose, good_pose, st.tuples(floats, floats, floats))
good_scan = st.tuples(st.lists(st.floats(0.2, 3.0), min_size=360, max_size=360), st.just({}))
scans = st.one_of(good_scan, good_scan, st.tuples(st.lists(ranges, min_size=0, max_size=400), fields))
event = st.one_of(
    st.tuples(st.just("odom"), steps, poses),
    st.tuples(st.just("scan"), steps, scans),
    st.tuples(st.just("command"), steps, st.none()),
)


@settings(max_examples=400, deadline=None, database=None)
@given(st.lists(event, min_size=1, max_size=40), st.sampled_from(["stop", "crawl"]))
def test_every_command_is_finite_bounded_and_zero_with_a_reason_on_any_bad_input(events, blind_mode):
    sf = SafetyConfig(blind=blind_mode)
    s = _safe(blind=blind_mode)
    u_max, w_max = s.ctrl.settings.u_max, s.ctrl.settings.w_max
    t, t_max, t_step = 0.0, None, None
    odom = scan = None  # (time, payload) of the inputs received since the clock last jumped back
    for kind, dt, payload in events:
        t += dt
        if t_max is not None and t < t_max - JUMP:
            odom = scan = t_step = None  # (the controller must forget them too)
            t_max = t
        t_max = t if t_max is None else max(t_max, t)
        if kind == "odom":
            s.on_odom(t, payload)
            odom = (t, payload)
        elif kind == "scan":
            s.on_scan(t, payload[0], **payload[1])
            scan = (t, payload)
        else:
            u, w, why = s.command(t)
            assert isinstance(u, float) and isinstance(w, float) and math.isfinite(u) and math.isfinite(w)
            assert abs(u) <= u_max + 1e-12 and abs(w) <= w_max + 1e-12
            pose_bad = odom is None or not all(math.isfinite(v) and abs(v) <= MAX_POSE for v in odom[1])
            odom_stale = odom is not None and not (-sf.max_ahead <= t - odom[0] <= sf.max_odom_age)
            scan_bad = scan is None or not (-sf.max_ahead <= t - scan[0] <= sf.max_scan_age) \
                or not _well_formed(len(scan[1][0]), scan[1][1])
            stalled = t_step is not None and t <= t_step  # the clock has not moved on since the law last ran
            if pose_bad or odom_stale or scan_bad or stalled:
                assert (u, w) == (0.0, 0.0) and why, (kind, why)
                continue
            t_step = t
            blind = _sector_valid(scan[1][0], scan[1][1], sf.range_floor) < sf.min_returns
            if blind:
                assert why and why.startswith("blind scan")
                assert (u, w) == (0.0, 0.0) if blind_mode == "stop" else abs(u) <= sf.crawl_speed
            else:
                assert why is None


def test_a_clock_that_jumps_back_stops_the_robot_until_fresh_inputs_come():
    s = _safe()
    walls = [3.0] * 360
    for k in range(5):
        s.on_odom(10.0 + 0.1 * k, (0.01 * k, 0.0, 0.0))
        s.on_scan(10.0 + 0.1 * k, walls)
        assert s.command(10.0 + 0.1 * k)[2] is None
    u, w, why = s.command(2.0)  # a simulation reset: the clock is back at 2 s
    assert (u, w) == (0.0, 0.0) and why.startswith("the clock jumped back 8.4 s")
    s.on_odom(2.05, (0.0, 0.0, 0.0))
    assert s.command(2.06)[2].startswith("the clock jumped back")  # no fresh scan yet
    s.on_scan(2.07, walls)
    u, w, why = s.command(2.08)
    assert why is None and u > 0 and s.t0 == 2.08  # the law and the reference start again


def test_settings_beyond_the_robot_and_a_bad_start_are_refused_by_name():
    from smc_tune.runtime.records import ControllerSettings

    fast = SMCController(GAINS, ControllerSettings(u_max=100.0), reference=lambda t: ((0, 0), (0, 0)))
    with pytest.raises(ValueError, match="controller.u_max 100 m/s is beyond the robot's 0.22 m/s"):
        SafeController(fast)
    spin = SMCController(GAINS, ControllerSettings(w_max=1e300), reference=lambda t: ((0, 0), (0, 0)))
    with pytest.raises(ValueError, match="controller.w_max"):
        SafeController(spin)
    with pytest.raises(ValueError, match="max_odom_age must be a number in \\(0, 2\\]"):
        SafetyConfig(max_odom_age=1e9)
    with pytest.raises(ValueError, match="safety.blind must be 'stop' or 'crawl'"):
        SafetyConfig(blind="hope")
    ok = SMCController(GAINS, reference=lambda t: ((0, 0), (0, 0)))
    for start in ((0.0, 0.0), (0.0, 0.0, math.inf), "abc"):
        with pytest.raises(ValueError, match="reference.start must be three finite numbers"):
            SafeController(ok, start=start)


def _box_scan(n, angle_min, inc, range_min, box_at=(0.6, 0.25), half=0.05):
    """Ranges of a scan whose beam ``i`` is at ``angle_min + i * inc`` (from the origin, heading 0) of an axis-aligned
    box, by the slab test (an independent reference: the exact first hit), 0.0 where a beam misses."""
    out = []
    cx, cy = box_at
    for i in range(n):
        a = angle_min + i * inc
        dx, dy = math.cos(a), math.sin(a)
        tmin, tmax = -math.inf, math.inf
        for o, d, c in ((0.0, dx, cx), (0.0, dy, cy)):
            if abs(d) < 1e-15:
                if not (c - half <= o <= c + half):
                    tmin, tmax = 1.0, 0.0
                continue
            t1, t2 = (c - half - o) / d, (c + half - o) / d
            tmin, tmax = max(tmin, min(t1, t2)), min(tmax, max(t1, t2))
        out.append(tmin if tmax >= tmin >= max(range_min, 1e-9) else 0.0)
    return out


@pytest.mark.parametrize("name,n,angle_min,inc,range_min", [
    ("LDS-01", 360, 0.0, math.radians(1.0), 0.12),
    ("LDS-02, ceil(span/inc) beams", 383, 0.0, 2 * math.pi / 382.5, 0.0),
    ("LDS-02, one short", 382, 0.0, 2 * math.pi / 382.5, 0.0),
    ("Gazebo, 360 over 0..6.28", 360, 0.0, 6.28 / 359, 0.12),
])
def test_scans_as_each_driver_sends_them_give_the_nearest_return_of_the_box(name, n, angle_min, inc, range_min):
    """The controller reads every layout (none is refused) and finds the box's nearest return and its bearing
    to the beam, as an exact ray cast of the same beams gives them; an LDS-02 0.0 straight ahead is no return."""
    from smc_tune.runtime.records import AvoidanceSettings

    r = _box_scan(n, angle_min, inc, range_min)
    s = _safe()
    s.on_odom(0.0, (0.0, 0.0, 0.0))
    s.on_scan(0.0, r, angle_min=angle_min, angle_increment=inc, range_min=range_min, range_max=3.5)
    assert s.command(0.0)[2] is None  # read, not refused
    valid = [(x, i) for i, x in enumerate(r) if x > 0.12]
    d_ref, i_ref = min(valid)
    d, theta, _ = scan_features(r, AvoidanceSettings(), angle_min=angle_min, angle_increment=inc,
                                range_min=0.12, range_max=3.5)
    assert float(d) == pytest.approx(d_ref, abs=1e-12)
    assert float(theta) == pytest.approx(math.degrees(angle_min + i_ref * inc), abs=1e-9)
    r0 = list(r)
    r0[0] = 0.0  # the LDS-02 publishes range_min 0.0; a zero straight ahead is no return
    s.on_scan(0.01, r0, angle_min=angle_min, angle_increment=inc, range_min=0.0, range_max=3.5)
    s.on_odom(0.01, (0.0, 0.0, 0.0))
    s.command(0.01)
    assert not s.ctrl.avoiding or s.ctrl.last.get("d_near", 1.0) > 0.12


def test_the_controller_reads_the_simulators_lidar_as_the_simulator_does():
    """The LDS-01 scan the simulator's LiDAR casts of a box (smc_tune.model.lidar.raycast) equals the independent
    slab test of the same beams, and the controller's features of it are the simulator's own reading (the nearest
    valid return and its bearing): the beam layouts above coincide with it where their angles do."""
    from smc_tune.runtime.records import AvoidanceSettings
    from smc_tune.model.geometry import Box
    from smc_tune.model.lidar import LidarConfig, raycast

    lid = LidarConfig(offset_x=0.0)
    sim = raycast([0.0], [0.0], [0.0], [Box(center=(0.6, 0.25), size=(0.1, 0.1))], lid)[0]
    ref = _box_scan(360, 0.0, math.radians(1.0), lid.range_min)
    for i in range(360):
        assert float(sim[i]) == pytest.approx(ref[i], abs=1e-12) if ref[i] > lid.range_min else sim[i] == 0.0
    d, theta, _ = scan_features(sim, AvoidanceSettings())
    j = min(range(360), key=lambda i: sim[i] if sim[i] > 0 else math.inf)
    assert float(d) == pytest.approx(float(sim[j]), abs=1e-12) and float(theta) == pytest.approx(float(j), abs=1e-9)
    # The Gazebo layout's beam 0 and the LDS-01's coincide: the same obstacle straight ahead reads the same.
    ahead = [Box(center=(0.5, 0.0), size=(0.1, 0.1))]
    gz = _box_scan(360, 0.0, 6.28 / 359, 0.12, box_at=(0.5, 0.0))
    assert gz[0] == pytest.approx(float(raycast([0.0], [0.0], [0.0], ahead, lid)[0][0]), abs=1e-12)


@pytest.mark.parametrize("stamp,reason", [(None, None), (0.0, None), (0.95, None), (6.0, "ahead of the clock"),
                                          (-1.0, "old"), (math.nan, None)])
def test_an_inputs_age_counts_from_its_stamp_never_taken_as_the_clock(stamp, reason):
    # Odometry received at t = 1: stamped 0.05 s before is fresh; 5 s after or 2 s before stops the robot; no stamp
    # (None, 0, NaN) counts from receipt.  The clock itself is the receipts': no jump back from an old stamp.
    sc = _safe()
    sc.on_odom(1.0, (0.0, 0.0, 0.0), stamp=stamp)
    sc.on_scan(1.0, [1.0] * 360)
    u, w, why = sc.command(1.0)
    if reason is None:
        assert why is None and u > 0.0
    else:
        assert (u, w) == (0.0, 0.0) and reason in why
    assert sc.jumped is None
