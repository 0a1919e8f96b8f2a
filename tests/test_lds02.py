"""The LDS-02 in the simulator (profile ``burger_lds02``), and scans from a frame other than the tuned one.

References: the ROBOTIS e-manual's LDS-02 page and ld08_driver (``LiPkg::ToLaserscan``: ``ceil(span / inc)``
beams of ``speed / 2300`` degrees, ``range_min`` 0.0, ``range_max`` 100.0, NaN where a beam has no point), the
exact distance from a point to a box, and the simulator's own ray caster.
"""

import math

import numpy as np
import pytest

from smc_tune.model.geometry import Box
from smc_tune.model.lidar import LidarConfig, raycast
from smc_tune.model.plant import LIDAR_FIELDS, PLANT_FIELDS, load_lidar, read_profile
from smc_tune.runtime.controller import SMCController
from smc_tune.runtime.deploy import SafeController
from smc_tune.runtime.records import AvoidanceSettings
from smc_tune.runtime.scan import scan_features, scan_frame

LDS02 = load_lidar("burger_lds02")
BOX = Box(center=(0.45, 0.08), size=(0.1, 0.1))


def _box_distance(px, py, box=BOX):
    """Exact distance from a point to an axis-aligned box, and the bearing of its nearest point [deg]."""
    (cx, cy), (w, h) = box.center, box.size
    qx = min(max(px, cx - w / 2), cx + w / 2)
    qy = min(max(py, cy - h / 2), cy + h / 2)
    return math.hypot(qx - px, qy - py), math.degrees(math.atan2(qy - py, qx - px))


def test_the_lds02_profile_names_a_source_for_every_number_and_follows_the_driver():
    prof = read_profile("burger_lds02")
    for f in PLANT_FIELDS:
        assert len(prof.sources.get(f, "")) > 10, f
    for f in LIDAR_FIELDS:
        assert len(prof.sources.get(f"lidar.{f}", "")) > 10, f
    lid, pl = prof.lidar, prof.plant
    # ld08_driver: increment = speed / 2300 deg at speed = 360 x scan_rate deg/s; beams = ceil(span / increment).
    inc = 360.0 * pl.scan_rate / 2300.0
    assert lid.angle_increment_deg == pytest.approx(inc, rel=1e-12)
    assert lid.n_beams == math.ceil((360.0 - 1e-9) / inc)
    assert (lid.range_min, lid.range_max) == (0.16, 8.0)  # the e-manual's 160-8,000 mm
    assert lid.published_limits == (0.0, 100.0) and math.isnan(lid.no_return)
    assert 5.0 <= pl.scan_rate and pl.scan_rolling
    assert read_profile("burger").lidar == LidarConfig()  # the LDS-01 stays the default


def test_a_study_takes_its_lidar_from_the_profile_and_changes_only_what_it_names(tmp_path):
    from smc_tune.study.schema import load_study

    base = {"name": "s", "config": {"profile": "burger_lds02", "lidar": {"offset_x": -0.05}},
            "sets": {"train": {"scenarios": ["paper_circle_free"]}},
            "optimizers": [{"method": "nelder-mead", "budget": 4}]}
    import yaml

    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(base))
    lid = load_study(p).spec.sim_config().lidar
    assert lid == LidarConfig(**{**vars(LDS02), "offset_x": -0.05})


