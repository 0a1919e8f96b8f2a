"""The contour (cross-track) error and the detours, against distances computed independently from the traces:
closed forms for a line and a circle, a dense sampling of a waypoint path, and the detour bookkeeping re-done
in Python on the traced instants."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from smc_tune.model.scenario import load_scenario
from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings, Gains
from smc_tune.sim import SimConfig, default_config, simulate
from smc_tune.sim.layout import DETOUR_FAR, REJOIN_RADIUS

TUNED = Gains(1.6285, 0.9492, 0.0383, 0.0058)
PAPER = Gains(1.0, 0.5, 1e-6, 0.01)
DT = 0.1  # the control period: the contour is sampled at the control instants, as the traces are


def _run(scenario, cfg, engine="auto", gains=(TUNED, PAPER)):
    res = simulate(list(gains), [scenario], cfg, engine=engine, traces=True)
    return res.metrics, {k: v[:, 0] for k, v in res.traces.items()}


@pytest.mark.parametrize("cfg", [SimConfig(), default_config()], ids=["ideal", "burger"])
def test_on_a_line_the_contour_is_the_closed_form_distance(cfg):
    # line_free: the path is the ray y = 0 from (0.1, 0); the robot starts 0.3 m beside it, behind its start.
    m, tr = _run(load_scenario("studies/scenarios/line_free.yaml"), cfg)
    for b in range(2):
        hx, hy = tr["hx"][b], tr["hy"][b]
        d = np.where(hx >= 0.1, np.abs(hy), np.hypot(hx - 0.1, hy))
        assert m["contour_max"][b, 0] == pytest.approx(d.max(), rel=1e-12)
        assert m["contour_ise"][b, 0] == pytest.approx(np.sum(d**2) * DT, rel=1e-12)


@pytest.mark.parametrize("name", ["paper_circle_free", "studies/scenarios/circle_cw_free.yaml"])
def test_on_a_circle_the_contour_is_the_distance_from_the_circle(name):
    sc = load_scenario(name)
    C = np.asarray(sc.ref_coefficients)
    cx, cy, R = C[0, 0], C[1, 0], abs(C[0, 2])
    m, tr = _run(sc, default_config())
    for b in range(2):
        d = np.abs(np.hypot(tr["hx"][b] - cx, tr["hy"][b] - cy) - R)
        # The local projection is never nearer than the nearest point, and within 0.1 % of it.
        assert 1.0 - 1e-12 <= m["contour_max"][b, 0] / d.max() < 1.001
        assert 1.0 - 1e-12 <= m["contour_ise"][b, 0] / (np.sum(d**2) * DT) < 1.001
        # It measures the path, not the reference point running ahead: below the ISE.
        assert m["contour_ise"][b, 0] < m["ise"][b, 0]


def test_on_a_waypoint_path_the_contour_is_the_distance_from_the_spline():
    sc = load_scenario("studies/scenarios/l_path.yaml")
    from smc_tune.runtime import pathref
    from smc_tune.runtime.ops import NP

    u = np.linspace(0.0, sc.path.end, 200_001)
    px, py, _, _ = pathref.evaluate(NP, sc.path.view(), u)
    tree = cKDTree(np.column_stack([px, py]))
    m, tr = _run(sc, default_config())
    for b in range(2):
        d, _ = tree.query(np.column_stack([tr["hx"][b], tr["hy"][b]]))
        assert m["contour_max"][b, 0] == pytest.approx(d.max(), rel=2e-3, abs=1e-5)
        assert m["contour_ise"][b, 0] == pytest.approx(np.sum(d**2) * DT, rel=2e-3)


def _detours(tr, b, cx, cy, R):
    """The detour bookkeeping, re-done on the traced control instants with the circle's exact distance."""
    hx, hy, mode = tr["hx"][b], tr["hy"][b], tr["mode"][b] > 0.5
    psi = np.arctan2(tr["s"][b], tr["c"][b])
    d = np.abs(np.hypot(hx - cx, hy - cy) - R)
    polar = np.arctan2(hy - cy, hx - cx)  # the nearest point's polar angle: its tangent turns with it

    def wrap(a):
        return (a + np.pi) % (2 * np.pi) - np.pi

    on, n, wide, loops, far_all, dd, r, fw, fl = False, 0, 0, 0, 0.0, 0.0, 0.0, False, False
    for k in range(len(d)):
        if mode[k] and not on:
            on, n, dd, r, fw, fl = True, n + 1, 0.0, 0.0, False, False
        if on:
            dd = max(dd, d[k])
            if k > 0:
                r += wrap(psi[k] - psi[k - 1]) - wrap(polar[k] - polar[k - 1])
            if dd > DETOUR_FAR and not fw:
                fw, wide = True, wide + 1
            if abs(r) >= 2 * np.pi and not fl:
                fl, loops = True, loops + 1
            far_all = max(far_all, dd)
            if not mode[k] and d[k] < REJOIN_RADIUS:
                on = False
    return n, wide, loops, far_all


def test_the_detours_are_counted_as_the_traces_say(engine="casadi"):
    # (The numpy engine gives the same metrics to the bit: tests/test_lanes.py, tests/test_sim.py.)
    rule = dict(r_o=0.234, release=0.234, u_avoid=0.0, w_avoid=0.41)
    cfg = default_config()
    cfg = SimConfig(robot=cfg.robot, lidar=cfg.lidar, plant=cfg.plant,
                    controller=ControllerSettings(reverse=False, avoidance=AvoidanceSettings(**rule)))
    sc = load_scenario("paper_circle")
    C = np.asarray(sc.ref_coefficients)
    m, tr = _run(sc, cfg, engine=engine, gains=(TUNED,))
    n, wide, loops, far = _detours(tr, 0, C[0, 0], C[1, 0], abs(C[0, 2]))
    assert m["collided"][0, 0] == 0 and m["n_avoid"][0, 0] > m["detours"][0, 0] >= 2  # the toggles count once
    assert (m["detours"][0, 0], m["detours_wide"][0, 0], m["detours_looped"][0, 0]) == (n, wide, loops)
    assert 1.0 - 1e-12 <= m["detour_distance"][0, 0] / far < 1.002  # (the local projection: never nearer)


def test_a_run_without_an_obstacle_has_no_detour():
    m, _ = _run(load_scenario("figure_eight"), default_config())
    assert not m["detours"].any() and not m["detour_distance"].any()


def test_a_full_turn_beside_the_path_is_a_loop():
    # A rule that spins on the spot at its trigger (turning 2.5 rad/s for 4 s, at least 10 rad) loops.
    rule = dict(r_o=0.3, release=0.3, u_avoid=0.0, w_avoid=2.5, hold_time=4.0)
    cfg = SimConfig(controller=ControllerSettings(avoidance=AvoidanceSettings(**rule)))
    m, tr = _run(load_scenario("paper_circle"), cfg, gains=(PAPER,))
    assert m["detours_looped"][0, 0] >= 1
    assert m["detours_looped"][0, 0] <= m["detours"][0, 0]
    assert math.isfinite(m["detour_distance"][0, 0])
