import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smc_tune.model.plant import LIMIT_SETS, PlantConfig
from smc_tune.model.robot import RobotConfig, actuate, arc_series_terms, integrate_arc
from smc_tune.runtime.ops import NP


@given(u=st.floats(-0.3, 0.3), w=st.floats(-3.0, 3.0), psi=st.floats(-math.pi, math.pi),
       dt=st.sampled_from([0.01, 0.05, 0.1]))
@settings(max_examples=200, deadline=None)
def test_arc_matches_analytic_circle(u, w, psi, dt):
    # Constant (u, w) from (0, 0, psi): a circle of radius u/w (a line for w = 0).
    for terms in (0, arc_series_terms(abs(w) * dt)):
        x, y, c, s = integrate_arc(NP, 0.0, 0.0, math.cos(psi), math.sin(psi), u, w, dt, terms=terms)
        # The chord of the arc: length 2 (u/w) sin(w dt / 2) at heading psi + w dt / 2.
        half = w * dt / 2
        chord = u * dt * (math.sin(half) / half if half != 0 else 1.0)
        xa, ya = chord * math.cos(psi + half), chord * math.sin(psi + half)
        assert x == pytest.approx(xa, abs=1e-14)
        assert y == pytest.approx(ya, abs=1e-14)
        assert math.atan2(s, c) == pytest.approx(math.atan2(math.sin(psi + w * dt), math.cos(psi + w * dt)), abs=1e-12)


def test_arc_many_steps_stays_on_circle():
    # 1000 exact steps of a full turn end where the analytic circle says.
    u, w, dt = 0.2, 0.5, 0.01
    x = y = 0.0
    c, s = 1.0, 0.0
    for _ in range(1000):
        x, y, c, s = integrate_arc(NP, x, y, c, s, u, w, dt, terms=arc_series_terms(w * dt))
    T = 1000 * dt
    assert x == pytest.approx(u / w * math.sin(w * T), abs=1e-12)
    assert y == pytest.approx(u / w * (1 - math.cos(w * T)), abs=1e-12)


def test_limit_sets_follow_the_facts():
    assert LIMIT_SETS["spec"] == (0.22, 2.84)
    assert LIMIT_SETS["firmware"][0] == pytest.approx(0.2108, abs=1e-4)
    assert LIMIT_SETS["firmware"][1] == pytest.approx(2.635, abs=1e-3)


def _R(cfg, track=0.160):
    from types import SimpleNamespace
    return SimpleNamespace(u_max=cfg.u_max, w_max=cfg.w_max, wheel_max=cfg.wheel_max, track=track)


def test_each_wheel_is_clipped_on_its_own():
    cfg = PlantConfig()
    u, w = actuate(NP, _R(cfg), 0.22, 2.84, quantize=False)
    vr = min(0.22 + 0.08 * 2.84, 0.267)
    vl = 0.22 - 0.08 * 2.84
    assert u == pytest.approx((vr + vl) / 2)
    assert w == pytest.approx((vr - vl) / 0.16)
    # Curvature is not preserved: w/u changes.
    assert w / u != pytest.approx(2.84 / 0.22)


def test_command_clip_and_quantisation():
    cfg = PlantConfig(quantize=True)
    u, w = actuate(NP, _R(cfg), 0.0579, -0.0579, quantize=True)
    assert (u, w) == pytest.approx((0.05, -0.05))
    u, w = actuate(NP, _R(cfg), 1.0, 0.0, quantize=False)
    assert u == pytest.approx(0.22)


def test_robot_config_rejects_bad_values():
    with pytest.raises(ValueError, match="footprint"):
        RobotConfig(footprint="square")
    with pytest.raises(ValueError, match="wheel_radius"):
        RobotConfig(wheel_radius=0.0)


@pytest.mark.parametrize("field,value", [("cmd_latency", -0.1), ("cmd_latency", 2.0), ("scan_drop", 1.0),
                                         ("scan_phase", 0.2), ("wheel_scale_left", 3.0), ("limits", "fast"),
                                         ("noise_sigma", float("nan")), ("physics_rate", 0.0)])
def test_plant_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        PlantConfig(**{field: value})