def test_a_recorded_lds02_scan_is_what_ld08_driver_publishes_and_the_controller_reads_it(tmp_path):
    """The bag's scans: 368 beams, range_min 0.0 and range_max 100.0, NaN where nothing returns; the robot's
    controller refuses none, floors them at the LDS-02's 0.16 m, and finds the box's nearest return and its
    bearing as the simulator's ray caster does from the same pose."""
    from smc_tune.model.plant import load_profile
    from smc_tune.model.scenario import load_scenario
    from smc_tune.recordings.bag import read_bag
    from smc_tune.recordings.record import record_run
    from smc_tune.sim import SimConfig

    sc = load_scenario("line_obstacle").model_copy(update={"duration": 12.0})
    cfg = SimConfig(plant=load_profile("burger_lds02"), lidar=LDS02)
    path, run = record_run(tmp_path / "lds02", [1.0, 0.5, 1e-6, 0.01], sc, cfg, seed=3)
    rec = read_bag(path)
    s = rec.scan
    assert s["ranges"].shape[1] == 368
    assert (s["range_min"], s["range_max"]) == (0.0, 100.0)
    assert s["angle_increment"] == pytest.approx(math.radians(LDS02.angle_increment_deg), rel=1e-6)
    r = s["ranges"]
    assert np.isnan(r).any() and not (r == 0.0).any()  # no return: NaN, never 0.0
    valid = r[np.isfinite(r)]
    assert valid.min() >= 0.16 and valid.max() <= 8.0
    safe = SafeController(SMCController([1.0, 0.5, 1e-6, 0.01], reference=lambda t: ((t * 0.05, 0.0), (0.05, 0.0))),
                          lidar={"offset_x": LDS02.offset_x, "range_min": LDS02.range_min})
    for i, ranges in enumerate(r):
        safe.on_odom(0.1 * i, (0.0, 0.0, 0.0))
        safe.on_scan(0.1 * i, ranges, angle_min=s["angle_min"], angle_increment=s["angle_increment"],
                     range_min=s["range_min"], range_max=s["range_max"])
        reason = safe.command(0.1 * i + 1e-3)[2]
        assert reason is None or reason.startswith("blind"), reason  # read, never refused
    # A snapshot from a pose: the controller's reading of the driver's message is the simulator's own.
    box = [Box(center=(0.5, 0.1), size=(0.1, 0.1))]
    cast = raycast([0.0], [0.0], [0.0], box, LDS02)[0]
    msg = np.where(cast > 0.0, cast, np.nan)  # as ld08_driver publishes it
    d, theta, _ = scan_features(msg, AvoidanceSettings(), angle_increment=math.radians(LDS02.angle_increment_deg),
                                range_min=LDS02.range_min, range_max=100.0)
    j = int(np.nanargmin(msg))
    assert float(d) == float(cast[j]) and float(theta) == pytest.approx(j * LDS02.angle_increment_deg, abs=1e-9)


def test_a_scan_from_the_tuned_frame_is_read_exactly_as_before():
    ranges = raycast([0.0], [0.0], [0.0], [BOX], LidarConfig(offset_x=0.0))[0]
    assert scan_frame((-0.032, 0.0, 0.0), -0.032) is None and scan_frame((-0.032, 0.0, 2 * math.pi), -0.032) is None
    a = scan_features(ranges, AvoidanceSettings())
    b = scan_features(ranges, AvoidanceSettings(), frame=(0.0, 0.0, 0.0))
    assert [float(v) for v in a] == [float(v) for v in b]


@pytest.mark.parametrize("mount", [(0.05, 0.0, 0.0), (-0.032, 0.03, 0.4), (0.0, 0.0, math.pi)],
                         ids=["ahead", "beside-turned", "backwards"])
def test_a_scan_from_another_mount_is_placed_where_the_rule_was_tuned(mount):
    """A LiDAR mounted elsewhere (ahead, beside and turned, backwards) sees the box from its own pose; moved into
    the tuned frame, its nearest return is the exact box distance from the tuned sensor to 1 mm, at the bearing
    of the box's nearest point (dense beams: 0.1 deg)."""
    tuned = -0.032
    lid = LidarConfig(n_beams=3600, angle_increment_deg=0.1, offset_x=0.0)
    mx, my, myaw = mount
    ranges = raycast([mx], [my], [myaw], [BOX], lid)[0]  # (the robot at the origin, heading 0)
    frame = scan_frame(mount, tuned)
    d, theta, _ = scan_features(ranges, AvoidanceSettings(), angle_increment=math.radians(0.1), frame=frame)
    d_ref, th_ref = _box_distance(tuned, 0.0)
    assert float(d) == pytest.approx(d_ref, abs=1e-3)
    assert float(theta) == pytest.approx(th_ref, abs=1.0)
    if myaw == math.pi:
        # Read as if it faced forwards, the box would be behind the robot: out of the front sector.
        assert float(scan_features(ranges, AvoidanceSettings(), angle_increment=math.radians(0.1))[0]) > 100


