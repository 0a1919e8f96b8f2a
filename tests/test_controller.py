import math

import numpy as np
import pytest

from smc_tune.model.plant import PlantConfig
from smc_tune.model.scenario import scenario_from_dict
from smc_tune.runtime.controller import SMCController
from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings, Gains
from smc_tune.runtime.scan import scan_features
from smc_tune.sim import SimConfig, simulate

UNLIMITED = SimConfig(plant=PlantConfig(limits="none", wheel_max=None),
                      controller=ControllerSettings(control_rate=100.0, u_max=1e6, w_max=1e6,
                                                    avoidance=AvoidanceSettings(enabled=False)))


def _point(e0, direction):
    # The tracked point starts at (a, 0); the target is e0 away along `direction`.
    ang = math.radians(direction)
    return scenario_from_dict({
        "name": "pt", "duration": 40.0, "settle_time": 30.0,
        "reference": {"kind": "point", "position": [0.1 + e0 * math.cos(ang), e0 * math.sin(ang)]}})


@pytest.mark.parametrize("direction", [0.0, 90.0, 200.0])
@pytest.mark.parametrize("lp,li", [(1.0, 0.5), (2.0, 0.5), (1.0, 0.25)])
def test_ise_matches_closed_form_without_switching(direction, lp, li):
    # lambda_d = 0, k = 0, no saturation: e decays as exp(-(li/lp) t), ISE = e0^2 lp / (2 li).
    e0 = 0.2
    res = simulate([[lp, li, 0.0, 0.0]], [_point(e0, direction)], UNLIMITED, engine="numpy")
    assert res.metrics["ise"][0, 0] == pytest.approx(e0**2 * lp / (2 * li), rel=0.01)


def test_lyapunov_function_decreases_to_the_discretisation_band():
    # k > 0, sign: s_dot = -lp k sign(s) per axis, so V = s's/2 falls until |s| ~ lp k dt.
    lp, li, k = 1.0, 0.5, 0.05
    sc = _point(0.3, 30.0)
    res = simulate([[lp, li, 0.0, k]], [sc], UNLIMITED, engine="numpy", traces=True)
    sx, sy = res.traces["sx"][0, 0], res.traces["sy"][0, 0]
    V = 0.5 * (sx**2 + sy**2)
    dt = UNLIMITED.dt
    band = 2 * lp * k * dt
    inside = np.flatnonzero((np.abs(sx) < band) & (np.abs(sy) < band))
    assert inside.size > 0
    first = inside[0]
    assert first > 10
    assert np.all(np.diff(V[: first + 1]) < 0)           # strictly decreasing until then
    assert np.all(np.abs(sx[first:]) < band) and np.all(np.abs(sy[first:]) < band)  # and stays
    # It reaches the band no later than the sliding-mode bound |s0| / (lp k) (+ one period).
    s0 = max(abs(sx[0]), abs(sy[0]))
    assert first * dt <= s0 / (lp * k) + 2 * dt


def test_deployable_controller_gives_the_simulators_commands():
    # Replay a simulated run (with beams cast, as a robot would see them) through SMCController.
    from smc_tune.model.scenario import load_scenario

    from sim_replay import replay

    n_avoid = 0
    for k, tr, (u, w), ctrl in replay(Gains(1.0, 0.5, 1e-6, 0.01), load_scenario("paper_circle"), SimConfig()):
        assert u == pytest.approx(tr["u_cmd"][k], abs=1e-9)
        assert w == pytest.approx(tr["w_cmd"][k], abs=1e-9)
        n_avoid += ctrl.avoiding
    assert n_avoid > 10  # the replay went through the avoidance rule too


@pytest.mark.parametrize("rule", [
    dict(style="filter", r_o=0.2, release=0.3, gamma=1.0, sector_deg=360.0),
    dict(style="detour", r_o=0.15, release=0.3, gamma=0.5, offset=0.2, offset_time=0.6, turn="away"),
], ids=["barrier filter", "detour"])
def test_the_deployable_rule_styles_give_the_simulators_commands(rule):
    from smc_tune.model.scenario import load_scenario
    from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings

    from sim_replay import replay

    cfg = SimConfig(controller=ControllerSettings(avoidance=AvoidanceSettings(**rule)))
    n_avoid = 0
    for k, tr, (u, w), ctrl in replay(Gains(1.0, 0.5, 1e-6, 0.01), load_scenario("paper_circle"), cfg):
        assert u == pytest.approx(tr["u_cmd"][k], abs=1e-9)
        assert w == pytest.approx(tr["w_cmd"][k], abs=1e-9)
        n_avoid += ctrl.avoiding
    assert n_avoid > 10


