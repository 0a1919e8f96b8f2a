import math

import numpy as np
import pytest

from smc_tune.controller import AvoidanceSettings, ControllerSettings
from smc_tune.robot import RobotConfig
from smc_tune.scenario import list_scenarios, load_scenario
from smc_tune.sim import DIVERGED_VALUE, METRICS, SimConfig, simulate
from smc_tune.sim.engines import NumpyEngine
from smc_tune.sim.model import Layout, Structure

G = np.array([[1.0, 0.5, 1e-6, 0.01], [2.0, 0.8, 0.05, 0.05], [0.7, 0.3, 0.1, 0.0]])


def _close(a, b):
    for k in METRICS:
        np.testing.assert_allclose(a.metrics[k], b.metrics[k], rtol=1e-9, atol=1e-9, err_msg=k)


def test_batch_equals_rollouts_one_by_one():
    scs = ["paper_circle", "line_obstacle"]
    batch = simulate(G, scs, engine="numpy")
    for b in range(len(G)):
        for m, sc in enumerate(scs):
            one = simulate(G[b:b + 1], [sc], engine="numpy")
            for k in METRICS:
                np.testing.assert_allclose(batch.metrics[k][b, m], one.metrics[k][0, 0], rtol=1e-12,
                                           atol=1e-12, err_msg=k)


CONFIGS = {
    "paper": SimConfig(),
    "delay_lag_quantised": SimConfig(robot=RobotConfig(delay_steps=2, lag_tau=0.15, quantize=True,
                                                       limits="firmware", footprint="circle")),
    "sat_hysteresis_away": SimConfig(controller=ControllerSettings(
        sig="sat", phi=0.02, anti_windup=True, derivative_filter_tau=0.2,
        avoidance=AvoidanceSettings(release=0.3, hold_time=1.0, turn="away"))),
    "tanh_too_close": SimConfig(controller=ControllerSettings(
        sig="tanh", avoidance=AvoidanceSettings(invalid="too_close"))),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_compiled_engine_equals_numpy(name):
    cfg = CONFIGS[name]
    scs = list_scenarios()
    a = simulate(G, scs, cfg, engine="numpy")
    b = simulate(G, scs, cfg, engine="casadi")
    _close(a, b)
    assert b.engine == "casadi"


def test_compiled_engine_at_100_hz_and_threads():
    cfg = SimConfig(controller=ControllerSettings(control_rate=100.0))
    a = simulate(G, ["paper_circle"], cfg, engine="numpy")
    b = simulate(G, ["paper_circle"], cfg, engine="casadi", n_threads=2)
    c = simulate(G, ["paper_circle"], cfg, engine="casadi", n_threads=1)
    _close(a, b)
    _close(b, c)


def test_same_call_same_numbers_with_noise():
    from smc_tune.lidar import LidarConfig

    cfg = SimConfig(lidar=LidarConfig(noise_sigma=0.01))
    a = simulate(G, ["paper_circle"], cfg, seed=3)
    b = simulate(G, ["paper_circle"], cfg, seed=3)
    assert a.engine == "numpy"
    _close(a, b)
    c = simulate(G, ["paper_circle"], cfg, seed=4)
    assert not np.allclose(a.metrics["tv_w"], c.metrics["tv_w"])


def test_divergence_is_flagged_and_finite():
    sc = load_scenario("paper_circle_free")
    cfg = SimConfig()
    S = Structure.of(cfg, 0, 0)
    L = Layout(S)
    Z0 = L.initial_state([sc], 1)
    Z0[L.si["x"]] = math.nan
    Pm = L.param_matrix(G[:1], cfg, [sc])
    Z = NumpyEngine(L).run(Z0, Pm, 50, cfg=cfg, scenarios=[sc], scen_index=np.zeros(1, int))
    from smc_tune.sim import _finalize

    m = _finalize(L, Z, 1, 1, cfg.dt)
    assert m["diverged"][0, 0] == 1.0
    assert m["divergence_time"][0, 0] == 0.0
    for k in ("ise", "iae", "effort", "chattering"):
        assert np.isfinite(m[k][0, 0])
    assert m["ise"][0, 0] == DIVERGED_VALUE


def test_traces_have_the_documented_shape():
    r = simulate(G[:2], ["paper_circle", "point_regulation"], engine="numpy", traces=True)
    assert r.traces["x"].shape == (2, 2, 900)
    # point_regulation lasts 30 s: metrics stop there even though the batch ran 90 s.
    t = r.traces["t"][0, 1]
    e2 = r.traces["ex"][0, 1] ** 2 + r.traces["ey"][0, 1] ** 2
    assert r.metrics["ise"][0, 1] == pytest.approx(np.sum(e2[t < 30 - 1e-9]) * 0.1, rel=1e-12)


def test_bad_engine_requests_are_clear():
    from smc_tune.errors import InputError

    with pytest.raises(InputError, match="engine"):
        simulate(G, ["paper_circle"], engine="gpu")
    with pytest.raises(InputError, match="traces"):
        simulate(G, ["paper_circle"], engine="casadi", traces=True)