def test_the_safe_controller_avoids_a_box_seen_by_a_backwards_lidar_only_when_told_its_mount():
    lid = LidarConfig(offset_x=0.0)
    ranges = raycast([-0.032], [0.0], [math.pi], [Box(center=(0.15, 0.0), size=(0.1, 0.1))], lid)[0]
    ranges = np.where(ranges > 0.0, ranges, 3.0)  # (walls 3 m away elsewhere)

    def avoiding(mount):
        ctrl = SMCController([1.0, 0.5, 1e-6, 0.01], reference=lambda t: ((1.0, 0.0), (0.0, 0.0)))
        safe = SafeController(ctrl)
        safe.on_odom(0.0, (0.0, 0.0, 0.0))
        safe.on_scan(0.0, ranges, mount=mount)
        assert safe.command(0.0)[2] is None
        return ctrl.avoiding

    assert avoiding((-0.032, 0.0, math.pi))
    assert not avoiding(None)  # (taken to face forwards: the box is behind)
    safe = SafeController(SMCController([1.0, 0.5, 1e-6, 0.01], reference=lambda t: ((1.0, 0.0), (0.0, 0.0))))
    safe.on_odom(0.0, (0.0, 0.0, 0.0))
    safe.on_scan(0.0, ranges, mount=(5.0, 0.0, 0.0))
    u, w, reason = safe.command(0.0)
    assert (u, w) == (0.0, 0.0) and "more than 1 m" in reason


def test_the_lidar_the_rule_was_tuned_with_floors_the_returns():
    """A 0.14 m return is valid to the LDS-01 (0.12 m minimum) and below the LDS-02's 0.16 m."""
    ranges = [3.0] * 360
    ranges[0] = 0.14

    def d_near(lidar):
        ctrl = SMCController([1.0, 0.5, 1e-6, 0.01], reference=lambda t: ((1.0, 0.0), (0.0, 0.0)))
        safe = SafeController(ctrl, lidar=lidar)
        safe.on_odom(0.0, (0.0, 0.0, 0.0))
        safe.on_scan(0.0, ranges, range_min=0.0, range_max=100.0)
        safe.command(0.0)
        return ctrl.last["d_near"]

    assert d_near({"range_min": 0.12}) == pytest.approx(0.14)
    assert d_near({"range_min": 0.16}) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="lidar.range_min"):
        SafeController(SMCController([1.0, 0.5, 1e-6, 0.01]), lidar={"range_min": float("nan")})


def test_the_parameter_file_carries_the_tuned_lidar_and_an_older_one_reads_as_the_lds01(tmp_path):
    import yaml

    from smc_tune.runtime.params import parameters_of
    from smc_tune.runtime.records import ControllerSettings, Gains
    from smc_tune.runtime.params import read_parameters, write_ros2

    flat = parameters_of(Gains(1.0, 0.5, 1e-6, 0.01), ControllerSettings(), lidar=LDS02)
    p = write_ros2(tmp_path / "g.yaml", flat)
    back = read_parameters(p)
    assert (back["lidar.offset_x"], back["lidar.range_min"]) == (-0.032, 0.16)
    data = yaml.safe_load(p.read_text())
    del data["/**"]["ros__parameters"]["lidar"]
    old = tmp_path / "old.yaml"
    old.write_text(yaml.safe_dump(data))
    assert (read_parameters(old)["lidar.offset_x"], read_parameters(old)["lidar.range_min"]) == (-0.032, 0.12)