def test_gains_validate_the_root_condition():
    with pytest.raises(ValueError, match="root condition"):
        Gains(1.0, 1.0, 0.3, 0.1)
    with pytest.raises(ValueError, match="lambda_p"):
        Gains(0.0, 1.0, 0.0, 0.1)
    g = Gains(1.0, 1.0, 0.1, 0.1)
    assert g.root_margin == pytest.approx(0.6)
    assert Gains.parse("1, 0.5,1e-6,0.1") == Gains(1.0, 0.5, 1e-6, 0.1)


def test_scan_features_read_the_front_sector():
    r = np.zeros(360)
    r[10] = 0.30   # left of the heading
    r[350] = 0.25  # right
    r[180] = 0.05  # behind: out of the sector (and invalid anyway)
    d, th, inv = scan_features(r, AvoidanceSettings())
    assert (d, th, inv) == (0.25, -10.0, 1.0)
    d, th, _ = scan_features(r, AvoidanceSettings(sector_deg=10))
    assert d == 1000.0  # no valid beam within +-5 degrees


def test_controller_needs_a_reference_and_increasing_time():
    c = SMCController([1.0, 0.5, 0.0, 0.0])
    with pytest.raises(ValueError, match="reference"):
        c.step(0.0, (0, 0, 0))
    c.step(0.0, (0, 0, 0), reference=((1, 0), (0, 0)))
    with pytest.raises(ValueError, match="increase"):
        c.step(0.0, (0, 0, 0), reference=((1, 0), (0, 0)))


def test_a_controller_that_never_reverses_turns_to_a_target_behind_it_instead():
    # The target 0.5 m behind: the law asks u = c vx + s vy < 0; with reverse false u is held at 0 and the same w
    # turns the robot toward the target, which it then reaches driving forward.
    from smc_tune.runtime.law import with_rule

    g = [1.0, 0.5, 0.0, 0.0]
    behind = lambda t: ((-0.4, 0.05), (0.0, 0.0))  # noqa: E731
    u_back, w_back = SMCController(g, reference=behind).step(0.0, (0.0, 0.0, 0.0))
    fwd = SMCController(g, with_rule(ControllerSettings(), {"reverse": False}), reference=behind)
    u_fwd, w_fwd = fwd.step(0.0, (0.0, 0.0, 0.0))
    assert u_back < 0 and u_fwd == 0.0 and w_fwd == pytest.approx(w_back)
    sc = scenario_from_dict({"name": "behind", "duration": 40.0, "settle_time": 30.0,
                             "reference": {"kind": "point", "position": [-0.4, 0.05]}})
    cfg = SimConfig(controller=with_rule(ControllerSettings(avoidance=AvoidanceSettings(enabled=False)),
                                         {"reverse": False}))
    res = simulate([g], [sc], cfg, engine="numpy", traces=True)
    assert res.traces["u_cmd"].min() >= 0.0
    assert res.metrics["ss_rms"][0, 0] < 0.01  # it gets there all the same


@pytest.mark.parametrize("frame", [None, (-0.032, 0.0, 0.1)])
def test_plus_infinity_is_open_space_as_rep_117_says(frame):
    from smc_tune.runtime.scan import BIG_RANGE, sector_returns

    r = np.full(360, np.inf)
    r[5] = 0.4  # one box ahead-left
    av = AvoidanceSettings()
    d, th, inv = scan_features(r, av, frame=frame)
    assert d == pytest.approx(0.4, abs=0.04) and inv == 0.0   # +inf neither triggers nor counts as invalid
    # Every beam of the sector is a valid return: the beams at 1 deg whose bearing (moved by the frame's yaw)
    # is within 90 deg of the heading.
    yaw = np.degrees(frame[2]) if frame else 0.0
    in_sector = int(np.sum(np.abs((np.arange(360) + yaw + 180.0) % 360.0 - 180.0) <= 90.0))
    assert sector_returns(r, av, frame=frame) == in_sector
    r[:] = np.inf
    assert scan_features(r, av, frame=frame)[0] == BIG_RANGE and sector_returns(r, av, frame=frame) == in_sector
    r[:] = np.nan
    assert sector_returns(r, av, frame=frame) == 0          # all NaN: blind
