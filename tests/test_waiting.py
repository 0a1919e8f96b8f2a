"""A reference that waits, the settle window and the detour metrics, against closed forms and the traces."""

import numpy as np
import pytest

from smc_tune.model.scenario import load_scenario
from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings, Gains
from smc_tune.sim import SimConfig, Simulator, simulate

from sim_replay import replay

PAPER = Gains(1.0, 0.5, 1e-6, 0.01)
RULE = dict(r_o=0.35, release=0.35, u_avoid=0.011, w_avoid=0.28)


def _cfg(**av):
    return SimConfig(controller=ControllerSettings(avoidance=AvoidanceSettings(**{**RULE, **av})))


def _every_step(cfg, sc, wait_rate=None):
    overrides = None if wait_rate is None else {"wait_rate": [wait_rate]}
    res = Simulator([sc], cfg, engine="numpy").run([PAPER], traces=True, trace_every_step=True, overrides=overrides)
    return res, {k: v[0, 0] for k, v in res.traces.items()}


@pytest.mark.parametrize("wait,wait_rate", [("during", 0.0), ("during", 0.3), ("after", 0.3)])
def test_the_waiting_reference_is_the_path_on_its_slowed_clock(wait, wait_rate):
    sc = load_scenario("paper_circle")
    cfg = _cfg(wait=wait, wait_rate=0.5, settle_time=1.0)
    res, tr = _every_step(cfg, sc, wait_rate)     # (the override replaces the configured 0.5)
    m = res.row()
    # The reference in the trace is the closed-form path at the trace's own clock t_ref.
    hx, hy = _closed(sc, tr["t_ref"])
    assert np.max(np.abs(tr["hdx"] - hx)) < 1e-9 and np.max(np.abs(tr["hdy"] - hy)) < 1e-9
    # The clock loses (1 - rate) of every physics step spent not settled; it never runs ahead.
    lost = tr["t"] - tr["t_ref"]
    assert np.all(np.diff(lost) >= -1e-12)
    dtp = tr["t"][1] - tr["t"][0]
    slowed = np.diff(lost) > 1e-12
    assert np.allclose(np.diff(lost)[slowed], (1 - wait_rate) * dtp)
    assert m["time_lost"] == pytest.approx(lost[-1] + (1 - wait_rate) * dtp * slowed[-1], abs=1e-9)
    assert m["progress"] == pytest.approx(1 - m["time_lost"] / sc.duration)
    assert m["time_lost"] > 2.0  # it did wait
    # It slowed only while not settled, and with "after" never while avoiding.
    mode = tr["mode"][:-1] > 0.5
    if wait == "after":
        assert not np.any(slowed & mode)
    else:
        assert np.all(slowed[mode])


def _closed(sc, t):
    C = np.asarray(sc.ref_coefficients)
    return [C[i, 0] + C[i, 1] * t + C[i, 2] * np.cos(C[i, 3] * t + C[i, 4]) for i in range(2)]


def test_a_reference_that_runs_loses_no_time_and_the_settled_ise_is_the_ise_on_a_free_path():
    sc = load_scenario("paper_circle_free")
    for wait in ("off", "after", "during"):
        m = simulate([PAPER], [sc], _cfg(wait=wait), engine="numpy").row()
        assert m["time_lost"] == 0.0 and m["progress"] == 1.0 and m["rejoin_time"] == 0.0
        assert m["ise_track"] == pytest.approx(m["ise"], rel=1e-12)


def test_detour_metrics_agree_with_the_every_step_trace():
    sc = load_scenario("paper_circle")
    res, tr = _every_step(_cfg(settle_time=1.5), sc)
    m = res.row()
    dtp = tr["t"][1] - tr["t"][0]
    # Path driven: the applied u over each step; the reference's: its speed R w over the run.
    assert m["extra_path"] + _speed(sc) * sc.duration == pytest.approx(np.sum(np.abs(tr["u"])) * dtp, rel=1e-9)
    # The settled ISE leaves out every instant from an episode's start to settle_time after its end: on the
    # ideal plant every physics step is a control instant, where the law sets the window.
    e2 = tr["ex"] ** 2 + tr["ey"] ** 2
    mode = tr["mode"] > 0.5
    wait, calm = 0.0, np.zeros(len(mode), bool)
    for k in range(len(mode)):
        wait = 1.5 + 0.1 if mode[k] else max(wait - 0.1, 0.0)
        calm[k] = wait < 1e-6
    assert 0 < m["ise_track"] < m["ise"]
    assert m["ise_track"] == pytest.approx(np.sum(e2[calm]) * dtp, rel=1e-9)
    # Rejoin: from each episode's end until |e| < 5 cm; the longest.
    en = np.sqrt(e2)
    longest, start = 0.0, None
    for k in range(1, len(mode)):
        if mode[k - 1] and not mode[k] and start is None:
            start = tr["t"][k]
        if start is not None and not mode[k] and en[k] < 0.05:
            longest, start = max(longest, tr["t"][k] - start), None
    if start is not None:
        longest = max(longest, sc.duration - start)
    assert m["rejoin_time"] == pytest.approx(longest, abs=0.11)
    assert m["rejoin_time"] > 0


def _speed(sc):
    C = np.asarray(sc.ref_coefficients)
    return abs(C[0, 2] * C[0, 3])  # a circle: radius times rate (the axes in quadrature)


def _switches(w, eps=0.01):
    """Sign changes of w among the commands of at least ``eps``, counted independently of the simulator."""
    s = np.sign(w[np.abs(w) >= eps])
    return int(np.sum(s[1:] != s[:-1]))


@pytest.mark.parametrize("engine", ["numpy", "casadi"])
def test_w_switches_count_the_sign_changes_of_the_command(engine):
    sc = load_scenario("paper_circle_free")
    res = simulate([PAPER, (1.4387, 0.8999, 0.048, 0.0029)], [sc], _cfg(), engine=engine, traces=True)
    for b in range(2):
        w = res.traces["w_cmd"][b, 0]
        assert res.metrics["w_switches"][b, 0] == _switches(w)
    assert res.metrics["w_switches"][0, 0] > 0


def test_w_switches_leave_out_commands_below_the_firmware_resolution():
    # At a goal point the tuned gains' w dies out in flips of a few mrad/s, which the robot's 0.01 steps make 0.
    sc = load_scenario("point_regulation")
    res = simulate([(1.4387, 0.8999, 0.03, 0.0029)], [sc], SimConfig(), engine="numpy", traces=True)
    w = res.traces["w_cmd"][0, 0]
    raw = int(np.sum(w[1:] * w[:-1] < 0))
    assert raw > 50 and res.metrics["w_switches"][0, 0] == _switches(w) <= 2


# (The engines' bit-for-bit agreement with a waiting reference, on the remote plant: tests/test_sim.py.)


@pytest.mark.parametrize("wait", ["after", "during"])
def test_the_deployable_controller_waits_as_the_simulator_does(wait):
    # Replay the simulated run through SMCController: same commands, same held clock.
    sc = load_scenario("paper_circle")
    cfg = _cfg(wait=wait, wait_rate=0.3, settle_time=1.0)
    held = 0
    for k, tr, (u, w), ctrl in replay(PAPER, sc, cfg):
        assert u == pytest.approx(tr["u_cmd"][k], abs=1e-7)
        assert w == pytest.approx(tr["w_cmd"][k], abs=1e-7)
        assert ctrl.reference_time == pytest.approx(tr["t_ref"][k], abs=1e-9)
        held += ctrl.reference_time < tr["t"][k] - 1e-9
    assert held > 50


def test_wait_settings_are_checked():
    with pytest.raises(ValueError, match="wait_rate"):
        AvoidanceSettings(wait_rate=1.5)
    with pytest.raises(ValueError, match="settle_time"):
        AvoidanceSettings(settle_time=-1.0)
    with pytest.raises(ValueError, match="wait must be one of off, after, during"):
        AvoidanceSettings(wait=True)


def test_the_reference_length_is_its_arc_length_up_to_the_clock_it_reached():
    from smc_tune.sim import reference_lengths

    sc = load_scenario("paper_circle_free")  # a circle of 0.5 m at 0.1 rad/s: 0.05 m/s
    f = reference_lengths([sc], [100.0])
    out = f(np.array([[0.0], [10.0], [sc.duration]]))
    np.testing.assert_allclose(out[:, 0], [0.05 * 90.0, 0.05 * 80.0, 0.0], atol=1e-9)
